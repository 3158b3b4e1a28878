"""`diwbench replay`: print a log's recorded commands again in the simulator, and show where the
recording and the simulation differ (per step: nozzle position, the view's deposit, flow).

    diwbench replay logs/outline-tiny-noisy-slice0-s3.mcap --png out/replay.png --json
    diwbench replay printer.mcap --noise off      # nominal flow, for a log whose flow is unknown
"""

from __future__ import annotations

import argparse

from diwbench.jsonio import emit_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diwbench.recording.replay import NOISE_MODES

    parser.add_argument("file", help="a print log (.mcap)")
    parser.add_argument("--noise", choices=NOISE_MODES, default="seed",
                        help="flow noise of the replay: the log's recorded seed (default) or none (nominal flow)")
    parser.add_argument("--png", metavar="OUT", help="write the per-step differences and the worst step's views here")
    parser.add_argument("--json", nargs="?", const="-", metavar="FILE",
                        help="write the comparison as JSON to FILE (no FILE: to stdout)")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from diwbench.recording import PrintLogError, read_print_log
    from diwbench.recording.replay import replay_log, replay_summary

    console = Console(stderr=True, soft_wrap=True)
    try:
        log = read_print_log(args.file)
        with console.status(f"compiling and replaying {log.steps} steps"):
            rep = replay_log(log, noise=args.noise)
    except PrintLogError as err:
        console.print(f"[red]diwbench replay: {err}[/red]")
        return 2
    summary = {"file": args.file, **replay_summary(rep)}
    if args.png:
        from diwbench.recording.plot import plot_replay

        plot_replay(log, rep, args.png, title=f"{args.file}: replay ({args.noise} noise)")
        summary["png"] = args.png
    if emit_json(args.json, summary):
        return 0
    first = summary["first_divergence_step"]
    verdict = ("[green]the simulation reproduces the recording[/green] (within "
               f"{summary['tolerances']['nozzle_mm']} mm and {summary['tolerances']['view']:.4f} of the view)"
               if first is None else f"[yellow]they diverge from step {first}[/yellow] (largest view difference at "
               f"step {summary['worst_step']}: {summary['max_view_diff']:.4f})")
    console.print(f"replay of {summary['steps']} steps: {verdict}")
    m, lm = summary["metrics"], summary["log_metrics"]
    if "average_offset_mm" in m:
        rec = f", recorded {lm['average_offset_mm']:.4f} mm" if "average_offset_mm" in lm else ""
        console.print(f"average offset: replay {m['average_offset_mm']:.4f} mm{rec}")
    return 0
