"""Print a task's slice on a printer, step by step as the environment does, and log it (MCAP).

    env = diwbench.make("Outline-v0")
    with PrinterDriver.open(profile.port, profile.baud) as printer:
        print_slice(printer, profile, env, 3, actions=planner_actions, log_path="logs/printer-3.mcap")

Each control step is the env's (`diwbench.envs.route.advance`): one G1 of 0.315 mm along the
route at the commanded speed, moved sideways by the commanded offset; at a run's end the
dispenser stops, the nozzle lifts, travels to the next run and lowers, and the dispenser starts
again. The actions come from a function of the step index: this session has no camera, so the
controllers it runs are open loop (the path planner, a constant command, a recorded action
sequence). The log's steps carry the commanded moves and the time the firmware accepted each;
the flow and the view stay unknown (null) until a camera is read.

Whatever ends the print (a finished route, an error, Ctrl-C), the dispenser is switched off and
the nozzle lifted, and the log is closed with a summary that says why.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import jax.numpy as jnp
import numpy as np

from diwbench.envs import route as route_lib
from diwbench.envs.print_env import MAX_OFFSET_MM, STEP_MM, action_speed
from diwbench.printer.driver import PrinterDriver
from diwbench.printer.profile import PrinterProfile


def print_slice(printer: PrinterDriver, profile: PrinterProfile, env, slice_index: int,
                actions: Callable[[int], np.ndarray], *, log_path: str | None = None, max_steps: int | None = None,
                policy_name: str = "", on_step: Callable[[int, int], None] | None = None,
                clock: Callable[[], float] = time.monotonic, metadata: dict[str, Any] | None = None) -> dict[str, Any]:
    """Print slice `slice_index` of `env`'s split. actions(t) -> (2,) in [-1, 1] (speed, offset),
    as the env takes them. Returns {"steps", "finished", "error", "log"}; an error is raised
    after the printer is made safe and the log closed (the summary names it)."""
    from diwbench.recording import PrintLogWriter

    if not 0 <= int(slice_index) < env.n_slices:
        raise ValueError(f"slice_index must be in [0, {env.n_slices}), got {slice_index}")
    route = route_lib.take(env.routes, int(slice_index))
    z_print = env.sim.config.print_height_mm
    limit = int(max_steps or env.episode_limit)
    s = route.first_s
    start_xy = np.asarray(route_lib.point_at(route, s)[0])
    t0 = clock()
    writer = None
    if log_path:
        writer = PrintLogWriter(
            log_path, source="printer", task=getattr(env, "task_id", None), slice=int(slice_index), split=env.split,
            policy=policy_name, profile={"name": profile.name, "port": profile.port,
                                         "bed_origin_mm": list(profile.bed_origin_mm), "z_offset_mm": profile.z_offset_mm},
            **(metadata or {}))
    steps, finished = 0, False

    def at(xy, z):
        return profile.to_printer((float(xy[0]), float(xy[1]), float(z)))

    try:
        for line in profile.start_gcode:
            printer.send(line)
        lifted = z_print + profile.lift_mm
        printer.move_to(at(start_xy, lifted), profile.travel_feed_mm_s)
        printer.move_to(at(start_xy, z_print), profile.travel_feed_mm_s)
        printer.send(profile.dispense_on)
        for t in range(limit):
            a = np.clip(np.nan_to_num(np.asarray(actions(t), np.float32).reshape(2)), -1.0, 1.0)
            speed = float(action_speed(jnp.asarray(a[0])))
            offset = float(MAX_OFFSET_MM * a[1])
            adv = route_lib.advance_jit(route, s, STEP_MM, jnp.float32(offset))
            printer.move_to(at(adv.xy, z_print), min(speed, profile.max_feed_mm_s))
            run_done, path_done = bool(adv.run_done), bool(adv.path_done)
            # where the step leaves the nozzle, as the env's step: at the next run's start after
            # a travel, lifted after the last step
            end_xy = adv.next_xy if run_done and not path_done else adv.xy
            nozzle = (float(end_xy[0]), float(end_xy[1]), lifted if path_done else z_print)
            if run_done:
                printer.send(profile.dispense_off)
                printer.move_to(at(adv.xy, lifted), profile.travel_feed_mm_s)
            if run_done and not path_done:
                printer.move_to(at(adv.next_xy, lifted), profile.travel_feed_mm_s)
                printer.move_to(at(adv.next_xy, z_print), profile.travel_feed_mm_s)
                printer.send(profile.dispense_on)
            if writer is not None:
                writer.write_step(step=t, time_s=clock() - t0, action=a, speed_mm_s=speed, offset_mm=offset,
                                  nozzle_mm=nozzle, done=path_done)
            steps = t + 1
            if on_step is not None:
                on_step(steps, limit)
            s = adv.s_next
            if path_done:
                finished = True
                break
        for line in profile.end_gcode:
            printer.send(line)
    except BaseException as err:  # an error or Ctrl-C: make the printer safe, keep the log, re-raise
        _safe_stop(printer, profile)
        if writer is not None:
            writer.write_summary(steps=steps, finished=False, error=f"{type(err).__name__}: {err}")
            writer.close()
        raise
    if writer is not None:
        writer.write_summary(steps=steps, finished=finished,
                             error=None if finished else f"the step limit ({limit}) came first")
        writer.close()
    return {"steps": steps, "finished": finished, "error": None, "log": log_path}


def _safe_stop(printer: PrinterDriver, profile: PrinterProfile) -> None:
    """Dispenser off and nozzle up, as far as the printer still answers (errors here are dropped:
    the one that stopped the print is the one to report)."""
    for command in (profile.dispense_off, "G91", f"G1 Z{profile.lift_mm:.3f} F{profile.travel_feed_mm_s * 60:.1f}",
                    "G90"):
        try:
            printer.send(command)
        except Exception:  # noqa: BLE001 - best effort on a printer that may be gone
            return
