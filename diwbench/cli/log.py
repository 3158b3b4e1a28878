"""`diwbench log`: what a print log (MCAP) holds, also one whose writer was killed; and the
repair of such a file for other MCAP tools.

    diwbench log logs/outline-tiny-noisy-slice0-s3.mcap
    diwbench log logs/outline-tiny-noisy-slice0-s3.mcap --json
    diwbench log --recover logs/cut.mcap logs/recovered.mcap      # a complete, indexed copy

A file whose writer was killed has no index: `diwbench log` reads it record by record, but
readers that go by the index (Foxglove, the `mcap` library's indexed reader) read nothing of it.
`--recover IN OUT` writes every whole record of IN to OUT with the index and footer they need
(`diwbench.recording.recover`); it takes any MCAP file, and never writes over OUT without --force.
"""

from __future__ import annotations

import argparse

from diwbench.jsonio import add_json_argument, emit_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", nargs="?", help="a print log (.mcap) written by diwbench run --log or diwbench print")
    parser.add_argument("--recover", nargs=2, metavar=("IN", "OUT"),
                        help="rebuild the cut MCAP file IN as a complete, indexed file OUT")
    parser.add_argument("--force", action="store_true", help="with --recover: write over an existing OUT")
    add_json_argument(parser, "the overview (with --recover: what was recovered)")


def _recover(args, console) -> int:
    from diwbench.recording.recover import RecoverError, recover_mcap
    from diwbench.recording.writer import LogExistsError

    src, dst = args.recover
    try:
        info = recover_mcap(src, dst, overwrite=args.force)
    except (RecoverError, LogExistsError) as err:
        console.print(f"[red]diwbench log --recover: {err}[/red]")
        return 2
    except OSError as err:
        console.print(f"[red]diwbench log --recover: {err.filename or dst}: {err.strerror or err}[/red]")
        return 2
    if emit_json(args.json, info):
        return 0
    if info["input_complete"]:
        console.print(f"{src} was complete; {dst} is a fresh copy of its {info['messages']} messages")
    else:
        console.print(f"{dst}: {info['messages']} messages on {info['channels']} channels recovered from {src} "
                      f"({info['salvaged_from_cut_chunk']} from its cut last chunk); the input stopped at "
                      f"{info['stopped']}")
    for problem in info["problems"]:
        console.print(f"[yellow]{problem}[/yellow]")
    if info["dropped_messages"]:
        console.print(f"[yellow]{info['dropped_messages']} messages dropped: their channel record was lost[/yellow]")
    return 0


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from diwbench.recording import PrintLogError, read_print_log

    console = Console(stderr=True, soft_wrap=True)
    if args.recover:
        if args.file:
            console.print("[red]diwbench log: give either FILE or --recover IN OUT, not both[/red]")
            return 2
        return _recover(args, console)
    if not args.file:
        console.print("[red]diwbench log: FILE is required (or --recover IN OUT)[/red]")
        return 2
    try:
        info = read_print_log(args.file).describe()
    except PrintLogError as err:
        console.print(f"[red]diwbench log: {err}[/red]")
        return 2
    if emit_json(args.json, info):
        return 0
    meta = info["metadata"]
    console.print(f"[bold]{info['path']}[/bold]: {meta.get('source')} print of {meta.get('task', '?')} slice "
                  f"{meta.get('slice', '?')} with {meta.get('policy', '?')}, started {meta.get('started_utc', '?')}, "
                  f"{info['steps']} steps, {info['duration_s']:.1f} s of print time"
                  + (f", mean speed {info['mean_speed_mm_s']:.3f} mm/s" if info["mean_speed_mm_s"] is not None else ""))
    extras = [f"{info['gcode_lines']} G-code line(s)" if info["gcode_lines"] else "",
              f"{info['heightfields']} heightfield(s)" if info["heightfields"] else "",
              f"{info['camera_frames']} camera frame(s)" if info["camera_frames"] else "",
              f"{info['control_steps']} closed-loop step record(s)" if info["control_steps"] else ""]
    if any(extras):
        console.print("also: " + ", ".join(e for e in extras if e))
    if info["summary"]:
        s = info["summary"]
        off = f"average offset {s['average_offset_mm']:.4f} mm, " if s.get("average_offset_mm") is not None else ""
        console.print(f"summary: {off}{'finished' if s['finished'] else 'not finished'}"
                      + (f", error: {s['error']}" if s.get("error") else ""))
    for event in info["events"]:
        if event["level"] is not None and event["level"] >= 3:
            console.print(f"[yellow]at {event['time_s']:.2f} s: {event['message']}[/yellow]")
    if info["recovery"]:
        console.print(f"[yellow]this file was recovered from a cut one ({info['recovery'].get('recovered_from')}): "
                      f"the print's end was not recorded{'' if info['summary'] else ' (no summary)'}[/yellow]")
    if not info["complete"]:
        console.print(f"[yellow]the file has no MCAP footer: its writer stopped early ({info['truncated']}); "
                      f"the {info['steps']} steps before the cut were read; `diwbench log --recover "
                      f"{info['path']} OUT.mcap` makes it readable by other MCAP tools[/yellow]")
    return 0
