"""`diwbench evaluate`: a policy against the benchmark's baseline, the path planner at its
calibrated speed, on a task's slices under the same flow-noise draws (paired).

    diwbench evaluate --task Outline-Noisy-v0 --policy flow-estimate --seeds 0,1,2,3,4
    diwbench evaluate --task Outline-Noisy-v0 --policy runs/ppo/policy.tar.gz --json eval.json --png eval.png

The improvement per slice is the planner's average offset minus the policy's (mm; positive:
the policy printed closer to the target), with the paired t-test (`diwbench.evaluation`).
"""

from __future__ import annotations

import argparse

from diwbench.cli import compare


def add_arguments(parser: argparse.ArgumentParser) -> None:
    compare.add_arguments(parser, reference=False)


def run(args: argparse.Namespace) -> int:
    return compare.run(args, command="diwbench evaluate")
