"""`diwbench leaderboard`: rank submission records (`diwbench evaluate --suite ... --json`) into
a leaderboard, per task and suite, as markdown and a static HTML page that opens offline.

    diwbench leaderboard docs/leaderboard/records/*.json --md out/leaderboard.md --html out/leaderboard.html
"""

from __future__ import annotations

import argparse

from diwbench.jsonio import add_json_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("records", nargs="+", help="submission record files (JSON: a record or a list of records)")
    parser.add_argument("--md", metavar="OUT.md", help="write the tables as markdown")
    parser.add_argument("--html", metavar="OUT.html", help="write a static HTML page (tables and figures)")
    add_json_argument(parser, "the ranked entries")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rich.console import Console

    from diwbench.benchmark import leaderboard
    from diwbench.benchmark.submission import load_records
    from diwbench.jsonio import emit_json

    console = Console(stderr=True)
    try:
        records = [rec for p in args.records for rec in load_records(p)]
    except ValueError as err:
        console.print(f"[red]diwbench leaderboard: {err}[/red]")
        return 2
    ranked, notes = leaderboard.rank(records)
    if args.md:
        Path(args.md).write_text(leaderboard.to_markdown(ranked, notes))
    if args.html:
        Path(args.html).write_text(leaderboard.to_html(ranked, notes))
    for (task, suite), rows in ranked.items():
        console.print(f"{task} / {suite}: " + ", ".join(f"{i + 1}. {r['name']} {1000 * r['score']:+.1f} um"
                                                        for i, r in enumerate(rows)))
    for n in notes:
        console.print(f"[yellow]{n}[/yellow]")
    emit_json(args.json, {"boards": [{"task": t, "suite": s, "entries": rows} for (t, s), rows in ranked.items()],
                          "left_out": notes})
    return 0
