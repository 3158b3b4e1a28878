"""`diwbench export`: the last policy of a PPO run directory as one file, a policy bundle
(`diwbench.control.bundle`), which every tool takes in place of the run.

    diwbench export --checkpoint runs/outline              # -> runs/outline/policy.tar.gz
"""

from __future__ import annotations

import argparse

from diwbench.jsonio import add_json_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="run dir, its checkpoints/ dir or a checkpoint step dir")
    parser.add_argument("--out", help="bundle file to write (default <run>/policy.tar.gz)")
    add_json_argument(parser, "the summary (path, bytes, sha256, step)")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from diwbench.control.checkpoint import export
    from diwbench.jsonio import emit_json

    console = Console(stderr=True, soft_wrap=True)
    try:
        with console.status(f"exporting the last policy of {args.checkpoint}"):
            result = export(args.checkpoint, args.out)
    except ValueError as err:
        console.print(f"[red]diwbench export: {err}[/red]")
        return 2
    except OSError as err:  # a checkpoint folder without its parameters, an output that cannot be written
        console.print(f"[red]diwbench export: {args.checkpoint}: {err}[/red]")
        return 2
    console.print(f"wrote {result['bundle']} ({result['bytes']:,} bytes, step {result['step']:,}, "
                  f"sha256 {result['sha256'][:12]})")
    emit_json(args.json, result)
    return 0
