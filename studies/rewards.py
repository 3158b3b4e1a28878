"""The reward study: the policies trained with each reward form (privileged, immediate, delayed;
`diwbench.envs.reward.REWARD_FORMS`) on one task, each against the task's path planner.

    python -m studies.rewards --policy runs/reward-privileged --policy runs/reward-immediate \\
        --policy runs/reward-delayed --json out/rewards.json --md out/rewards.md

prints the held-out slices of Outline-Noisy-v1 (or `--task`) with every policy and the planner,
under the same flow-noise draws, and writes the table of `studies.materials` with one column:
the average offset and its score against the planner, under- and over-deposition, and (in the
JSON) each policy's whole-bed score in reward units, the privileged return, which measures the
three alike whatever reward they were trained on. The task is printed with its own reward
form, never a checkpoint's: a reward form changes training, not what a policy is scored by.

Run it from the repository's root (`studies/` is not installed with the package).
"""

from __future__ import annotations

import sys

from studies.materials import main as _main

DEFAULT_TASK = "Outline-Noisy-v1"


def main(argv: list[str] | None = None) -> int:
    return _main(argv, prog="python -m studies.rewards", doc=__doc__, default_tasks=[DEFAULT_TASK])


if __name__ == "__main__":
    sys.exit(main())
