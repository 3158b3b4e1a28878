"""`diwbench print`: print a task's slice on a printer over its serial port, and log it (MCAP).

    diwbench print --task Outline-v0 --slice 3 --profile printer.toml          # the path planner
    diwbench print --task Outline-v0 --slice 3 --port fake://                   # a stand-in printer
    diwbench print --task Outline-v0 --slice 3 --policy constant:1.0,0 --log logs/p3.mcap --json
    diwbench print --task Outline-v0 --slice 3 --profile printer.toml --camera 0 --calibration camera.json \\
        --policy runs/ppo/                                                      # closed loop, 8 Hz
    diwbench print --task Outline-Tiny-v0 --port "sim://?task=Outline-Tiny-v0" --camera virtual \\
        --calibration out/virtual-camera.json --policy width-feedback           # the virtual printer

Open-loop controllers (the calibrated path planner `baseline`, `constant:SPEED,OFFSET`, a
recorded log's actions `log:FILE.mcap`) run without a camera; with `--camera` the camera
watches them (the log gets its frames and views). Every other POLICY (`diwbench.control.spec`:
the feedback laws, a PPO run directory or bundle, `package.module:factory`) is closed loop and
needs `--camera` and its calibration: each step is decided from a fresh frame
(`diwbench.printer.closed_loop` states the timing rules). `--port sim://?task=...` is the
virtual printer, served on a pseudo-terminal that the driver opens as any serial device;
`--camera virtual[://?options]` looks at its bed (`renderer=mujoco` draws it with MuJoCo's
renderer: `diwbench.camera.virtual`). Every print is logged, by default to
logs/<task>-slice<N>-<UTC time>.mcap (never over an existing file without --force);
`diwbench replay LOG --noise off` compares it with the simulator, `diwbench mismatch LOG` fits
what the simulator leaves out.
"""

from __future__ import annotations

import argparse
import os

from diwbench.cli.arguments import nonnegative_int, positive_float, positive_int
from diwbench.jsonio import add_json_argument, emit_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diwbench.control.spec import POLICY_HELP

    parser.add_argument("--task", required=True, help="task id (`diwbench tasks` lists them)")
    parser.add_argument("--slice", type=int, default=0, help="index of the slice in the task's split (default 0)")
    parser.add_argument("--split", default=None, help="override the task's split (train, held_out, all)")
    parser.add_argument("--policy", default="baseline",
                        help="open loop: baseline (the calibrated path planner), constant:SPEED_MM_S,OFFSET_MM, "
                             f"log:FILE.mcap (a recorded log's actions); closed loop, with --camera: {POLICY_HELP}")
    parser.add_argument("--profile", metavar="FILE.toml", help="the printer's settings (docs/printer.md); default: "
                        "the built-in profile, whose port is fake://")
    parser.add_argument("--port", help="serial port or pyserial URL, fake:// (the stand-in) or sim://?task=TASK (the "
                                       "virtual printer) (overrides the profile's)")
    parser.add_argument("--baud", type=int, help="baud rate (overrides the profile's)")
    parser.add_argument("--camera", metavar="SOURCE", help="the camera: a device index, a URL, a video file, a folder "
                        "of images, or virtual (the virtual printer's bed) (overrides the profile's)")
    parser.add_argument("--calibration", metavar="CAMERA.json",
                        help="the camera's calibration (`diwbench camera calibrate`; overrides the profile's)")
    parser.add_argument("--rate-hz", type=positive_float, default=8.0, help="the control rate (default 8 Hz)")
    parser.add_argument("--max-frame-age-ms", type=positive_float, default=None,
                        help="a frame older than this is stale (default: one control period)")
    parser.add_argument("--max-stale", type=nonnegative_int, default=3,
                        help="held steps (no fresh frame) in a row before the print stops (default 3)")
    parser.add_argument("--max-missed", type=nonnegative_int, default=5,
                        help="missed deadlines in a row before the print stops (default 5)")
    parser.add_argument("--frames-every", type=nonnegative_int, default=1,
                        help="log the raw camera frame and the bed image every N steps (0: none; default 1)")
    parser.add_argument("--max-steps", type=positive_int, default=None,
                        help="step limit, >= 1 (default: the task's episode_limit)")
    parser.add_argument("--log", metavar="OUT.mcap", help="the print log (default logs/<task>-slice<N>-<UTC>.mcap)")
    parser.add_argument("--force", action="store_true", help="write the log over an existing file of that name")
    add_json_argument(parser, "the outcome")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def is_open_loop(policy: str) -> bool:
    return policy in ("baseline", "planner") or policy.startswith(("constant:", "log:"))


def open_loop_actions(policy: str, env):
    """actions(t) -> (2,) for `policy` (see --policy), and a JSON description; ValueError naming
    the policy if it is not an open-loop one."""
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
    raise ValueError(f"--policy {policy!r}: a closed-loop controller reads the camera: give --camera SOURCE and its "
                     f"--calibration (or the profile's camera and camera_calibration)")


def _transcript(log, session):
    """The driver's on_line: every line sent and received into the log's G-code transcript."""
    def on_line(direction: str, text: str) -> None:
        if log is not None and not log.closed:
            log.write_gcode("sent" if direction == ">" else "received", text, session.print_time())
    return on_line


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    import diwbench
    from diwbench.camera.source import CameraError
    from diwbench.printer import PrinterDriver, PrinterError, PrinterProfile, load_profile
    from diwbench.printer.session import PrintSession, sigterm_raises
    from diwbench.recording import LogExistsError, PrintLogError, default_log_path

    console = Console(stderr=True, soft_wrap=True)
    virtual = port = camera = None
    try:
        if args.log is not None and not args.log.endswith(".mcap"):
            raise ValueError(f"--log {args.log}: expected a .mcap file name")
        extra = {"port": args.port, "baud": args.baud, "camera": args.camera, "camera_calibration": args.calibration}
        profile = (load_profile(args.profile, **extra) if args.profile
                   else PrinterProfile(**{k: v for k, v in extra.items() if v is not None}))
        closed = not is_open_loop(args.policy)
        if closed and not profile.camera:
            raise ValueError(f"--policy {args.policy!r} is closed loop: it reads the camera; give --camera SOURCE and "
                             f"--calibration FILE (or the profile's camera and camera_calibration)")
        if profile.camera and not profile.camera_calibration:
            raise ValueError(f"--camera {profile.camera}: the camera needs its calibration (--calibration FILE, "
                             f"from `diwbench camera calibrate`)")
        overrides = {"split": args.split} if args.split else {}
        if closed:
            from diwbench.control.spec import env_overrides_for

            overrides = {**env_overrides_for([args.policy]), **overrides}
        env = diwbench.make(args.task, **overrides)
        if not 0 <= args.slice < env.n_slices:
            raise ValueError(f"--slice must be in [0, {env.n_slices}) for {args.task} ({env.split}), got {args.slice}")
        if closed:
            from diwbench.control.spec import parse_policy

            policy_fn, info = parse_policy(args.policy, env)
            actions = None
        else:
            actions, info = open_loop_actions(args.policy, env)
            policy_fn = None
        calibration = None
        if profile.camera:
            from diwbench.camera.calibration import load_calibration
            from diwbench.camera.observe import CameraObserver

            calibration = load_calibration(profile.camera_calibration)
            observer = CameraObserver(env, calibration)
        if profile.port.startswith("sim://"):
            from diwbench.printer.simulated import SimulatedPrinter
            from diwbench.printer.virtual_port import VirtualPort

            with console.status("starting the virtual printer (compiling its simulator)"):
                virtual = SimulatedPrinter.from_url(profile.port)
            port = VirtualPort(virtual)
        if profile.camera:
            from diwbench.camera.source import open_camera
            from diwbench.printer.closed_loop import CameraLoop, LoopRules

            if (profile.camera == "virtual" or profile.camera.startswith("virtual://")) and virtual is None:
                raise ValueError(f"--camera {profile.camera}: the virtual camera looks at the virtual printer's bed; "
                                 f"use it with --port sim://?task=...")
            camera = open_camera(profile.camera, virtual=None if virtual is None else virtual.plant)
            rules = LoopRules(rate_hz=args.rate_hz, max_stale=args.max_stale, max_missed=args.max_missed,
                              max_frame_age_s=None if args.max_frame_age_ms is None else args.max_frame_age_ms / 1e3)
            loop = CameraLoop(env, args.slice, camera, observer, policy_fn, rules=rules)
        else:
            loop = None
        session = PrintSession(profile, env, args.slice, actions, max_steps=args.max_steps, policy_name=args.policy,
                               camera=loop, frames_every=args.frames_every)
    except (ValueError, PrintLogError, CameraError) as err:
        for thing in (camera, port):
            if thing is not None:
                thing.close()
        console.print(f"[red]diwbench print: {err}[/red]")
        return 2
    log_path = args.log or str(default_log_path(f"{args.task}-slice{args.slice}"))
    outcome = {"task": args.task, "slice": args.slice, "split": env.split, "port": profile.port, **info,
               "camera": profile.camera or None, "closed_loop": closed, "connected": False, "resends": 0}
    # the log first: every attempt leaves one, also one whose port never opens
    try:
        extra_meta = {}
        if virtual is not None:
            extra_meta["virtual_printer"] = {"url": profile.port, "note": "a virtual printer: the simulator is its plant "
                                             "(diwbench.printer.simulated), not a physical machine"}
        log = session.open_log(log_path, env_overrides=overrides, seed=None, overwrite=args.force, **extra_meta)
    except LogExistsError as err:
        for thing in (camera, port):
            if thing is not None:
                thing.close()
        console.print(f"[red]diwbench print: {err}; nothing was sent[/red]")
        return 2
    except OSError as err:
        for thing in (camera, port):
            if thing is not None:
                thing.close()
        console.print(f"[red]diwbench print: cannot write the log {log_path}: {err}; nothing was sent[/red]")
        return 1
    printer = None
    code = 0
    try:
        with sigterm_raises():  # SIGTERM stops the print as Ctrl-C does, from the first byte sent
            try:
                printer = PrinterDriver.open(port.path if port is not None else profile.port, profile.baud,
                                             reply_timeout_s=profile.reply_timeout_s, max_resends=profile.max_resends,
                                             boot_wait_s=profile.boot_wait_s, limits_mm=profile.limits_mm,
                                             on_line=_transcript(log, session))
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
        for thing in (camera, port):
            if thing is not None:
                thing.close()
    outcome.update(session.outcome, log=log_path)
    outcome["log_complete"] = _log_is_complete(log_path)
    if virtual is not None:
        outcome["virtual_printer"] = {"moves": virtual.plant.moves, "plant_time_s": virtual.plant.time_s}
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
        printer = f"stopped after {steps} steps ({outcome.get('error')}); {describe_stop(outcome.get('stop'))}"
    cam = outcome.get("camera") if isinstance(outcome.get("camera"), dict) else None
    if cam and (cam.get("held_steps") or cam.get("missed_deadlines")):
        printer += (f"; {cam['held_steps']} steps held for want of a fresh frame, "
                    f"{cam['missed_deadlines']} deadlines missed")
    log = outcome.get("log")
    if outcome.get("log_complete"):
        where = f"the log is {log}"
    elif log and os.path.exists(log):
        where = f"the log {log} is incomplete (`diwbench log {log}` reads what it holds)"
    else:
        where = "no log was written"
    return f"{printer}; {where}"
