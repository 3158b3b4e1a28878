"""The infill-uniformity study: policies trained with other weights of the score's height-std
term (`--env std_weight=W`) or other views of the height, on one infill task, each against the
task's path planner.

    python -m studies.infill --policy runs/infill-noisy-residual --policy runs/infill-std1000 \\
        --draws 0,1,2,3,4 --json out/infill.json --md out/infill.md

prints the held-out slices of Infill-Noisy-v0 (or `--task`) with every policy and the planner,
under the same flow-noise draws, and writes the table of `studies.materials` with one column:
the average offset and its score against the planner, under- and over-deposition, and the height
std (um) with its paired score (planner minus policy). The task is printed with its own std
weight: a weight changes training, not what a policy is scored by.

Run it from the repository's root (`studies/` is not installed with the package).
"""

from __future__ import annotations

import sys

from studies.materials import main as _main

DEFAULT_TASK = "Infill-Noisy-v0"


def main(argv: list[str] | None = None) -> int:
    return _main(argv, prog="python -m studies.infill", doc=__doc__, default_tasks=[DEFAULT_TASK])


if __name__ == "__main__":
    sys.exit(main())
