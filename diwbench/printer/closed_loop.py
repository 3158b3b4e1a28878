"""The camera in a print's control loop: each step's frame, observation and decision, with the
rules that keep the loop honest about time.

    loop = CameraLoop(env, slice_index, camera, CameraObserver(env, calibration), policy_fn)
    look = loop.look(step, s, nozzle_xy, recent_actions)     # a fresh frame -> the observation
    action, policy_ms = loop.decide(look, previous_action)

**The timing rules** (`LoopRules`, at the control rate, 8 Hz by default: a period of 125 ms):

- *When a step is decided.* A printer's planner runs a move while the next is queued, so the
  command for step t is decided while step t - 1 is still running, one period before the
  session's estimate of its end (its length over its feed), from the newest frame: the
  observation then shows the bead up to within a period's travel of the nozzle (about 0.13 mm
  at 1 mm/s, inside the view's masked centre of 0.25 mm). The first step of each run is
  decided with the nozzle at rest at the run's start, before the dispenser opens.
- *A stale frame.* A frame older than `max_frame_age_s` (default one period) when it is read,
  or captured before the printer acknowledged the last command (it may not show that step), is stale: the loop reads again until a fresh one comes or the period has passed. Without one,
  the step is *held*: it repeats the last action (the policy is not asked about an old view),
  and it is counted; more than `max_stale` held steps in a row is a fault (`ControlFault`):
  the camera has stalled.
- *A missed deadline.* A command sent after the estimated end of the queued moves came too
  late: the printer's queue had run dry and the nozzle stopped (with the dispenser on). The
  late command is still sent (it is the newest decision) and the miss counted; more than
  `max_missed` in a row is a fault: the loop is too slow for this printer.
- *A lost camera* (`CameraError`) is a fault at once.

A fault ends the print through the session's safe stop (dispenser off, nozzle lifted, the log
closed with the reason).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from diwbench.camera.source import CameraError, Frame


class ControlFault(RuntimeError):
    """The closed loop cannot go on (a stalled camera, deadlines missed again and again); the
    message says which rule and its limit."""


@dataclass(frozen=True)
class LoopRules:
    """rate_hz: the control rate (Hz); max_frame_age_s: a frame older than this is stale
    (default one period); max_stale, max_missed: how many held steps / missed deadlines in a
    row the loop tolerates before it stops the print."""

    rate_hz: float = 8.0
    max_frame_age_s: float | None = None
    max_stale: int = 3
    max_missed: int = 5

    def __post_init__(self):
        if not (isinstance(self.rate_hz, (int, float)) and math.isfinite(self.rate_hz) and 0 < self.rate_hz <= 1000):
            raise ValueError(f"the control rate must be in (0, 1000] Hz, got {self.rate_hz!r}")
        if self.max_frame_age_s is not None and not self.max_frame_age_s > 0:
            raise ValueError(f"max_frame_age_s must be > 0 s, got {self.max_frame_age_s!r}")
        for key in ("max_stale", "max_missed"):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{key} must be a whole number >= 0, got {v!r}")

    @property
    def period_s(self) -> float:
        return 1.0 / float(self.rate_hz)

    @property
    def frame_age_s(self) -> float:
        return self.period_s if self.max_frame_age_s is None else float(self.max_frame_age_s)


@dataclass
class Look:
    """One step's look at the bed: the frame (None if none came), what it showed (`Seen`), the
    observation (unbatched numpy), the view as uint8 (84, 84, 3), each stage's latency (ms), the
    frame's age when read (ms), whether it was stale, and when its observation was ready
    (the loop's clock, s)."""

    step: int
    frame: Frame | None
    seen: Any
    obs: dict | None
    view: np.ndarray | None
    stages_ms: dict[str, float] = field(default_factory=dict)
    frame_age_ms: float | None = None
    stale: bool = False
    ready_s: float = 0.0
    frame_ready_s: float = 0.0


class CameraLoop:
    """The camera side of a closed-loop print of slice `slice_index` of `env`: `look` takes a
    fresh frame to an observation, `decide` asks the policy (a batched policy_fn(obs, key) ->
    (n, 2) actions, as `diwbench.control.spec.parse_policy` gives; None: the session's actions
    are open loop and the camera only watches). Counters: held (stale) steps, missed deadlines."""

    def __init__(self, env, slice_index: int, camera, observer, policy_fn: Callable | None = None, *,
                 rules: LoopRules | None = None, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, seed: int = 0):
        import jax

        self.env, self.slice_index, self.camera, self.observer = env, int(slice_index), camera, observer
        self.rules = rules or LoopRules()
        self.clock, self.sleep = clock, sleep
        self.closed = policy_fn is not None
        self._policy = jax.jit(policy_fn) if policy_fn is not None else None
        self._key = jax.random.PRNGKey(int(seed))
        self.stale_steps = 0
        self.missed_deadlines = 0
        self._stale_run = 0
        self._missed_run = 0
        self.last: Look | None = None

    def warm_up(self, recent_actions) -> None:
        """Compile the observation and the policy on an empty bed (before the printer moves:
        the first decision must not wait for a compile)."""
        cfg = self.env.sim.config
        blank = np.zeros((cfg.bed_cells, cfg.bed_cells), np.float32)
        obs = self.observer.observation(blank, self.slice_index, 0.0, (0.5 * cfg.bed_size_mm,) * 2, recent_actions)
        if self._policy is not None:
            import jax

            key = jax.random.fold_in(self._key, 0)
            np.asarray(self._policy(jax.tree_util.tree_map(lambda v: v[None], obs), key))

    def _fresh_frame(self, not_before: float | None) -> tuple[Frame | None, float, bool]:
        """(frame, its age in s when read, stale?) reading until a fresh frame or a period has passed."""
        give_up = self.clock() + self.rules.period_s
        while True:
            try:
                frame = self.camera.read()
            except CameraError as err:
                raise ControlFault(f"the camera was lost: {err}") from None
            now = self.clock()
            age = now - frame.time_s
            if age <= self.rules.frame_age_s and (not_before is None or frame.time_s >= not_before):
                return frame, age, False
            if now >= give_up:
                return frame, age, True
            self.sleep(min(0.005, max(give_up - now, 0.0)))

    def look(self, step: int, s_mm: float, nozzle_xy, recent_actions, not_before: float | None = None) -> Look:
        """A fresh frame of the bed (captured within `max_frame_age_s` and not before
        `not_before`, the loop's clock: the last command's acknowledgement), and the env's
        observation of it for the nozzle at `nozzle_xy` (mm), `s_mm` along the route, after
        `recent_actions` (K, 2). ControlFault if the camera is lost or has been stale more
        than `max_stale` steps in a row."""
        from diwbench.recording.writer import view_to_uint8

        t0 = self.clock()
        frame, age, stale = self._fresh_frame(not_before)
        t1 = self.clock()
        stages = {"frame_wait": 1e3 * (t1 - t0)}
        if stale:
            self.stale_steps += 1
            self._stale_run += 1
            if self._stale_run > self.rules.max_stale:
                raise ControlFault(f"the camera's frames have been older than {1e3 * self.rules.frame_age_s:.0f} ms for "
                                   f"{self._stale_run} steps in a row (the limit is {self.rules.max_stale}): the camera "
                                   f"has stalled (the newest frame is {1e3 * age:.0f} ms old)")
        else:
            self._stale_run = 0
        bed = self.observer.calibration.rectify(frame.image)
        t2 = self.clock()
        seen = self.observer.see_bed(bed)
        t3 = self.clock()
        obs = self.observer.observation(seen.deposit_mm, self.slice_index, s_mm, nozzle_xy, recent_actions)
        t4 = self.clock()
        stages.update(rectify=1e3 * (t2 - t1), ink=1e3 * (t3 - t2), observe=1e3 * (t4 - t3))
        from diwbench.envs.observation import PIXELS_KEY

        look = Look(step=int(step), frame=frame, seen=seen, obs=obs, view=view_to_uint8(obs[PIXELS_KEY]),
                    stages_ms=stages, frame_age_ms=1e3 * age, stale=stale, ready_s=t4, frame_ready_s=t1)
        self.last = look
        return look

    def decide(self, look: Look, previous_action) -> tuple[np.ndarray, float]:
        """(the action (2,) in [-1, 1], the policy's latency in ms): the policy's on the look's
        observation, or the previous action held for a stale look."""
        import jax

        if look.stale or self._policy is None:
            return np.asarray(previous_action, np.float32), 0.0
        t0 = self.clock()
        key = jax.random.fold_in(self._key, look.step)
        batch = jax.tree_util.tree_map(lambda v: v[None], look.obs)
        action = np.asarray(self._policy(batch, key), np.float32).reshape(-1, 2)[0]
        ms = 1e3 * (self.clock() - t0)
        look.stages_ms["policy"] = ms
        return action, ms

    def deadline(self, missed: bool) -> None:
        """Count a step's deadline: ControlFault after more than `max_missed` misses in a row."""
        if not missed:
            self._missed_run = 0
            return
        self.missed_deadlines += 1
        self._missed_run += 1
        if self._missed_run > self.rules.max_missed:
            raise ControlFault(f"{self._missed_run} commands in a row went out after the printer's queued moves had "
                               f"run out (the limit is {self.rules.max_missed}): the control loop is too slow for this "
                               f"printer at {self.rules.rate_hz:g} Hz")
