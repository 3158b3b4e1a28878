"""The `diwbench` command: one home for every tool (`diwbench demo`, `diwbench evaluate`, ...).

Each subcommand lives in its own module and defines `add_arguments(parser)` and
`run(args) -> int`; modules are imported only when their command runs, so that `diwbench
--help` stays fast. Packages built on the library add commands of their own through the entry
point group "diwbench.commands" (name = the command, value = such a module, which also defines
HELP, a line for `--help`): the PPO baseline adds `diwbench train` this way, and the library
never imports it.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("diwbench.cli.demo", "simulate printing the built-in square; write a PNG and a JSON summary"),
    "tasks": ("diwbench.cli.tasks", "list the registered tasks (ids for diwbench.make)"),
    "slice": ("diwbench.cli.slice", "slice a mesh or a built-in shape into target, outline and infill paths"),
    "run": ("diwbench.cli.run", "print one slice of a task with a policy and report its metrics"),
    "evaluate": ("diwbench.cli.evaluate", "a policy against the path planner on a task's slices, paired: the benchmark's score"),
    "suites": ("diwbench.cli.suites", "the benchmark's frozen held-out suites and their content hashes"),
    "leaderboard": ("diwbench.cli.leaderboard", "rank submission records into a leaderboard (markdown and a static HTML page)"),
    "compare": ("diwbench.cli.compare", "two controllers on a task's slices, paired under the same flow noise"),
    "export": ("diwbench.cli.export", "write the last policy of a PPO run as one file (a policy bundle)"),
    "calibrate": ("diwbench.cli.calibrate", "calibrate the path planner's speed for a task (to a file of yours)"),
    "noise-fit": ("diwbench.cli.noise_fit", "fit the flow-noise model to measured bead widths (to a file of yours)"),
    "noise-amplitude": ("diwbench.cli.noise_amplitude", "the flow-noise amplitude at which the simulated bead width varies as measured"),
    "print": ("diwbench.cli.print_cmd", "print a task's slice on a printer over its serial port (or fake://) and log it"),
    "camera": ("diwbench.cli.camera", "calibrate the camera above the bed (board, ink), check a calibration, show a frame"),
    "log": ("diwbench.cli.log", "show what a print log (MCAP) holds, also one cut short"),
    "replay": ("diwbench.cli.replay", "replay a print log's commands in the simulator and show where they differ"),
    "mismatch": ("diwbench.cli.mismatch", "where print logs and the simulator differ, which physics is left out, fitted and checked"),
    "bench": ("diwbench.cli.bench", "benchmarks (sim, slice, env, evaluate, policy, closed-loop, mismatch), each printing JSON"),
}
PLUGIN_GROUP = "diwbench.commands"


def plugin_commands() -> dict[str, tuple[str, str]]:
    """{name: (module, help)} of the commands that installed packages add (entry points of
    PLUGIN_GROUP); a built-in name is never replaced, and a plugin that fails to import is listed
    with the error as its help."""
    from importlib.metadata import entry_points

    found = {}
    for ep in entry_points(group=PLUGIN_GROUP):
        if ep.name in COMMANDS or ep.name in found:
            continue
        try:
            text = getattr(importlib.import_module(ep.value), "HELP", "")
        except Exception as err:  # a broken plugin must not break `diwbench --help`
            text = f"(unavailable: {type(err).__name__}: {err})"
        found[ep.name] = (ep.value, text)
    return found


def all_commands() -> dict[str, tuple[str, str]]:
    return {**COMMANDS, **plugin_commands()}


def build_parser(commands: dict[str, tuple[str, str]]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="diwbench", description=__doc__.splitlines()[0],
                                     epilog="`diwbench COMMAND --help` gives a command's options.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in commands.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = COMMANDS if argv and argv[0] in COMMANDS else all_commands()
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in commands:
        parser = build_parser(commands)
        if argv and argv[0] not in ("-h", "--help"):
            parser.error(f"unknown command {argv[0]!r}; choose one of: {', '.join(commands)}")
        parser.print_help()
        return 0
    name = argv[0]
    module = importlib.import_module(commands[name][0])
    parser = argparse.ArgumentParser(prog=f"diwbench {name}", description=commands[name][1])
    module.add_arguments(parser)
    args = parser.parse_args(argv[1:])
    return int(module.run(args) or 0)
