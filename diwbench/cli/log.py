"""`diwbench log`: what a print log (MCAP) holds, also one whose writer was killed.

    diwbench log logs/outline-tiny-noisy-slice0-s3.mcap
    diwbench log logs/outline-tiny-noisy-slice0-s3.mcap --json
"""

from __future__ import annotations

import argparse

from diwbench.jsonio import emit_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="a print log (.mcap) written by diwbench run --log or the printer driver")
    parser.add_argument("--json", nargs="?", const="-", metavar="FILE",
                        help="write the overview as JSON to FILE (no FILE: to stdout)")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from diwbench.recording import PrintLogError, read_print_log

    console = Console(stderr=True)
    try:
        info = read_print_log(args.file).describe()
    except PrintLogError as err:
        console.print(f"[red]diwbench log: {err}[/red]")
        return 2
    if emit_json(args.json, info):
        return 0
    meta = info["metadata"]
    console.print(f"[bold]{info['path']}[/bold]: {meta.get('source')} print of {meta.get('task', '?')} slice "
                  f"{meta.get('slice', '?')} with {meta.get('policy', '?')}, {info['steps']} steps, "
                  f"{info['duration_s']:.1f} s of print time"
                  + (f", mean speed {info['mean_speed_mm_s']:.3f} mm/s" if info["mean_speed_mm_s"] is not None else ""))
    if info["summary"]:
        s = info["summary"]
        off = f"average offset {s['average_offset_mm']:.4f} mm, " if s.get("average_offset_mm") is not None else ""
        console.print(f"summary: {off}{'finished' if s['finished'] else 'not finished'}"
                      + (f", error: {s['error']}" if s.get("error") else ""))
    if not info["complete"]:
        console.print(f"[yellow]the file has no MCAP footer: its writer stopped early ({info['truncated']}); "
                      f"the {info['steps']} steps before the cut were read[/yellow]")
    return 0
