"""`diwbench mismatch`: where a recorded print and the simulator differ, which physics the
simulator leaves out (flow level, pressure build-up at run starts, flow drift), fitted, and how
much each model closes the gap (`diwbench.recording.mismatch`).

    diwbench mismatch logs/print.mcap --png out/mismatch.png --json out/mismatch.json
"""

from __future__ import annotations

import argparse

from diwbench.jsonio import emit_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="a print log (.mcap) with views")
    parser.add_argument("--noise", choices=("off", "seed"), default="off",
                        help="the replay's own flow noise: none (default: the models stand for the flow) or the "
                             "log's recorded seed (the models come on top of it)")
    parser.add_argument("--grid", type=int, default=None, help="values per batched replay (default 12; fewer: faster, coarser)")
    parser.add_argument("--windows", type=int, default=None, help="windows of the flow_drift model (default 8)")
    parser.add_argument("--png", metavar="OUT", help="write the residual per step and the fitted flows here")
    parser.add_argument("--json", nargs="?", const="-", metavar="FILE",
                        help="write the result as JSON to FILE (no FILE: to stdout)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from diwbench.recording import read_print_log
    from diwbench.recording.mismatch import GRID, MODELS, WINDOWS, explain_mismatch, mismatch_summary

    console = Console(stderr=True)
    try:
        log = read_print_log(args.file)
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TextColumn("batched replays"), TimeElapsedColumn(), console=console,
                      disable=args.no_progress) as bar:
            task = bar.add_task("compiling and replaying", total=None)
            out = explain_mismatch(log, noise_free=args.noise == "off", grid=args.grid or GRID,
                                   windows=args.windows or WINDOWS,
                                   on_replay=lambda d, n: bar.update(task, completed=d, total=n, description="fitting"))
    except ValueError as err:  # PrintLogError, or a bad --grid / --windows
        console.print(f"[red]diwbench mismatch: {err}[/red]")
        return 2
    summary = {"file": args.file, **mismatch_summary(out)}
    if args.png:
        from diwbench.recording.plot import plot_mismatch

        plot_mismatch(out, args.png, title=args.file)
        summary["png"] = args.png
    if emit_json(args.json, summary):
        return 0
    loc = summary["located"]
    where = (f"from step {loc['first_step_over']} ({loc['steps_over_tolerance']} of {summary['steps']} steps over "
             f"the replay tolerance), most at step {loc['worst_step']}" if loc["first_step_over"] is not None
             else "nowhere over the replay tolerance")
    console.print(f"mismatch: {where}; the recording holds {loc['recording_holds']} than the simulation"
                  + (f"; {100 * loc['share_in_run_starts']:.0f}% of it in the first 1.5 s of runs "
                     f"({100 * loc['run_start_share_of_steps']:.0f}% of the steps)" if loc["share_in_run_starts"] else ""))
    if not summary["models"]:
        console.print("the simulation reproduces the recording within the replay's tolerance: nothing to explain")
        return 0
    for name, m in summary["models"].items():
        params = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in m["params"].items()
                           if k != "factors")
        console.print(f"  {name:13s} residual {loc['expected_residual']:.4f} -> {m['expected_residual']:.4f} "
                      f"({params})" + ("  [bold]<- named[/bold]" if name == summary["best"] else ""))
    if summary["best"]:
        console.print(f"left out: {MODELS[summary['best']]}")
    else:
        console.print("no model of the flow explains it beyond the replays' chance: the mismatch lies elsewhere")
    return 0
