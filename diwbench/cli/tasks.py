"""`diwbench tasks`: list the registered tasks and their settings."""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", nargs="?", const="-", metavar="FILE",
                        help="write the resolved specs as JSON to FILE (no FILE: to stdout)")
    parser.add_argument("pattern", nargs="?", default="", help="only ids containing this text")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from diwbench.jsonio import write_json
    from diwbench.registry import spec, task_ids

    specs = [spec(t) for t in task_ids() if args.pattern.lower() in t.lower()]
    if args.json:
        if args.json == "-":
            print(json.dumps(specs, indent=2))
        else:
            write_json(args.json, specs)
        return 0
    table = Table(title="diwbench tasks (diwbench.make(id), or brax 'diwbench/<id>')")
    for col in ("id", "task", "material", "noise", "dataset", "split", "steps", "description"):
        table.add_column(col, no_wrap=col != "description")
    for s in specs:
        ds = s.get("dataset", "")
        if s.get("dataset_kwargs"):
            ds += " " + ",".join(f"{k}={v}" for k, v in s["dataset_kwargs"].items())
        table.add_row(s["id"], s.get("task", ""), s.get("material", ""), f"{s.get('noise', 0):g}", ds,
                      s.get("split", ""), str(s.get("episode_limit", "")), s.get("description", ""))
    console = Console()
    if not console.is_terminal:
        console = Console(width=200)
    console.print(table)
    return 0
