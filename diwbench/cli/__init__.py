"""The `diwbench` command: one home for every tool (`diwbench demo`, `diwbench slice`, ...).

Each subcommand lives in its own module under `diwbench.cli` and defines
`add_arguments(parser)` and `run(args) -> int`; modules are imported only when their command
runs, so that `diwbench --help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("diwbench.cli.demo", "simulate printing the built-in square; write a PNG and a JSON summary"),
    "slice": ("diwbench.cli.slice", "slice a mesh or a built-in shape into target, outline and infill paths"),
    "tasks": ("diwbench.cli.tasks", "list the registered tasks (ids for diwbench.make)"),
    "run": ("diwbench.cli.run", "print one slice of a task with a policy and report its metrics"),
    "calibrate": ("diwbench.cli.calibrate", "calibrate the path-planner baseline's speed for a task"),
    "print": ("diwbench.cli.print_cmd", "print a task's slice on a printer over its serial port (or fake://) and log it"),
    "log": ("diwbench.cli.log", "show what a print log (MCAP) holds, also one cut short"),
    "mismatch": ("diwbench.cli.mismatch", "locate where a print log and the simulator differ, and fit the physics left out"),
    "replay": ("diwbench.cli.replay", "replay a print log's commands in the simulator and show where they differ"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="diwbench", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        parser = build_parser()
        if argv and argv[0] not in ("-h", "--help"):
            parser.error(f"unknown command {argv[0]!r}; choose one of: {', '.join(COMMANDS)}")
        parser.print_help()
        return 0
    name = argv[0]
    module = importlib.import_module(COMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"diwbench {name}", description=COMMANDS[name][1])
    module.add_arguments(parser)
    args = parser.parse_args(argv[1:])
    return int(module.run(args) or 0)
