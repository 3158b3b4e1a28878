"""Where a recording and its replay differ: per step, per bed region, and along path features.

Everything is measured on the log's own clock and positions (`time_s`, the executed nozzle
positions): a step's time since its run started counts from the end of the step that ended
the run before (its travel included), its speed is the distance the log's nozzle moved over the
log's duration of the step. The plan (the task's route, which the log's actions follow) gives
only what a log does not hold: where a run stopped before its travel, and each view's heading.

Every view of a log is used: each block of each view is placed on the bed (the view's centre
at the logged nozzle, turned to its heading), so a late view that passes over earlier work
counts for the bed region it shows, and each block knows the age of the deposit it sees (the
time since the nozzle passed there).

Signatures are the residual's means over classes of blocks (the bead's core, its edges, the
empty bed; young and old deposit; run starts; near stops; left and right of the path; low and
high x and y; early and late in the print; after an axis reversal), each divided by its spread
under the replays' own chance. `signature_similarity` compares a model's predicted change
with the observed residual over these classes: it decides between models that fit equally well.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from diwbench.envs import route as route_lib
from diwbench.envs.observation import VIEW_MM, VIEW_PIXELS, mask_bounds
from diwbench.envs.print_env import MAX_OFFSET_MM, STEP_MM, action_speed
from diwbench.mismatch.replay import BLOCK_PX, N_BLOCKS

RUN_START_S = 1.5
"""A step within this time of its run's start counts as a run start."""
NEAR_MM = 0.5
"""A block within this distance of a run's stop (or start) point counts as near it."""
MAP_CELL_MM = 0.25
"""Cell of the bed map of the residual."""

CLASSES = {
    "bead_core": "on the bead's centre line (within a quarter bead width of the executed path)",
    "bead_edge": "on the bead's edges (a quarter to three quarters of a bead width from the path)",
    "empty_bed": "on the empty bed (more than a bead width from any laid path)",
    "young_deposit": "on deposit laid less than 1 s before the view",
    "mid_deposit": "on deposit laid 1 to 4 s before the view",
    "old_deposit": "on deposit laid more than 4 s before the view",
    "run_start": f"in views of the first {RUN_START_S} s of a run",
    "run_later": f"in views after the first {RUN_START_S} s of a run",
    "near_stop": f"within {NEAR_MM} mm of a point where a run stopped (in views after the stop)",
    "near_start": f"within {NEAR_MM} mm of a point where a run started",
    "left_of_path": "on laid deposit left of the direction of travel (view v > 0.15 mm)",
    "right_of_path": "on laid deposit right of the direction of travel (view v < -0.15 mm)",
    "low_x": "on laid deposit at x below the print's middle",
    "high_x": "on laid deposit at x above the print's middle",
    "low_y": "on laid deposit at y below the print's middle",
    "high_y": "on laid deposit at y above the print's middle",
    "early": "in views of the first half of the print's time",
    "late": "in views of the second half of the print's time",
    "after_reversal": "in views within 3 steps after an axis reversed its direction",
}


@dataclasses.dataclass
class StepFeatures:
    """Per step (T,) of one recording, on the log's clock: t_start, t_end (s), run_time_s (since
    the run started, at the step's printing middle), speed_mm_s, accel_mm_s2, turn_deg, x, y
    (mm, where the printing part of the step ended), ends_run, travel, done, reversal (bool);
    stops (K, 3): (x, y, t) where runs stopped; starts (K, 2): where runs started."""

    t_start: np.ndarray
    t_end: np.ndarray
    run_time_s: np.ndarray
    speed_mm_s: np.ndarray
    accel_mm_s2: np.ndarray
    turn_deg: np.ndarray
    x: np.ndarray
    y: np.ndarray
    ends_run: np.ndarray
    travel: np.ndarray
    done: np.ndarray
    reversal: np.ndarray
    stops: np.ndarray
    starts: np.ndarray
    seg_start: np.ndarray
    seg_end: np.ndarray

    def table(self) -> list[dict[str, Any]]:
        return [{"step": t, "t_end_s": float(self.t_end[t]), "run_time_s": float(self.run_time_s[t]),
                 "speed_mm_s": float(self.speed_mm_s[t]), "accel_mm_s2": float(self.accel_mm_s2[t]),
                 "turn_deg": float(self.turn_deg[t]), "x_mm": float(self.x[t]), "y_mm": float(self.y[t]),
                 "ends_run": bool(self.ends_run[t]), "travel": bool(self.travel[t]), "reversal": bool(self.reversal[t])}
                for t in range(len(self.t_end))]


def step_features(env, rec, nominal) -> StepFeatures:
    """The path features of recording `rec` (module docstring); `nominal`: its nominal replay's
    column result (which step ended a run: the plan's)."""
    T = rec.T
    route = route_lib.take(env.routes, rec.index)
    t_end = rec.time_s
    t_start = np.concatenate([[0.0], t_end[:-1]])
    done = np.asarray(nominal.done, bool)
    first_done = np.zeros(T, bool)
    if done.any():
        first_done[int(np.argmax(done))] = True
    rs = np.asarray(nominal.run_start_s, np.float64)
    travel = np.concatenate([[rs[0] != 0.0], rs[1:] != rs[:-1]]) & ~done
    ends_run = travel | first_done
    # the plan's stop points (the log's nozzle after a run-ending step is past its travel)
    plan_end = np.zeros((T, 2))
    s = float(route.first_s)
    for t in range(T):
        adv = route_lib.advance_jit(route, np.float32(s), STEP_MM, np.float32(MAX_OFFSET_MM * rec.actions[t, 1]))
        plan_end[t] = np.asarray(adv.xy)
        s = float(adv.s_next)
        if bool(adv.path_done):
            plan_end[t + 1:] = plan_end[t]
            break
    start_xy, _ = route_lib.point_at(route, route.first_s)
    log_xy = rec.nozzle_mm[:, :2]
    seg_end = np.where(ends_run[:, None], plan_end, log_xy)
    seg_start = np.concatenate([np.asarray(start_xy)[None], log_xy[:-1]])
    dist = np.linalg.norm(seg_end - seg_start, axis=1)
    speed_cmd = np.asarray(action_speed(rec.actions[:, 0]), np.float64)
    dt = np.maximum(t_end - t_start, 1e-6)
    # a run-ending step's duration holds its travel: its printing part at the commanded speed
    dt_print = np.where(ends_run, np.minimum(dt, dist / np.maximum(speed_cmd, 1e-6)), dt)
    speed = dist / np.maximum(dt_print, 1e-6)
    accel = np.concatenate([[speed[0] / dt_print[0]], np.diff(speed) / dt_print[1:]])
    run0 = np.concatenate([[0.0], np.where(travel, t_end, np.nan)[:-1]])
    run0 = _ffill(run0)
    run_time = t_start + 0.5 * dt_print - run0
    d = seg_end - seg_start
    ang = np.arctan2(d[:, 1], d[:, 0])
    turn = np.degrees(np.abs((np.diff(ang, prepend=ang[0]) + np.pi) % (2 * np.pi) - np.pi))
    turn = np.where(dist > 1e-4, turn, 0.0)
    rev = np.zeros(T, bool)
    last = np.zeros(2)
    for t in range(T):
        for a in (0, 1):
            if abs(d[t, a]) > 1e-3:
                sgn = np.sign(d[t, a])
                if last[a] != 0 and sgn != last[a]:
                    rev[t] = True
                last[a] = sgn
    stops = np.array([[*plan_end[t], t_end[t]] for t in range(T) if ends_run[t]]).reshape(-1, 3)
    starts = np.concatenate([np.asarray(start_xy)[None], log_xy[travel]]).reshape(-1, 2)
    return StepFeatures(t_start, t_end, run_time, speed, accel, turn, seg_end[:, 0], seg_end[:, 1], ends_run, travel,
                        first_done, rev, stops, starts, seg_start, seg_end)


def _ffill(a: np.ndarray) -> np.ndarray:
    out = a.copy()
    for i in range(1, len(out)):
        if np.isnan(out[i]):
            out[i] = out[i - 1]
    return out


@dataclasses.dataclass
class BlockFeatures:
    """Per residual row (a block of a view; the rows of `diwbench.mismatch.fit.Rows`): its bed
    position x, y (mm), view coordinates u (along travel), v (left of it), the deposit's age
    there (s; inf where none was laid yet), its distance to the laid path (mm), and whether the
    nozzle's mask covers it; `classes` {name: bool (M,)} of CLASSES."""

    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    v: np.ndarray
    age: np.ndarray
    path_dist: np.ndarray
    masked: np.ndarray
    classes: dict[str, np.ndarray]


def _block_uv() -> tuple[np.ndarray, np.ndarray]:
    px = VIEW_MM / VIEW_PIXELS
    c = (np.arange(N_BLOCKS) * BLOCK_PX + 0.5 * BLOCK_PX - 0.5 * VIEW_PIXELS) * px
    v, u = np.meshgrid(c, c, indexing="ij")  # rows: v (left of travel), columns: u (along travel)
    return u.reshape(-1), v.reshape(-1)


def _block_masked() -> np.ndarray:
    from diwbench.envs.observation import MASK_FRACTION

    lo, hi = mask_bounds(VIEW_PIXELS, MASK_FRACTION)
    idx = np.arange(N_BLOCKS) * BLOCK_PX
    inside = (idx >= lo) & (idx + BLOCK_PX <= hi)
    return (inside[:, None] & inside[None, :]).reshape(-1)


def _laid(feat: StepFeatures, x, y, t_view, bead_width_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Age (s) of the deposit at points (x, y) seen at times t_view (inf: none there, i.e.
    farther than 3/4 of a bead width from the path laid by then), and the distance (mm) to the
    nearest stretch of path laid before then, from the executed segments and their times."""
    age = np.full(x.shape, np.inf)
    dist = np.full(x.shape, np.inf)
    for t in range(len(feat.t_end)):
        a, b = feat.seg_start[t], feat.seg_end[t]
        ab = b - a
        L2 = float(ab @ ab)
        w = np.clip(((x - a[0]) * ab[0] + (y - a[1]) * ab[1]) / L2, 0.0, 1.0) if L2 > 1e-12 else np.zeros(x.shape)
        d = np.hypot(x - (a[0] + w * ab[0]), y - (a[1] + w * ab[1]))
        t_laid = feat.t_start[t] + w * (feat.t_end[t] - feat.t_start[t])
        seen = t_laid <= t_view + 1e-9
        dist = np.where(seen, np.minimum(dist, d), dist)
        close = seen & (d < 0.75 * bead_width_mm)
        age = np.where(close, np.minimum(age, t_view - t_laid), age)
    return age, dist


def block_features(env, recs, nominals, feats: list[StepFeatures]) -> BlockFeatures:
    """Per-row block features of every recording (see BlockFeatures)."""
    u0, v0 = _block_uv()
    masked0 = _block_masked()
    w = env.bead_width_mm
    parts = {k: [] for k in ("x", "y", "u", "v", "age", "dist", "masked", "t", "run_time", "rev", "stop", "start")}
    for rec, nom, f in zip(recs, nominals, feats):
        T = rec.T
        h = np.asarray(nom.heading, np.float64)[:, None]
        cx, cy = rec.nozzle_mm[:, 0:1], rec.nozzle_mm[:, 1:2]
        x = cx + u0[None] * np.cos(h) - v0[None] * np.sin(h)
        y = cy + u0[None] * np.sin(h) + v0[None] * np.cos(h)
        tv = np.broadcast_to(f.t_end[:, None], x.shape)
        age, dist = _laid(f, x, y, tv, w)
        near_stop = np.zeros(x.shape, bool)
        for sx, sy, st in f.stops:
            near_stop |= (np.hypot(x - sx, y - sy) < NEAR_MM) & (tv >= st - 1e-9)
        near_start = np.zeros(x.shape, bool)
        for sx, sy in f.starts:
            near_start |= np.hypot(x - sx, y - sy) < NEAR_MM
        rev = np.zeros(T, bool)
        for t in np.flatnonzero(f.reversal):
            rev[t:t + 4] = True
        for k, a in (("x", x), ("y", y), ("u", np.broadcast_to(u0, x.shape)), ("v", np.broadcast_to(v0, x.shape)),
                     ("age", age), ("dist", dist), ("masked", np.broadcast_to(masked0, x.shape)), ("t", tv),
                     ("run_time", np.broadcast_to(f.run_time_s[:, None], x.shape)),
                     ("rev", np.broadcast_to(rev[:, None], x.shape)), ("stop", near_stop), ("start", near_start)):
            parts[k].append(np.asarray(a).reshape(-1))
    a = {k: np.concatenate(v) for k, v in parts.items()}
    ok = ~a["masked"]
    laid = ok & (a["dist"] < 0.75 * w)
    t_half = np.concatenate([np.full(r.T * N_BLOCKS ** 2, 0.5 * f.t_end[-1]) for r, f in zip(recs, feats)])
    xm = np.median(a["x"][laid]) if laid.any() else 0.0
    ym = np.median(a["y"][laid]) if laid.any() else 0.0
    classes = {
        "bead_core": ok & (a["dist"] < 0.25 * w), "bead_edge": ok & (a["dist"] >= 0.25 * w) & (a["dist"] < 0.75 * w),
        "empty_bed": ok & (a["dist"] > w), "young_deposit": laid & (a["age"] < 1.0),
        "mid_deposit": laid & (a["age"] >= 1.0) & (a["age"] < 4.0), "old_deposit": laid & (a["age"] >= 4.0),
        "run_start": ok & (a["run_time"] < RUN_START_S), "run_later": ok & (a["run_time"] >= RUN_START_S),
        "near_stop": ok & a["stop"], "near_start": ok & a["start"],
        "left_of_path": laid & (a["v"] > 0.15), "right_of_path": laid & (a["v"] < -0.15),
        "low_x": laid & (a["x"] < xm), "high_x": laid & (a["x"] >= xm),
        "low_y": laid & (a["y"] < ym), "high_y": laid & (a["y"] >= ym),
        "early": ok & (a["t"] < t_half), "late": ok & (a["t"] >= t_half),
        "after_reversal": ok & a["rev"],
    }
    return BlockFeatures(a["x"], a["y"], a["u"], a["v"], a["age"], a["dist"], a["masked"], classes)


def signature(r: np.ndarray, blocks: BlockFeatures) -> np.ndarray:
    """The residual's mean over each class of CLASSES (NaN for an empty class), (len(CLASSES),)."""
    return np.asarray([float(r[m].mean()) if m.any() else np.nan for m in blocks.classes.values()])


def signature_similarity(predicted: np.ndarray, observed: np.ndarray, sd: np.ndarray) -> float:
    """Cosine of a model's predicted change and the observed residual over the classes, each
    divided by its chance spread `sd` (classes without a spread or empty are left out)."""
    ok = np.isfinite(predicted) & np.isfinite(observed) & (sd > 0)
    if not ok.any():
        return 0.0
    a, b = predicted[ok] / sd[ok], observed[ok] / sd[ok]
    n = np.linalg.norm(a) * np.linalg.norm(b)
    return float(a @ b / n) if n > 0 else 0.0


def bed_map(r: np.ndarray, blocks: BlockFeatures, bed_size_mm: float, cell_mm: float = MAP_CELL_MM):
    """The residual's mean per bed cell over every block of every view that saw it: (mean (n, n),
    count (n, n)), NaN where no view looked; cell (iy, ix) spans [ix c, (ix + 1) c) in x."""
    n = int(np.ceil(bed_size_mm / cell_mm))
    ok = ~blocks.masked & (blocks.x >= 0) & (blocks.x < bed_size_mm) & (blocks.y >= 0) & (blocks.y < bed_size_mm)
    ix = np.clip((blocks.x[ok] / cell_mm).astype(int), 0, n - 1)
    iy = np.clip((blocks.y[ok] / cell_mm).astype(int), 0, n - 1)
    total = np.zeros((n, n))
    count = np.zeros((n, n))
    np.add.at(total, (iy, ix), r[ok])
    np.add.at(count, (iy, ix), 1.0)
    with np.errstate(invalid="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan), count


def regions(mean: np.ndarray, count: np.ndarray, cell_mm: float = MAP_CELL_MM, top: int = 5,
            min_views: int = 3) -> list[dict[str, Any]]:
    """The `top` bed cells of largest |mean residual| seen by at least `min_views` blocks."""
    m = np.where(count >= min_views, np.abs(np.nan_to_num(mean)), 0.0)
    order = np.argsort(m.ravel())[::-1][:top]
    out = []
    for k in order:
        iy, ix = divmod(int(k), mean.shape[1])
        if m[iy, ix] <= 0:
            break
        out.append({"x_mm": (ix + 0.5) * cell_mm, "y_mm": (iy + 0.5) * cell_mm, "residual": float(mean[iy, ix]),
                    "views": int(count[iy, ix])})
    return out
