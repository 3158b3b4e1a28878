"""`diwbench tasks`: list the registered tasks and their settings, and any broken task spec.

A spec that does not read (an unknown key, a value of the wrong type, a file that is not TOML)
is listed with its error, naming the file, the table and the key; the command then exits with
status 1. The other tasks work as usual: only the broken one fails when it is used.
"""

from __future__ import annotations

import argparse

from diwbench.jsonio import add_json_argument, emit_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_json_argument(parser, "the resolved specs (a broken one as {id, error})")
    parser.add_argument("pattern", nargs="?", default="", help="only ids containing this text")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from diwbench.registry import spec, spec_errors, task_ids

    errors = spec_errors()
    rows = []
    for t in task_ids():
        if args.pattern.lower() in t.lower():
            rows.append({"id": t, "error": errors[t]} if t in errors else spec(t))
    broken_files = [{"file": k, "error": v} for k, v in errors.items() if k.startswith("tasks/")]
    if emit_json(args.json, rows + broken_files):
        return 1 if errors else 0
    table = Table(title="diwbench tasks (diwbench.make(id), or brax 'diwbench/<id>')")
    for col in ("id", "task", "material", "noise", "dataset", "split", "steps", "description"):
        table.add_column(col, no_wrap=col != "description")
    for s in rows:
        if "error" in s:
            table.add_row(s["id"], "[red]broken[/red]", "", "", "", "", "", f"[red]{escape(s['error'])}[/red]")
            continue
        ds = s.get("dataset", "")
        if s.get("dataset_kwargs"):
            ds += " " + ",".join(f"{k}={v}" for k, v in s["dataset_kwargs"].items())
        table.add_row(s["id"], s.get("task", ""), s.get("material", ""), f"{s.get('noise', 0):g}", ds,
                      s.get("split", ""), str(s.get("episode_limit", "")), s.get("description", ""))
    console = Console()
    if not console.is_terminal:
        console = Console(width=200)
    console.print(table)
    if errors:
        err = Console(stderr=True, soft_wrap=True)
        for message in errors.values():
            err.print(f"[red]diwbench tasks: {escape(message)}[/red]")
    return 1 if errors else 0
