"""The materials study: every policy on every ink, each against that ink's path planner (a
transfer table, `diwbench.evaluation.transfer`).

    python -m studies.materials --policy runs/ink-low --policy runs/ink-medium --policy runs/ink-high \\
        --json out/materials.json --md out/materials.md

prints the held-out slices of the three inks' tasks (`MATERIAL_TASKS`: Outline-Noisy-Low-v1,
Outline-Noisy-v1, Outline-Noisy-High-v1; `--family infill` for the infill ones; `--task` to name
others) with each policy and with each task's calibrated planner, under the same flow-noise draws,
and writes the table: per cell the policy's mean average offset, its score against the planner
(mm), and its under- and over-deposition, which tell a policy that lays too little on an ink
from one that lays too much. A checkpoint is printed with the observation options it was trained
with, and never with its training ink: the column sets the ink.

`--family outline-tiny` takes the CPU-sized counterparts (Outline-Tiny-Noisy-Low-v0, ...), a
smoke run once their planners are calibrated (`diwbench calibrate --task
Outline-Tiny-Noisy-Low-v0 Outline-Tiny-Noisy-High-v0 --out FILE`, DIWBENCH_CALIBRATION=FILE).
`--task T --materials low,medium,high` prints one task with each ink instead (columns
`T material=low`, ...).

Run it from the repository's root (`studies/` is not installed with the package).
"""

from __future__ import annotations

import argparse
import os
import sys


def build_parser(prog: str = "python -m studies.materials", doc: str = __doc__,
                 family: bool = True) -> argparse.ArgumentParser:
    """The study's options; `family` adds --family (the materials study's choice of tasks)."""
    from diwbench.cli.arguments import env_override, ints, positive_int
    from diwbench.jsonio import add_json_argument

    p = argparse.ArgumentParser(prog=prog, description=doc.split("\n\n")[0])
    p.add_argument("--policy", action="append", required=True, metavar="POLICY",
                   help="a row: a run directory, a policy bundle or a built-in controller (repeatable)")
    if family:
        p.add_argument("--family", default="outline", choices=["outline", "infill", "outline-tiny"],
                       help="the three inks' tasks of this family (default outline; outline-tiny: the CPU-sized "
                            "ones), unless --task is given")
    p.add_argument("--task", action="append", default=None, metavar="TASK",
                   help="a column: a task id (repeatable)" + ("; replaces --family" if family else ""))
    p.add_argument("--materials", default=None, metavar="INK,INK,...",
                   help="with one --task: print it with each of these inks (low, medium, high)")
    p.add_argument("--split", default="heldout", help="heldout (default), train or all")
    p.add_argument("--slices", type=positive_int, default=None, metavar="N", help="only the first N slices")
    p.add_argument("--draws", type=ints, default=(0,), metavar="D,D,...", help="flow-noise draws (default 0)")
    p.add_argument("--max-steps", type=positive_int, default=None, metavar="N",
                   help="print at most N steps (default the task's episode_limit)")
    p.add_argument("--env", action="append", default=None, type=env_override, metavar="KEY=VALUE",
                   help="observation options for every policy, in place of the checkpoints' own (repeatable)")
    add_json_argument(p, "the table")
    p.add_argument("--md", metavar="FILE", help="write the table as markdown to FILE")
    p.add_argument("--no-progress", action="store_true")
    return p


def columns(args: argparse.Namespace, default_tasks: list[str] | None = None) -> tuple[list[str], list[dict] | None]:
    """(task ids, per-column overrides or None) that the arguments name; without --task, those
    of --family, or `default_tasks` where the command has no --family."""
    from diwbench.evaluation.transfer import MATERIAL_TASKS

    if args.materials is None:
        return list(args.task or default_tasks or MATERIAL_TASKS[args.family]), None
    if not args.task or len(args.task) != 1:
        raise ValueError("--materials prints one task with each ink: give exactly one --task")
    inks = [m.strip() for m in args.materials.split(",") if m.strip()]
    return [args.task[0]] * len(inks), [{"material": m} for m in inks]


def main(argv: list[str] | None = None, prog: str = "python -m studies.materials", doc: str = __doc__,
         default_tasks: list[str] | None = None) -> int:
    from rich.console import Console

    from diwbench.evaluation.transfer import markdown, transfer_table
    from diwbench.jsonio import emit_json

    args = build_parser(prog, doc, family=default_tasks is None).parse_args(argv)
    console = Console(stderr=True)
    try:
        tasks, overrides = columns(args, default_tasks)
        table = transfer_table(args.policy, tasks, column_overrides=overrides, split=args.split,
                               max_slices=args.slices, draws=args.draws, max_steps=args.max_steps,
                               env_overrides=dict(args.env) if args.env is not None else None, console=console,
                               progress=not args.no_progress)
    except ValueError as e:
        console.print(f"[red]error:[/red] {e}")
        return 2
    text = markdown(table)
    if args.md:
        os.makedirs(os.path.dirname(os.path.abspath(args.md)), exist_ok=True)
        with open(args.md, "w") as f:
            f.write(text)
    to_stdout = emit_json(args.json, table)
    if not to_stdout:
        print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
