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
import os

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
    from diwbench.printer.session import PrintSession, sigterm_raises
    from diwbench.recording import PrintLogError

    console = Console(stderr=True)
    try:
        overrides = {"split": args.split} if args.split else {}
        env = diwbench.make(args.task, **overrides)
        if not 0 <= args.slice < env.n_slices:
            raise ValueError(f"--slice must be in [0, {env.n_slices}) for {args.task} ({env.split}), got {args.slice}")
        if args.max_steps is not None and args.max_steps < 1:
            raise ValueError(f"--max-steps must be a whole number >= 1, got {args.max_steps}")
        actions, info = open_loop_actions(args.policy, env)
        extra = {"port": args.port, "baud": args.baud}
        profile = (load_profile(args.profile, **extra) if args.profile
                   else PrinterProfile(**{k: v for k, v in extra.items() if v is not None}))
        session = PrintSession(profile, env, args.slice, actions, max_steps=args.max_steps, policy_name=args.policy)
    except (ValueError, PrintLogError) as err:
        console.print(f"[red]diwbench print: {err}[/red]")
        return 2
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    log_path = args.log or f"logs/{args.task}-slice{args.slice}-{stamp}.mcap"
    outcome = {"task": args.task, "slice": args.slice, "split": env.split, "port": profile.port, **info,
               "connected": False, "resends": 0}
    # the log first: every attempt leaves one, also one whose port never opens
    try:
        log = session.open_log(log_path, env_overrides=overrides, seed=None)
    except OSError as err:
        console.print(f"[red]diwbench print: cannot write the log {log_path}: {err}; nothing was sent[/red]")
        return 1
    printer = None
    code = 0
    try:
        with sigterm_raises():  # SIGTERM stops the print as Ctrl-C does, from the first byte sent
            try:
                printer = PrinterDriver.open(profile.port, profile.baud, reply_timeout_s=profile.reply_timeout_s,
                                             max_resends=profile.max_resends, boot_wait_s=profile.boot_wait_s,
                                             limits_mm=profile.limits_mm)
            except BaseException as err:
                log.write_summary(steps=0, finished=False, error=f"not connected: {type(err).__name__}: {err}")
                log.close()
                raise
            outcome["connected"] = True
            with Progress(TextColumn("[bold]printing"), BarColumn(), MofNCompleteColumn(), TextColumn("steps"),
                          TimeElapsedColumn(), console=console, disable=args.no_progress) as bar:
                task = bar.add_task("print", total=session.limit)
                session.on_step = lambda t, n: bar.update(task, completed=t)
                session.run(printer, log)
    except PrinterError as err:
        console.print(f"[red]diwbench print: {err}[/red]")
        code = 1
    except KeyboardInterrupt as err:
        console.print(f"[yellow]diwbench print: {err or 'stopped (Ctrl-C)'}[/yellow]")
        code = 130
    except Exception as err:  # noqa: BLE001 - reported with what became of the printer and the log
        console.print(f"[red]diwbench print: {type(err).__name__}: {err}[/red]")
        code = 1
    finally:
        if printer is not None:
            outcome["resends"] = printer.resends
            printer.close()
    outcome.update(session.outcome, log=log_path)
    outcome["log_complete"] = _log_is_complete(log_path)
    message = end_message(outcome)
    emit_json(args.json, {**outcome, "exit_code": code, "message": message})
    style = "green" if code == 0 and outcome["finished"] else ("yellow" if code in (0, 130) else "red")
    console.print(f"[{style}]{message}[/{style}]")  # on stderr, beside any JSON on stdout
    return code


def _log_is_complete(path: str) -> bool:
    from diwbench.recording import PrintLogError, read_print_log

    try:
        return bool(read_print_log(path).complete)
    except (PrintLogError, OSError, ValueError):
        return False


def end_message(outcome: dict) -> str:
    """What became of the print, the printer and the log, in words, from what is known (a
    session's outcome, whether the port opened, whether the log reads back whole)."""
    from diwbench.printer.session import describe_stop

    steps = outcome.get("steps", 0)
    if not outcome.get("connected"):
        printer = "the printer was not connected, so nothing was sent to it"
    elif outcome.get("error") is None and outcome.get("stop"):
        ended = "printed to the route's end" if outcome.get("finished") else "stopped at the step limit"
        printer = f"{ended} after {steps} steps; {describe_stop(outcome['stop'])}"
    else:
        printer = f"stopped after {steps} steps; {describe_stop(outcome.get('stop'))}"
    log = outcome.get("log")
    if outcome.get("log_complete"):
        where = f"the log is {log}"
    elif log and os.path.exists(log):
        where = f"the log {log} is incomplete (`diwbench log {log}` reads what it holds)"
    else:
        where = "no log was written"
    return f"{printer}; {where}"
