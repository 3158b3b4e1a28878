"""`diwbench evaluate`: a policy against the benchmark's baseline, the path planner at its
calibrated speed, paired under the same flow-noise draws.

    diwbench evaluate --task Outline-Noisy-v1 --suite thingi10k --policy flow-estimate --json rec.json --png rec.png
    diwbench evaluate --task Outline-Noisy-v1 --suite abc --policy my_package.controllers:make_policy
    diwbench evaluate --task Outline-Noisy-v0 --policy runs/ppo/policy.tar.gz --seeds 0,1,2,3,4   # a split

With `--suite` it scores the policy the leaderboard's way (`diwbench.benchmark.submission`):
every slice of a frozen held-out suite (`diwbench suites`) over 5 fixed flow-noise draws, and
writes a submission record (`--json`) for `diwbench leaderboard`. Without it, on the task's own
split (`--split`, default heldout), the paired comparison of `diwbench compare`. The
improvement per print is the planner's average offset minus the policy's (mm; positive: the
policy printed closer to the target).
"""

from __future__ import annotations

import argparse

from diwbench.cli import compare
from diwbench.cli.arguments import ints


def add_arguments(parser: argparse.ArgumentParser) -> None:
    compare.add_arguments(parser, reference=False, policies=True)
    parser.add_argument("--suite", help="score on a frozen held-out suite (`diwbench suites`: thingi10k, abc, "
                                        "procedural-heldout, or a manifest .toml) instead of --split")
    parser.add_argument("--draws", type=ints, default=None, metavar="D,D,...",
                        help="with --suite: the flow-noise draws (default 0,1,2,3,4, the leaderboard's)")
    parser.add_argument("--data", metavar="DIR", help="with --suite: where its meshes are (default: "
                                                      "$DIWBENCH_SHARED_DATA or ../shared/data)")


def run(args: argparse.Namespace) -> int:
    if not args.suite:
        if args.draws is not None or args.data is not None:
            return _error("--draws and --data need --suite")
        if len(args.policy) > 1:
            return _error("several --policy need --suite (a paired comparison on a split takes one)")
        args.policy = args.policy[0]
        return compare.run(args, command="diwbench evaluate")
    from rich.console import Console

    from diwbench.benchmark.submission import DEFAULT_DRAWS, evaluate_group
    from diwbench.benchmark.suites import SuiteError
    from diwbench.jsonio import emit_json

    console = Console(stderr=True)
    if args.seeds is not None or args.split != "heldout":
        return _error("--suite takes its slices from the suite and its draws from --draws: drop --split / --seeds")
    try:
        records = evaluate_group(args.policy, args.task, args.suite, args.draws or DEFAULT_DRAWS, args.data,
                                 None if args.env is None else dict(args.env), args.slices, console,
                                 progress=not args.no_progress)
    except (SuiteError, ValueError, KeyError) as err:
        console.print(f"[red]diwbench evaluate: {err}[/red]")
        return 2
    for record in records:
        s = record["score"]
        lo, hi = s["score_ci95"]
        console.print(f"{record['policy']['spec']} on {args.task} / {record['suite']['id']}: score "
                      f"{1000 * s['score']:+.1f} um (95% CI {1000 * lo:+.1f} to {1000 * hi:+.1f}), "
                      f"{round(s['fraction_slices_improved'] * s['n_slices'])}/{s['n_slices']} slices improved, "
                      f"one-sided p {s['t_test_slices']['p_one_sided']:.3g}"
                      + ("" if record["suite"]["matches_manifest"] else
                         " [yellow](the slices built here differ from the suite's frozen digests)[/yellow]"))
    if args.png:
        from diwbench.benchmark.plots import plot_record

        for i, record in enumerate(records):
            path = args.png if len(records) == 1 else args.png.replace(".png", f"-{i}.png")
            plot_record(record, path)
            record["png"] = path
    emit_json(args.json, records[0] if len(records) == 1 else records)
    return 0


def _error(text: str) -> int:
    from rich.console import Console

    Console(stderr=True).print(f"[red]diwbench evaluate: {text}[/red]")
    return 2
