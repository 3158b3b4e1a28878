"""Print a task's slice on a printer, step by step as the environment does, and log it (MCAP).

    env = diwbench.make("Outline-v0")
    with PrinterDriver.open(profile.port, profile.baud) as printer:
        print_slice(printer, profile, env, 3, actions=planner_actions, log_path="logs/printer-3.mcap")

Each control step is the env's (`diwbench.envs.route.advance`): one G1 of 0.315 mm along the
route at the commanded speed, moved sideways by the commanded offset; at a run's end the
dispenser stops, the nozzle lifts, travels to the next run and lowers, and the dispenser starts
again. The dispenser switches where the plan says: unless the profile says its dispenser
commands are planned with the moves (`dispense_synchronised`), each switch waits for the queued
moves first (M400), since Marlin's M42 acts at once, ahead of them.

The actions come from a function of the step index (`PrintSession.actions`): this session has
no camera, so the controllers it runs are open loop (the path planner, a constant command, a
recorded action sequence); a controller that reads a camera frame per step plugs in there. The
log's steps carry the commanded moves and the time the firmware accepted each; the flow and the
view stay unknown (null) until a camera is read.

Before anything is sent, every point the print can reach is checked against the machine's
travel (`PrinterProfile.machine_min_mm` / `machine_max_mm`). Whatever ends the print (the route's
end, the step limit, an error, Ctrl-C, SIGTERM) the dispenser is switched off and the nozzle
lifted: at the end of the route or the step limit in order, after the last move; after a fault
at once, with the link brought back into step first (no stale reply is taken for the stop's,
and no print move is sent again). A second Ctrl-C or SIGTERM during that stop sends M112, as
does a stop the printer does not acknowledge. The log is closed with a summary that says why
the print ended and how the stop went.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from typing import Any, Callable

import jax.numpy as jnp
import numpy as np

from diwbench.envs import route as route_lib
from diwbench.envs.print_env import MAX_OFFSET_MM, STEP_MM, action_speed
from diwbench.printer.closed_loop import ControlFault
from diwbench.printer.driver import PrinterDriver, PrinterError
from diwbench.printer.profile import PrinterProfile


class PrintInterrupted(KeyboardInterrupt):
    """A stop signal (SIGTERM) during a print, raised where the print is, as Ctrl-C's
    KeyboardInterrupt is, so that the print stops the same safe way."""


def _raise_on(signum, frame):
    raise PrintInterrupted(f"stopped by {signal.Signals(signum).name}")


@contextlib.contextmanager
def sigterm_raises():
    """SIGTERM raises PrintInterrupted while the print runs (main thread only: elsewhere Python
    does not deliver signals, and the caller's handlers stay)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_on)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def _signals_held(raise_after: bool):
    """Ctrl-C and SIGTERM wait while the log is closed (a log cut in its footer is the one thing
    a signal must not cause); one that came is raised afterwards if `raise_after` (else the
    error already on its way is the one to report)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    handler = lambda signum, frame: came.append(signum)
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if came and raise_after:
            raise PrintInterrupted(f"stopped by {signal.Signals(came[0]).name}")


def check_travel(profile: PrinterProfile, env, slice_index: int) -> None:
    """ValueError, naming the profile's keys, if any point the print of `slice_index` can reach
    (its route, moved up to the largest offset sideways, from the print height up to the lift)
    lies outside the machine's travel."""
    route = route_lib.take(env.routes, int(slice_index))
    pts = np.concatenate([np.asarray(route.start), np.asarray(route.end)])
    lo_xy, hi_xy = pts.min(axis=0) - MAX_OFFSET_MM, pts.max(axis=0) + MAX_OFFSET_MM
    z_print = float(env.sim.config.print_height_mm)
    lo = profile.to_printer((lo_xy[0], lo_xy[1], z_print))
    hi = profile.to_printer((hi_xy[0], hi_xy[1], z_print + profile.lift_mm))
    for axis, a, b, mn, mx in zip("xyz", lo, hi, profile.machine_min_mm, profile.machine_max_mm):
        if a < mn or b > mx:
            raise ValueError(
                f"printer profile {profile.name}: slice {slice_index} would go to {axis} = {a:.3f} .. {b:.3f} mm, "
                f"outside the machine's travel [{mn:g}, {mx:g}] mm (machine_min_mm / machine_max_mm); "
                f"move bed_origin_mm (now {list(profile.bed_origin_mm)}) or correct z_offset_mm / lift_mm")


class PrintSession:
    """One print of slice `slice_index` of `env`'s split on a printer with `profile`.
    actions(t) -> (2,) in [-1, 1] (speed, offset), as the env takes them. ValueError at once
    for a bad slice index or a print that would leave the machine's travel.

    `outcome` says how far it got, also after an error: steps, finished, ended_by ("route end",
    "step limit", or the error), stop (how the printer was made safe: dispenser_off, lifted,
    emergency_stop, problem) and log."""

    def __init__(self, profile: PrinterProfile, env, slice_index: int, actions: Callable[[int], np.ndarray] | None,
                 *, max_steps: int | None = None, policy_name: str = "", on_step: Callable[[int, int], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, camera=None, frames_every: int = 1,
                 sleep: Callable[[float], None] = time.sleep):
        if not 0 <= int(slice_index) < env.n_slices:
            raise ValueError(f"slice_index must be in [0, {env.n_slices}), got {slice_index}")
        if max_steps is not None and int(max_steps) < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        if actions is None and (camera is None or not camera.closed):
            raise ValueError("a print needs open-loop actions or a camera loop with a policy (closed loop)")
        if int(frames_every) < 0:
            raise ValueError(f"frames_every must be >= 0 (0: no raw frames in the log), got {frames_every}")
        check_travel(profile, env, slice_index)
        self.profile, self.env, self.slice_index = profile, env, int(slice_index)
        self.actions, self.policy_name, self.on_step, self.clock = actions, policy_name, on_step, clock
        self.camera, self.frames_every, self.sleep = camera, int(frames_every), sleep
        self.limit = int(max_steps or env.episode_limit)
        self.outcome: dict[str, Any] = {"steps": 0, "finished": False, "ended_by": None, "error": None,
                                        "stop": None, "log": None}
        self._dispensing = False
        self._xy = None  # the nozzle's last commanded xy (bed frame), once it has moved
        self._lifted = True
        self.t0: float | None = None  # the print's start on `clock` (print time 0)
        self._pending: dict[str, Any] | None = None  # a step written once the look after it is taken

    def print_time(self) -> float:
        """Seconds since the print started (0 before it has)."""
        return 0.0 if self.t0 is None else max(self.clock() - self.t0, 0.0)

    def open_log(self, path: str, **metadata):
        """The print log at `path` (`PrintLogWriter`), with this print's metadata."""
        from diwbench.recording import PrintLogWriter

        p, env = self.profile, self.env
        if self.camera is not None:
            metadata.setdefault("camera_calibration", self.camera.observer.calibration.to_dict())
            metadata.setdefault("control_rules", {"rate_hz": self.camera.rules.rate_hz,
                                                  "max_frame_age_s": self.camera.rules.frame_age_s,
                                                  "max_stale": self.camera.rules.max_stale,
                                                  "max_missed": self.camera.rules.max_missed,
                                                  "closed_loop": self.camera.closed})
        self.t0 = self.clock()
        writer = PrintLogWriter(
            path, source="printer", task=getattr(env, "task_id", None), slice=self.slice_index, split=env.split,
            policy=self.policy_name, profile={"name": p.name, "port": p.port, "bed_origin_mm": list(p.bed_origin_mm),
                                              "z_offset_mm": p.z_offset_mm,
                                              "dispense_synchronised": p.dispense_synchronised},
            start_time_ns=time.time_ns(), **metadata)
        self.outcome["log"] = path
        return writer

    # ---- the print -----------------------------------------------------------------------------
    def run(self, printer: PrinterDriver, log=None) -> dict[str, Any]:
        """Print, logging each step to `log` (a `PrintLogWriter` or None), which is closed at the
        end with the summary. Returns `outcome`; an error (or Ctrl-C, SIGTERM) is raised after
        the printer is made safe and the log closed."""
        out = self.outcome
        with sigterm_raises():
            try:
                self._print(printer, log)
            except BaseException as err:  # an error, Ctrl-C or SIGTERM: make the printer safe, then report
                out["ended_by"] = out["error"] = f"{type(err).__name__}: {err}"
                out["stop"] = self._stop_now(printer)
                raise
            finally:
                if log is not None:
                    with _signals_held(raise_after=out["error"] is None):
                        self._flush_pending(log, None)
                        if self.camera is not None:
                            out["camera"] = {"held_steps": self.camera.stale_steps,
                                             "missed_deadlines": self.camera.missed_deadlines}
                        log.write_summary(steps=out["steps"], finished=out["finished"], error=self._summary_error())
                        log.close()
        return out

    def _flush_pending(self, log, look) -> None:
        """Write the step waiting for the look after it (with that look's view; without one, the
        print ended first: the last view taken, and an event that says so)."""
        rec, self._pending = self._pending, None
        if rec is None or log is None:
            return
        view = look.view if look is not None else (self.camera.last.view if self.camera.last is not None else None)
        if look is None:
            log.write_event("warning", f"step {rec['step']}'s view is the last one the camera gave before the print "
                            f"ended, taken before the step", rec["time_s"])
        log.write_step(**rec, view=view)

    def _print(self, printer: PrinterDriver, log) -> None:
        p, out, cam = self.profile, self.outcome, self.camera
        route = route_lib.take(self.env.routes, self.slice_index)
        z_print = float(self.env.sim.config.print_height_mm)
        lifted_z = z_print + p.lift_mm
        s = route.first_s
        start_xy = np.asarray(route_lib.point_at(route, s)[0])
        if self.t0 is None:
            self.t0 = self.clock()
        recent = np.tile(np.asarray(self.env._initial_action(), np.float32)[None], (self.env.action_history, 1))
        if cam is not None:
            cam.warm_up(recent)
        for line in (*p.start_gcode, "G21", "G90"):  # the moves below are absolute, in mm, whatever the start left
            printer.send(line)
        self._move(printer, start_xy, lifted_z, p.travel_feed_mm_s)
        self._move(printer, start_xy, z_print, p.travel_feed_mm_s)
        motion_end = self.clock()  # the session's estimate of when the queued moves are done
        last_ok = None  # when the printer acknowledged the last print move (the loop's clock)
        continuing = False  # the last command was a print move the next step continues
        for t in range(self.limit):
            look, deadline = None, (motion_end if continuing else None)
            if cam is not None:
                if deadline is not None:  # decide one period before the queued moves run out
                    wait = deadline - cam.rules.period_s - self.clock()
                    if wait > 0:
                        self.sleep(wait)
                else:
                    self._wait_moves(printer)  # a run's first step: decided with the nozzle at rest
                look = cam.look(t, float(s), self._xy, recent, not_before=last_ok)
                self._flush_pending(log, look)
            if cam is not None and cam.closed:
                a, _ = cam.decide(look, recent[0])
            else:
                a = self.actions(t)
            a = np.clip(np.nan_to_num(np.asarray(a, np.float32).reshape(2)), -1.0, 1.0)
            speed = float(action_speed(jnp.asarray(a[0])))
            offset = float(MAX_OFFSET_MM * a[1])
            adv = route_lib.advance_jit(route, s, STEP_MM, jnp.float32(offset))
            self._switch(printer, True)
            feed = min(speed, p.max_feed_mm_s)
            t_cmd = self.clock()
            from_xy = self._xy
            self._move(printer, np.asarray(adv.xy), z_print, feed)
            t_ok = last_ok = self.clock()
            missed = deadline is not None and t_ok > deadline
            motion_end = max(t_ok, motion_end) + float(np.hypot(*(np.asarray(adv.xy) - np.asarray(from_xy)))) / feed
            run_done, path_done = bool(adv.run_done), bool(adv.path_done)
            continuing = not run_done
            # where the step leaves the nozzle, as the env's step: at the next run's start after
            # a travel, lifted after the last step
            end_xy = adv.next_xy if run_done and not path_done else adv.xy
            nozzle = (float(end_xy[0]), float(end_xy[1]), lifted_z if path_done else z_print)
            if run_done:
                self._switch(printer, False)
                self._move(printer, np.asarray(adv.xy), lifted_z, p.travel_feed_mm_s)
            if run_done and not path_done:
                self._move(printer, np.asarray(adv.next_xy), lifted_z, p.travel_feed_mm_s)
                self._move(printer, np.asarray(adv.next_xy), z_print, p.travel_feed_mm_s)
            record = dict(step=t, time_s=self.print_time(), action=a, speed_mm_s=speed, offset_mm=offset,
                          nozzle_mm=nozzle, done=path_done)
            if cam is not None:
                self._log_look(printer, log, look, a, t_cmd, t_ok, missed)
                self._pending = record  # written with the look after the step, its view
            elif log is not None:
                log.write_step(**record)
            out["steps"] = t + 1
            if cam is not None:
                cam.deadline(missed)  # a fault after the step is sent and logged
            if self.on_step is not None:
                self.on_step(out["steps"], self.limit)
            recent = np.concatenate([a[None], recent[:-1]])
            s = adv.s_next
            if path_done:
                out["finished"] = True
                break
        out["ended_by"] = "route end" if out["finished"] else "step limit"
        # the end, in order after the last move: dispenser off, nozzle up, the profile's end
        self._switch(printer, False)
        if not self._lifted:
            self._move(printer, self._xy, lifted_z, p.travel_feed_mm_s)
        for line in p.end_gcode:
            printer.send(line)
        out["stop"] = {"dispenser_off": True, "lifted": True, "emergency_stop": False, "problem": None}
        if cam is not None and self._pending is not None:
            self._wait_moves(printer)
            try:
                final = cam.look(out["steps"], float(s), self._xy, recent, not_before=self.clock())
            except ControlFault as err:  # the print is done: the last step keeps the view before it
                log is not None and log.write_event("warning", f"no look after the last step: {err}", self.print_time())
                final = None
            self._flush_pending(log, final)

    def _wait_moves(self, printer: PrinterDriver) -> None:
        printer.wait_for_moves()

    def _log_look(self, printer: PrinterDriver, log, look, action, t_cmd: float, t_ok: float, missed: bool) -> None:
        """The look a step was decided on, and how: its frame and bed image, the stages' latency,
        the position the printer reports (M114), the timing rules' verdicts."""
        from diwbench.recording import schema as S

        reported = None
        try:
            x, y, z = printer.position()
            ox, oy, oz = self.profile.bed_origin_mm
            reported = (x - ox, y - oy, z - oz - self.profile.z_offset_mm)
        except PrinterError as err:
            if printer.lost or printer.halted:
                raise
            if log is not None:
                log.write_event("warning", f"step {look.step}: no position from the printer ({err})", self.print_time())
        if log is None:
            return
        stages = dict(look.stages_ms, command=1e3 * (t_ok - t_cmd))
        stages.setdefault("policy", 0.0)
        frame_t = None if look.frame is None or self.t0 is None else max(look.frame.time_s - self.t0, 0.0)
        if self.frames_every and look.step % self.frames_every == 0 and look.frame is not None:
            log.write_image(S.CAMERA_TOPIC, look.frame.image, frame_t if frame_t is not None else self.print_time())
            log.write_image(S.BED_IMAGE_TOPIC, look.seen.bed, frame_t if frame_t is not None else self.print_time())
        log.write_control(step=look.step, time_s=max(t_ok - self.t0, 0.0), stages_ms=stages,
                          frame_to_command_ms=1e3 * (t_ok - look.frame_ready_s), deadline_missed=missed,
                          stale=look.stale, action=action, frame_index=None if look.frame is None else look.frame.index,
                          frame_time_s=frame_t, frame_age_ms=look.frame_age_ms, reported_mm=reported)
        if missed:
            log.write_event("warning", f"step {look.step}: the command went out after the queued moves had run out "
                            f"(a missed deadline: the nozzle stopped)", self.print_time())
        if look.stale:
            log.write_event("warning", f"step {look.step}: no fresh frame (the newest was {look.frame_age_ms:.0f} ms "
                            f"old): the last action was held", self.print_time())

    def _move(self, printer: PrinterDriver, xy, z: float, feed_mm_s: float) -> None:
        printer.move_to(self.profile.to_printer((float(xy[0]), float(xy[1]), z)), feed_mm_s)
        self._xy = (float(xy[0]), float(xy[1]))
        self._lifted = z > float(self.env.sim.config.print_height_mm) + 1e-6

    def _switch(self, printer: PrinterDriver, on: bool) -> None:
        """The dispenser on or off where the moves sent so far end: M400 first unless the
        firmware plans the dispenser's commands with the moves."""
        if on == self._dispensing:
            return
        key = "dispense_on" if on else "dispense_off"
        if not self.profile.dispense_synchronised:
            printer.wait_for_moves()
        try:
            printer.send(getattr(self.profile, key))
        except PrinterError as err:
            if "does not know" in str(err):
                raise PrinterError(f"{err}; the profile's {key} must be a command this firmware runs") from None
            raise
        self._dispensing = on

    # ---- making safe after a fault -------------------------------------------------------------
    def _stop_now(self, printer: PrinterDriver) -> dict[str, Any]:
        """Dispenser off and nozzle up at once, on a link brought back into step first. A second
        stop signal meanwhile, or a dispenser-off that is not acknowledged, sends M112."""
        p = self.profile
        stop = {"dispenser_off": False, "lifted": False, "emergency_stop": False, "problem": None}
        if printer.lost:
            stop["problem"] = "the printer's port was lost: nothing more reaches the printer"
            return stop
        if printer.halted:
            stop["problem"] = "the printer halted (its firmware stopped itself): it takes no command until reset"
            return stop
        try:
            printer.resync()
            printer.send(p.dispense_off)
            stop["dispenser_off"] = True
            self._dispensing = False
            for line in ("G91", f"G1 Z{p.lift_mm:.3f} F{p.travel_feed_mm_s * 60:.1f}", "G90"):
                printer.send(line)
            stop["lifted"] = True
        except KeyboardInterrupt as err:  # a second Ctrl-C or SIGTERM: stop the machine now
            stop["problem"] = f"{type(err).__name__} during the safe stop"
            stop["emergency_stop"] = printer.emergency_stop()
        except PrinterError as err:
            stop["problem"] = str(err)
            if not stop["dispenser_off"]:
                stop["emergency_stop"] = printer.emergency_stop()
        return stop

    def _summary_error(self) -> str | None:
        out = self.outcome
        if out["error"] is None:
            return None if out["finished"] else f"the step limit ({self.limit}) came first"
        return f"{out['error']}; {describe_stop(out['stop'])}"


def describe_stop(stop: dict[str, Any] | None) -> str:
    """How the printer was left, in words, from a session's `outcome["stop"]`."""
    if stop is None:
        return "the printer was not reached"
    if stop["dispenser_off"] and stop["lifted"]:
        return "the dispenser was switched off and the nozzle lifted"
    parts = []
    if stop["dispenser_off"]:
        parts.append("the dispenser was switched off but the nozzle not lifted")
    else:
        parts.append("the dispenser could NOT be confirmed off: check the printer")
    if stop["problem"]:
        parts.append(f"({stop['problem']})")
    if stop["emergency_stop"]:
        parts.append("; an emergency stop (M112) was sent")
    return " ".join(parts).replace(" ;", ";")


def print_slice(printer: PrinterDriver, profile: PrinterProfile, env, slice_index: int,
                actions: Callable[[int], np.ndarray], *, log_path: str | None = None, max_steps: int | None = None,
                policy_name: str = "", on_step: Callable[[int, int], None] | None = None,
                clock: Callable[[], float] = time.monotonic, metadata: dict[str, Any] | None = None) -> dict[str, Any]:
    """Print slice `slice_index` of `env`'s split (a `PrintSession`), logged to `log_path` if
    given. Returns the session's outcome ({"steps", "finished", "ended_by", "error", "stop",
    "log"}); an error is raised after the printer is made safe and the log closed (the summary
    names it and how the printer was left)."""
    session = PrintSession(profile, env, slice_index, actions, max_steps=max_steps, policy_name=policy_name,
                           on_step=on_step, clock=clock)
    log = session.open_log(log_path, **(metadata or {})) if log_path else None
    return session.run(printer, log)
