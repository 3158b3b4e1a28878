"""`diwbench demo`: print the built-in square with constant speed and flow on the embedded
default printer, then write a top-down PNG of the deposit and a JSON summary."""

from __future__ import annotations

import argparse
import json
import os

from diwbench.cli.arguments import nonnegative_float, positive_float
from diwbench.jsonio import write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    parser.add_argument("--json", metavar="FILE", help="also write the summary JSON here ('-' for stdout only)")
    parser.add_argument("--material", default="medium", help="ink preset: low, medium or high (default: medium)")
    parser.add_argument("--side", type=positive_float, default=6.0, help="square side (mm, default 6)")
    parser.add_argument("--feed", type=positive_float, default=1.0, help="nozzle speed (mm/s, default 1)")
    parser.add_argument("--flow", type=positive_float, default=None, help="flow (mm^3/s; default: by volume for a 0.6 mm bead)")
    parser.add_argument("--settle", type=nonnegative_float, default=10.0, help="seconds to let the deposit settle (default 10)")
    parser.add_argument("--pool", type=int, default=512, help="particle pool size (default 512)")
    parser.add_argument("--bed-cells", type=int, default=512, help="heightfield cells per side over the 18 mm bed")
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True, soft_wrap=True)
    try:
        from diwbench.sim.config import SimConfig

        config = SimConfig().replace(material=args.material, pool_size=args.pool, bed_cells=args.bed_cells)
        config.validate()
    except ValueError as err:
        console.print(f"[red]diwbench demo: {err}[/red]")
        return 2
    from diwbench.demo import plot_demo, run_demo

    os.makedirs(args.out, exist_ok=True)
    with Progress(
        TextColumn("[bold]printing the square[/bold]"), BarColumn(),
        TextColumn("{task.completed:.1f}/{task.total:.1f} s simulated"), TimeElapsedColumn(),
        console=console, transient=False,
    ) as progress:
        task = progress.add_task("print", total=1.0)
        progress.update(task, description="compiling")

        def on_progress(done, total):
            progress.update(task, completed=done, total=total)

        try:
            result = run_demo(
                config, side_mm=args.side, feed_mm_s=args.feed, flow_mm3_s=args.flow,
                settle_s=args.settle, seed=args.seed, on_progress=on_progress,
            )
        except ValueError as err:
            console.print(f"[red]diwbench demo: {err}[/red]")
            return 2
    png = os.path.join(args.out, "deposit.png")
    plot_demo(result, png)
    summary = dict(result.summary, png=png)
    write_json(os.path.join(args.out, "summary.json"), summary)
    if args.json and args.json != "-":
        write_json(args.json, summary)
    if args.json == "-":
        print(json.dumps(summary, indent=2))
    else:
        s = summary
        console.print(
            f"emitted {s['emitted_volume_mm3']:.4f} mm^3, deposited {s['deposited_volume_mm3']:.4f} mm^3 "
            f"(error {100 * s['volume_error']:+.4f}%); bead width {s['mean_bead_width_mm']:.3f} mm "
            f"(planned {s['planned_bead_width_mm']}), max height {s['max_height_mm']:.3f} mm; "
            f"wall time {s['wall_time_s']:.1f} s on {s['device']}"
        )
        console.print(f"wrote {png} and {os.path.join(args.out, 'summary.json')}")
    return 0
