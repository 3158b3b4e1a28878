"""`diwbench print`: print a task's slice on a printer over its serial port, and log it (MCAP).

    diwbench print --task Outline-v0 --slice 3 --profile printer.toml          # the path planner
    diwbench print --task Outline-v0 --slice 3 --port fake://                   # a stand-in printer
    diwbench print --task Outline-v0 --slice 3 --policy constant:1.0,0 --log logs/p3.mcap --json

The controllers are open loop (the calibrated path planner, a constant command, or the actions
of a recorded log), since no camera is read yet. Every print is logged, by default to
logs/<task>-slice<N>-<UTC time>.mcap; `diwbench replay LOG --noise off` compares it with the
simulator.
"""

from __future__ import annotations

import argparse
import datetime

from diwbench.jsonio import emit_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", required=True, help="task id (`diwbench tasks` lists them)")
    parser.add_argument("--slice", type=int, default=0, help="index of the slice in the task's split (default 0)")
    parser.add_argument("--split", default=None, help="override the task's split (train, held_out, all)")
    parser.add_argument("--policy", default="baseline",
                        help="baseline (the calibrated path planner), constant:SPEED_MM_S,OFFSET_MM, or log:FILE.mcap "
                             "(a recorded log's actions)")
    parser.add_argument("--profile", metavar="FILE.toml", help="the printer's settings (docs/printer.md); default: "
                        "the built-in profile, whose port is fake://")
    parser.add_argument("--port", help="serial port or pyserial URL, or fake:// (overrides the profile's)")
    parser.add_argument("--baud", type=int, help="baud rate (overrides the profile's)")
    parser.add_argument("--max-steps", type=int, default=None, help="step limit (default: the task's episode_limit)")
    parser.add_argument("--log", metavar="OUT.mcap", help="the print log (default logs/<task>-slice<N>-<UTC>.mcap)")
    parser.add_argument("--json", nargs="?", const="-", metavar="FILE",
                        help="write the outcome as JSON to FILE (no FILE: to stdout)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def open_loop_actions(policy: str, env):
    """actions(t) -> (2,) for `policy` (see --policy), and a JSON description; ValueError naming
    the policy if it is not an open-loop one this command can run."""
    import numpy as np

    from diwbench.control import calibration, planner

    if policy in ("baseline", "planner"):
        speed = calibration.speed_for(env)
        a = np.asarray(planner.action_for(speed, 0.0))
        return (lambda t: a), {"policy": "baseline", "speed_mm_s": speed}
    if policy.startswith("constant:"):
        from diwbench.control.spec import constant_command

        speed, offset = constant_command(policy)
        a = np.asarray(planner.action_for(speed, offset))
        return (lambda t: a), {"policy": "constant", "speed_mm_s": speed, "offset_mm": offset}
    if policy.startswith("log:"):
        from diwbench.recording import read_print_log

        recorded = read_print_log(policy[len("log:"):]).action
        if len(recorded) == 0:
            raise ValueError(f"--policy {policy!r}: the log has no steps")
        return (lambda t: recorded[min(t, len(recorded) - 1)]), {"policy": "log", "steps": int(len(recorded))}
    raise ValueError(f"--policy {policy!r}: this command runs open-loop controllers only (baseline, "
                     f"constant:SPEED,OFFSET, log:FILE.mcap); closed-loop ones need the camera, which it does not read yet")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    import diwbench
    from diwbench.printer import PrinterDriver, PrinterError, PrinterProfile, load_profile
    from diwbench.printer.session import print_slice
    from diwbench.recording import PrintLogError

    console = Console(stderr=True)
    try:
        overrides = {"split": args.split} if args.split else {}
        env = diwbench.make(args.task, **overrides)
        if not 0 <= args.slice < env.n_slices:
            raise ValueError(f"--slice must be in [0, {env.n_slices}) for {args.task} ({env.split}), got {args.slice}")
        actions, info = open_loop_actions(args.policy, env)
        extra = {"port": args.port, "baud": args.baud}
        profile = (load_profile(args.profile, **extra) if args.profile
                   else PrinterProfile(**{k: v for k, v in extra.items() if v is not None}))
    except (ValueError, PrintLogError) as err:
        console.print(f"[red]diwbench print: {err}[/red]")
        return 2
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    log_path = args.log or f"logs/{args.task}-slice{args.slice}-{stamp}.mcap"
    limit = args.max_steps or env.episode_limit
    outcome = {"task": args.task, "slice": args.slice, "split": env.split, "port": profile.port, **info}
    try:
        with PrinterDriver.open(profile.port, profile.baud, reply_timeout_s=profile.reply_timeout_s,
                                max_resends=profile.max_resends) as printer, \
                Progress(TextColumn("[bold]printing"), BarColumn(), MofNCompleteColumn(), TextColumn("steps"),
                         TimeElapsedColumn(), console=console, disable=args.no_progress) as bar:
            task = bar.add_task("print", total=limit)
            res = print_slice(printer, profile, env, args.slice, actions, log_path=log_path, max_steps=limit,
                              policy_name=args.policy, on_step=lambda t, n: bar.update(task, completed=t),
                              metadata={"env_overrides": overrides, "seed": None})
            outcome.update(res, resends=printer.resends)
    except PrinterError as err:
        console.print(f"[red]diwbench print: {err}[/red]\nthe dispenser was switched off; the log is {log_path}")
        return 1
    except KeyboardInterrupt:
        console.print(f"[yellow]diwbench print: stopped; the dispenser was switched off; the log is {log_path}[/yellow]")
        return 130
    if not emit_json(args.json, outcome):
        console.print(f"{args.task} slice {args.slice} on {profile.port}: {outcome['steps']} steps, "
                      f"{'finished' if outcome['finished'] else 'not finished'}; log {log_path}")
    return 0
