"""An independent printer model: prints a task's slice from a sequence of actions and writes a
printer's log of it, with its own motion, ink and camera, none of them the simulator's.

    printer = BlindPrinter("Outline-Tiny-v0")
    printer.write("case.mcap", slice_index=0, actions=actions, truth=Truth({"flow_gain": 1.2}), seed=3)

It exists to test the mismatch tool blind (`diwbench.mismatch.blind.cases`): the tool replays
the log in the simulator and must find the physics put in here. What it shares with the
simulator is only the task: the slice's plan (`diwbench.envs.route`, the path a printer is
told to follow), the settings a printer is configured with (bed, nozzle height, flow, speed
limits, camera view) and the log format. The rest is its own, and simpler:

- motion: per step a trapezoid (the gantry's acceleration limit) from the speed it entered at,
  stopping at each run's end; travel (lift, move, lower) at the gantry's top speed;
- ink: each step lays the volume the flow gives over its duration as a straight bead of
  elliptical cross-section along the executed move, its height set by a law of the cross-section
  and the nozzle's gap (calibrated once against the simulator's nominal prints, as one calibrates
  a simulator against a printer; `BeadLaw`), material above the nozzle pushed aside, the bed
  relaxing by a nonlinear diffusion of its own (no yield stress, no particles) and, where set,
  evaporating;
- camera: the height map sampled by scipy (bilinear) on the turned view grid, thresholded or
  scaled as the task's view is, read through a gain, bias and vignetting;
- chance: the flow wanders by FLOW_NOISE per step (an AR(1) process), its own draw per seed.

Effects of the library are put in by `Truth.effects` (the names of `diwbench.envs.effects`,
each implemented here in the printer's own way), effects outside the library by
`Truth.outside` (OUTSIDE).
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np
from scipy import ndimage

from diwbench.envs import route as route_lib

VIEW_PIXELS = 84
VIEW_MM = 3.5
MASK = (36, 48)
STEP_MM = 0.315
LIFT_MM = 1.0
SUBSTEPS = 8
"""Each move is laid in this many equal shares of its time, each where the nozzle then was."""
MIN_LENGTH = 0.25
PUSH_ABOVE = 1.1
REF_HEIGHT_MM = 0.25
MAX_RELAX_ITERATIONS = 60
FLOW_NOISE = (0.012, 0.7)
"""The printer's own flow chance: AR(1) noise of this standard deviation and step correlation."""

OUTSIDE = {
    "clog": "a partial clog: the flow drops to `clog_factor` for 4 steps from step `clog_step`, then recovers",
    "wobble": "the carriage wobbles sideways: a sine of `wobble_mm` amplitude and `wobble_period_mm` along the path",
    "vignetting": "the camera darkens to its view's edges: reading c (1 - `vignetting` r^2 / R^2)",
    "bed_bump": "a bump on the bed: a Gaussian of `bump_mm` height and `bump_sigma_mm` at (`bump_x`, `bump_y`)",
}
"""Effects the library does not hold (their parameters in `Truth.outside`)."""


@dataclasses.dataclass(frozen=True)
class BeadLaw:
    """The printer's bead (mm, s): a free bead of cross-section A stands height_mm (A / A0)^exponent
    high (A0: the task's nominal cross-section, flow over planned speed), the nozzle's gap g caps
    it softly at gap_fraction g (sharpness: the p of a p-norm); its width is area_factor A /
    (pi/4 height); ink above PUSH_ABOVE times the gap is pushed aside. The bed spreads by
    nonlinear diffusion, diffusivity_mm2_s ((h - rest_height_mm) / REF_HEIGHT_MM)^spread_power
    (`BlindPrinter._relax`).

    The values were fitted once (Nelder-Mead) to bring the printer's views close to the
    simulator's on six development prints (Outline-Tiny-v0 slices 0 to 2 at the planner's speed:
    nominal, at 0.75 and 1.3 times the flow, and on a bed 0.05 mm high; Infill-Tiny-v0 slices 1
    and 3, nominal and at 1.25 times the flow; the benchmark's cases are other draws), as one
    calibrates a simulator against a printer: their residual fell from about 90 to 12 to 27
    times the replays' chance floor. What remains is the two models' difference in shape (the
    simulator's particles round a bead's ends and its last stop, its ink stops spreading at a
    yield stress), which the tool must not mistake for an effect."""

    height_mm: float = 0.1586
    exponent: float = 0.989
    gap_fraction: float = 2.25
    sharpness: float = 7.5
    area_factor: float = 0.543
    diffusivity_mm2_s: float = 1.05e-3
    rest_height_mm: float = 0.0
    spread_power: float = 0.876


BEAD = BeadLaw()


@dataclasses.dataclass
class Truth:
    """What a print's physics holds beyond the nominal: library effects ({parameter of
    diwbench.envs.effects: value}) and effects outside the library ({parameter of OUTSIDE: value})."""

    effects: dict[str, float] = dataclasses.field(default_factory=dict)
    outside: dict[str, float] = dataclasses.field(default_factory=dict)

    def get(self, name: str, default: float) -> float:
        return float(self.effects.get(name, self.outside.get(name, default)))


def _trapezoid(length, v0, v_cruise, v1, a, v_max):
    """Time (s) and exit speed (mm/s) of a straight move of `length` mm entered at v0, cruising
    at most at v_cruise and leaving at v1 (lowered if unreachable), acceleration a."""
    v_cruise = min(v_cruise, v_max)
    v1 = min(v1, math.sqrt(v0 * v0 + 2 * a * length), v_cruise)
    if length <= 1e-9:
        return 0.0, v0
    if v0 * v0 - v1 * v1 > 2 * a * length:  # cannot shed the entry speed: brake over the whole move
        return 2 * length / max(v0 + v1, 1e-9), v1
    vp = min(v_cruise, math.sqrt(a * length + 0.5 * (v0 * v0 + v1 * v1)))
    vp = max(vp, v0, v1)
    d_acc = (vp * vp - v0 * v0) / (2 * a)
    d_dec = (vp * vp - v1 * v1) / (2 * a)
    cruise = max(length - d_acc - d_dec, 0.0)
    return (vp - v0) / a + (vp - v1) / a + cruise / max(vp, 1e-9), v1


def _along(a, b, duration, v0, v_cruise, v1, accel, n):
    """n + 1 points (n + 1, 2) where the nozzle is at n + 1 equal times of a move a -> b of
    `duration` s (accelerating from v0, braking to the exit speed, as `_trapezoid`)."""
    L = float(np.hypot(*(b - a)))
    if L <= 1e-9 or duration <= 0:
        return np.repeat(np.asarray(a, np.float64)[None], n + 1, axis=0)
    ts = np.linspace(0.0, duration, n + 1)
    # the speed profile: accelerate at `accel` from v0, cruise, brake to the end; integrate it
    fine = np.linspace(0.0, duration, 64 * n + 1)
    v = np.minimum(np.minimum(v0 + accel * fine, v_cruise), v1 + accel * (duration - fine))
    v = np.maximum(v, 0.0)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(fine))])
    s = s * (L / max(s[-1], 1e-12))
    f = np.interp(ts, fine, s) / L
    return np.asarray(a, np.float64)[None] + f[:, None] * (np.asarray(b) - np.asarray(a))[None]


class BlindPrinter:
    """The printer model for a task (module docstring). The task's env is built for its plan and
    settings only: nothing of its simulator or step is called."""

    def __init__(self, task: str, bead: BeadLaw = BEAD, **overrides):
        import diwbench

        self.task = task
        self.env = env = diwbench.make(task, **overrides)
        cfg = env.sim.config
        self.bed_mm, self.cells = cfg.bed_size_mm, cfg.bed_cells
        self.cell = self.bed_mm / self.cells
        self.print_height = cfg.print_height_mm
        self.a_max, self.v_max = cfg.gantry_max_accel_mm_s2, cfg.gantry_max_speed_mm_s
        self.flow = env.flow_mm3_s
        self.A0 = env.flow_mm3_s / env.planned_speed_mm_s
        self.coverage = env.deposit_view == "coverage"
        self.threshold, self.scale = env.coverage_threshold_mm, env.height_scale_mm
        self.settle_s = env.final_settle_s
        self.bead = bead
        c = (np.arange(VIEW_PIXELS) + 0.5 - VIEW_PIXELS / 2) * VIEW_MM / VIEW_PIXELS
        self._v, self._u = np.meshgrid(c, c, indexing="ij")
        g = (np.arange(self.cells) + 0.5) * self.cell
        self._gy, self._gx = np.meshgrid(g, g, indexing="ij")

    # ---- the bed and the bead -----------------------------------------------------------------
    def _bed(self, truth: Truth, x, y):
        """The bed's rise (mm) at (x, y): height, tilt and (outside the library) a bump."""
        c = 0.5 * self.bed_mm
        z = truth.get("bed_height_mm", 0.0) + truth.get("bed_tilt_x", 0.0) * (x - c) + truth.get("bed_tilt_y", 0.0) * (y - c)
        if truth.get("bump_mm", 0.0):
            r2 = (x - truth.get("bump_x", c)) ** 2 + (y - truth.get("bump_y", c)) ** 2
            z = z + truth.get("bump_mm", 0.0) * np.exp(-0.5 * r2 / truth.get("bump_sigma_mm", 0.4) ** 2)
        return z

    def _bead_shape(self, area, gap):
        b = self.bead
        free = b.height_mm * (max(area, 1e-9) / self.A0) ** b.exponent
        cap = max(b.gap_fraction * gap, 1e-3)
        h = free / (1.0 + (free / cap) ** b.sharpness) ** (1.0 / b.sharpness)
        return h, b.area_factor * area / (0.25 * math.pi * h)

    def _lay(self, h, a, b, volume, truth: Truth, cap_start: bool = False, cap_end: bool = False):
        """Lay `volume` mm^3 as a bead along a -> b (mm) onto the height map h (in place): an
        elliptical cross-section of the law's height and width for the volume per length (a
        move shorter than MIN_LENGTH of the bead's width counts as that long: material laid
        at rest piles into a blob), flat at its ends unless capped (round: a run's start and
        end), the part above the nozzle's gap pushed onto the ring beside it."""
        if volume <= 0:
            return
        ab = b - a
        L = float(np.hypot(*ab))
        mid = 0.5 * (a + b)
        gap = max(self.print_height - float(self._bed(truth, mid[0], mid[1])), 0.05)
        w0 = self._bead_shape(self.A0, gap)[1]
        hb, w = self._bead_shape(volume / max(L, MIN_LENGTH * w0), gap)
        r = 0.5 * w
        x0, x1 = min(a[0], b[0]) - r, max(a[0], b[0]) + r
        y0, y1 = min(a[1], b[1]) - r, max(a[1], b[1]) + r
        ix = slice(max(int(x0 / self.cell), 0), min(int(x1 / self.cell) + 2, self.cells))
        iy = slice(max(int(y0 / self.cell), 0), min(int(y1 / self.cell) + 2, self.cells))
        gx, gy = self._gx[iy, ix], self._gy[iy, ix]
        if L > 1e-9:
            t = ((gx - a[0]) * ab[0] + (gy - a[1]) * ab[1]) / (L * L)
        else:
            t = np.full(gx.shape, 0.5)
        tc = np.clip(t, 0.0, 1.0)
        d = np.hypot(gx - (a[0] + tc * ab[0]), gy - (a[1] + tc * ab[1]))
        inside = ((t >= 0) | cap_start | (L <= 1e-9)) & ((t <= 1) | cap_end | (L <= 1e-9))
        prof = np.where(inside, hb * np.sqrt(np.clip(1.0 - (d / r) ** 2, 0.0, None)), 0.0)
        got = prof.sum() * self.cell ** 2
        if got <= 0:
            return
        patch = h[iy, ix] + prof * (volume / got)
        # the nozzle pushes aside what stands above its gap: onto the ring beside the bead
        top = PUSH_ABOVE * gap
        over = np.where(d < r, np.maximum(patch - top, 0.0), 0.0)
        ring = (d >= r) & (d < r + 3 * self.cell)
        if ring.any() and over.sum() > 0:
            patch = patch - over
            patch[ring] += over.sum() / ring.sum()
        h[iy, ix] = patch

    def _blob(self, h, p, volume, gap):
        sigma = 0.5 * max(self._bead_shape(self.A0, gap)[1], 0.2)
        r2 = (self._gx - p[0]) ** 2 + (self._gy - p[1]) ** 2
        g = np.exp(-0.5 * r2 / (0.5 * sigma) ** 2)
        h += g * (volume / max(g.sum() * self.cell ** 2, 1e-12))

    def _relax(self, h, dt, truth: Truth):
        """The bed after dt (s): spreading and evaporation. Spreading is nonlinear diffusion of
        diffusivity D ((h - rest) / REF_HEIGHT_MM)^3 (tall fresh beads flow; below the bead law's
        rest height, a paste's, nothing flows),
        stepped explicitly in flux form (volume kept) as often as stability needs, at most
        MAX_RELAX_ITERATIONS times (beyond, the diffusivity is capped)."""
        if dt <= 0:
            return h
        D0 = self.bead.diffusivity_mm2_s * truth.get("spreading_factor", 1.0)
        if D0 > 0:
            c2 = self.cell * self.cell
            d_max = D0 * (max(float(h.max()) - self.bead.rest_height_mm, 0.0) / REF_HEIGHT_MM) ** self.bead.spread_power
            n = int(min(max(np.ceil(dt * d_max / (0.2 * c2)), 1), MAX_RELAX_ITERATIONS))
            dti = dt / n
            cap = 0.2 * c2 / dti
            y = self.bead.rest_height_mm
            for _ in range(n):
                hx = np.maximum(0.5 * (h[:, 1:] + h[:, :-1]) - y, 0.0)
                hy = np.maximum(0.5 * (h[1:, :] + h[:-1, :]) - y, 0.0)
                fx = -np.minimum(D0 * (hx / REF_HEIGHT_MM) ** self.bead.spread_power, cap) * np.diff(h, axis=1) / self.cell
                fy = -np.minimum(D0 * (hy / REF_HEIGHT_MM) ** self.bead.spread_power, cap) * np.diff(h, axis=0) / self.cell
                div = np.zeros_like(h)
                div[:, :-1] += fx
                div[:, 1:] -= fx
                div[:-1, :] += fy
                div[1:, :] -= fy
                h = np.maximum(h - dti * div / self.cell, 0.0)
        return h * math.exp(-truth.get("evaporation_per_s", 0.0) * dt)

    # ---- the camera ---------------------------------------------------------------------------
    def _sample(self, image, x, y):
        return ndimage.map_coordinates(image, [y / self.cell - 0.5, x / self.cell - 0.5], order=1, mode="constant",
                                       cval=0.0)

    def view(self, h, centre, heading, target, path, truth: Truth) -> np.ndarray:
        """The (84, 84, 3) uint8 view of height map h at `centre` (2,) mm, turned to `heading`."""
        c, s = math.cos(heading), math.sin(heading)
        x = centre[0] + self._u * c - self._v * s
        y = centre[1] + self._u * s + self._v * c
        inside = (x >= 0) & (x <= self.bed_mm) & (y >= 0) & (y <= self.bed_mm)
        z = self._sample(h, x, y)
        dep = (z > self.threshold).astype(np.float64) * inside if self.coverage else np.clip(z / self.scale, 0, 1)
        k = truth.get("vignetting", 0.0)
        if k:
            dep = dep * (1.0 - k * (self._u ** 2 + self._v ** 2) / (0.5 * VIEW_MM) ** 2)
        dep = np.clip(truth.get("camera_gain", 1.0) * dep + truth.get("camera_bias", 0.0), 0.0, 1.0)
        out = np.stack([dep, self._sample(target, x, y), self._sample(path, x, y)], axis=-1)
        out[MASK[0]:MASK[1], MASK[0]:MASK[1]] = 0.0
        return np.round(np.clip(out, 0.0, 1.0) * 255.0).astype(np.uint8)

    # ---- a print ------------------------------------------------------------------------------
    def print(self, slice_index: int, actions, truth: Truth, seed: int, keep_heights: bool = False) -> dict[str, Any]:
        """Print slice `slice_index` with `actions` (T, 2) in [-1, 1]: per step the logged fields
        (time_s, commanded nozzle_mm, speed, offset, done, view), the final height map
        "height_mm" (and with keep_heights, each step's as "heights"); stops at the path's end."""
        rng = np.random.default_rng(seed)
        route = route_lib.take(self.env.routes, int(slice_index))
        target = np.asarray(route.target, np.float64)
        path = np.asarray(route.path, np.float64)
        h = np.zeros((self.cells, self.cells))
        s = float(route.first_s)
        start, _ = route_lib.point_at(route, route.first_s)
        carriage = np.asarray(start, np.float64)  # where the head really is
        t, run_start, v_in, noise = 0.0, 0.0, 0.0, 0.0
        first = True  # the next move starts a run
        b = truth.get("backlash_mm", 0.0)
        out = {k: [] for k in ("time_s", "nozzle_mm", "speed_mm_s", "offset_mm", "done", "view", "action", "heights")}
        sd, rho = FLOW_NOISE
        for k, a in enumerate(np.clip(np.nan_to_num(np.asarray(actions, np.float64)), -1.0, 1.0)):
            v = 0.2 + 0.5 * (a[0] + 1.0) * 1.8
            off = STEP_MM * a[1]
            adv = route_lib.advance_jit(route, np.float32(s), STEP_MM, np.float32(off))
            cmd = np.asarray(adv.xy, np.float64)
            run_done, path_done = bool(adv.run_done), bool(adv.path_done)
            executed = np.clip(carriage, cmd - 0.5 * b, cmd + 0.5 * b)
            if truth.get("wobble_mm", 0.0):
                d = executed - carriage
                n = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-9)
                phase = 2 * math.pi * float(adv.s_new) / truth.get("wobble_period_mm", 1.2)
                executed = executed + truth.get("wobble_mm", 0.0) * math.sin(phase) * n
            L = float(np.hypot(*(executed - carriage)))
            dt, v_out = _trapezoid(L, v_in, v, 0.0 if run_done else v, self.a_max, self.v_max)
            # the flow of this move
            noise = rho * noise + math.sqrt(1 - rho * rho) * sd * rng.standard_normal()
            factor = truth.get("flow_gain", 1.0) * (1.0 + noise)
            tau = truth.get("pressure_lag_s", 0.0)
            if tau > 0:
                t0 = t - run_start
                factor *= 1.0 - tau / max(dt, 1e-9) * (math.exp(-t0 / tau) - math.exp(-(t0 + dt) / tau))
            factor *= max(1.0 + truth.get("flow_drift_per_s", 0.0) * (t + 0.5 * dt), 0.0)
            clog = truth.get("clog_step", -1)
            if clog >= 0 and clog <= k < clog + 4:
                factor *= truth.get("clog_factor", 0.2)
            pts = _along(carriage, executed, dt, v_in, v, v_out, self.a_max, SUBSTEPS)
            dv = self.flow * factor * dt / SUBSTEPS
            for j in range(SUBSTEPS):
                self._lay(h, pts[j], pts[j + 1], dv, truth, cap_start=first and j == 0,
                          cap_end=run_done and j == SUBSTEPS - 1)
            first = False
            t += dt
            h = self._relax(h, dt, truth)
            carriage = executed
            if run_done and truth.get("ooze_mm3", 0.0) > 0:  # ink still flowing as the nozzle stops
                self._blob(h, carriage, truth.get("ooze_mm3", 0.0), self.print_height)
            nozzle = np.array([*cmd, self.print_height])
            if path_done:
                dt_end = _trapezoid(LIFT_MM, 0.0, self.v_max, 0.0, self.a_max, self.v_max)[0] + self.settle_s
                t += dt_end
                h = self._relax(h, dt_end, truth)
                nozzle[2] += LIFT_MM
                v_in = 0.0
            elif run_done:
                nxt = np.asarray(adv.next_xy, np.float64)
                legs = [LIFT_MM, float(np.hypot(*(nxt - cmd))), LIFT_MM]
                dt_travel = sum(_trapezoid(d, 0.0, self.v_max, 0.0, self.a_max, self.v_max)[0] for d in legs)
                t += dt_travel
                h = self._relax(h, dt_travel, truth)
                carriage = np.clip(carriage, nxt - 0.5 * b, nxt + 0.5 * b)
                run_start = t
                first = True
                nozzle[:2] = nxt
                v_in = 0.0
            else:
                v_in = v_out
            s = float(adv.s_next)
            heading = float(route_lib.heading_at(route, np.float32(s)))
            centre = carriage + np.array([truth.get("camera_offset_x_mm", 0.0), truth.get("camera_offset_y_mm", 0.0)])
            out["view"].append(self.view(h, centre, heading, target, path, truth))
            if keep_heights:
                out["heights"].append(h.copy())
            for key, val in (("time_s", t), ("nozzle_mm", nozzle), ("speed_mm_s", v), ("offset_mm", off),
                             ("done", path_done), ("action", a)):
                out[key].append(val)
            if path_done:
                break
        return {k: np.asarray(v) for k, v in out.items()} | {"height_mm": h}

    def write(self, path: str | os.PathLike, *, slice_index: int, actions, truth: Truth, seed: int,
              overwrite: bool = False, **metadata: Any) -> int:
        """Print and write the log to `path` (a printer's: no flow factor, no reward); returns the
        steps written. `metadata` goes into the log (never the truth). overwrite: replace a file
        at `path` (default: LogExistsError naming it)."""
        from diwbench.recording.writer import PrintLogWriter

        res = self.print(slice_index, actions, truth, seed)
        n = len(res["time_s"])
        with PrintLogWriter(path, source="printer", overwrite=overwrite, task=self.task, slice=int(slice_index),
                            split=self.env.split, policy="baseline", **metadata) as log:
            for k in range(n):
                log.write_step(step=k, time_s=float(res["time_s"][k]), action=res["action"][k],
                               speed_mm_s=float(res["speed_mm_s"][k]), offset_mm=float(res["offset_mm"][k]),
                               nozzle_mm=res["nozzle_mm"][k], done=bool(res["done"][k]), view=res["view"][k])
            log.write_summary(steps=n, finished=bool(res["done"][-1]))
        return n
