"""`diwbench compare`: two controllers on a task's slices, paired (the same flow-noise draw per
slice), and the improvement of the second over the first.

    diwbench compare --task Outline-Noisy-v0 --split train --policy width-feedback:0.5
    diwbench compare --task Outline-Noisy-v0 --reference constant:1.27,0 --policy runs/ppo --json out.json --png out.png
    diwbench compare --task Outline-Noisy-v0 --policy runs/ppo --seeds 0,1,2,3,4

POLICY and REFERENCE are controllers by name (`diwbench.control.spec`): a built-in controller,
a PPO run directory or an exported policy bundle. The protocol: `diwbench.evaluation.paired`.
"""

from __future__ import annotations

import argparse

from diwbench.cli.arguments import add_env_argument, add_paired_arguments
from diwbench.control.spec import POLICY_HELP


def add_arguments(parser: argparse.ArgumentParser, reference: bool = True, policies: bool = False) -> None:
    parser.add_argument("--task", required=True, help="task id (`diwbench tasks` lists them)")
    if policies:
        parser.add_argument("--policy", required=True, action="append",
                            help=f"{POLICY_HELP}; repeatable with --suite (one batch, one record each)")
    else:
        parser.add_argument("--policy", required=True, help=POLICY_HELP)
    if reference:
        parser.add_argument("--reference", default="baseline",
                            help=f"the controller compared against (default baseline, the path planner): {POLICY_HELP}")
    add_paired_arguments(parser)
    add_env_argument(parser, " (default: a checkpoint's own)")


def run(args: argparse.Namespace, command: str = "diwbench compare") -> int:
    from rich.console import Console

    from diwbench.evaluation.paired import compare, compare_seeds
    from diwbench.evaluation.stats import summary_line
    from diwbench.jsonio import emit_json

    console = Console(stderr=True, soft_wrap=True)
    reference = getattr(args, "reference", "baseline")
    overrides = None if args.env is None else dict(args.env)
    try:
        if args.seeds is not None:
            out = compare_seeds(args.task, args.policy, reference, args.split, args.slices, args.seeds, args.png,
                                console=console, progress=not args.no_progress, env_overrides=overrides)
        else:
            out = compare(args.task, args.policy, reference, args.split, args.slices, args.seed, args.png,
                          console=console, progress=not args.no_progress, env_overrides=overrides)
    except (ValueError, KeyError) as err:
        console.print(f"[red]{command}: {err}[/red]")
        return 2
    if args.seeds is not None:
        for r in out["per_seed"]:
            console.print(f"seed {r['seed']}: " + summary_line(r["average_offset"]))
        console.print(f"{args.policy} vs {reference}, {len(args.seeds)} seeds pooled: "
                      + summary_line(out["pooled"]) + f"; slices improved per seed {out['slices_improved']}")
    else:
        console.print(f"{args.policy} vs {reference}: " + summary_line(out["average_offset"]))
    emit_json(args.json, out)
    return 0
