"""A task's route over each slice: the print path as one arc-length line, for distance-based steps.

Host side (numpy, once per environment): `build_routes` turns a `SliceBatch` into `Routes`, the
segments a task prints (the outline task keeps the outline rings and the travel between them;
the infill task keeps the whole path), with each segment's start arc length, the arc where its
print run ends and where the next run starts, and the task's target and path images.

Device side (JAX, inside `step`): `point_at`, `segment_after` and friends look up positions and
directions by arc length with `searchsorted`, so any step of 0.315 mm may cross corners.

Arc length s runs over print and travel segments alike (mm). A "run" is a maximal sequence of
consecutive print segments; runs are joined by exactly one travel segment.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import shapely
from flax import struct
from scipy import ndimage

from diwbench.data.batch import SliceBatch
from diwbench.geometry.paths import ROLE_INFILL, SEG_PRINT
from diwbench.geometry.raster import rasterize

TASKS = ("outline", "infill")


@struct.dataclass
class Routes:
    """B routes padded to S segments (mm; B axis first, gone after `take`).

    start, end: (B, S, 2) segment end points. is_print: (B, S) bool. s0: (B, S) arc length at
    each segment's start; s1: (B, S) at its end (padding: s0 = s1 = total). run_end: (B, S) arc
    where the segment's run ends (travel: its own end). next_start: (B, S) arc where the next
    run starts after this segment's run (total if none). first_s: (B,) arc of the first print
    segment's start; total: (B,) arc of the last print segment's end. outline_length: (B,) l.
    target, path: (B, R, R) uint8 task target and planned-path images.
    """

    start: jax.Array
    end: jax.Array
    is_print: jax.Array
    s0: jax.Array
    s1: jax.Array
    run_end: jax.Array
    next_start: jax.Array
    first_s: jax.Array
    total: jax.Array
    outline_length: jax.Array
    printed_length: jax.Array
    target: jax.Array
    path: jax.Array


def _task_segments(batch: SliceBatch, b: int, task: str):
    """The (start, end, is_print) segments of slice b that `task` prints, travel merged, leading
    and trailing travel dropped."""
    n = int(batch.n_segments[b])
    start = np.asarray(batch.seg_start[b, :n], np.float64)
    end = np.asarray(batch.seg_end[b, :n], np.float64)
    kind = np.asarray(batch.seg_kind[b, :n])
    role = np.asarray(batch.seg_role[b, :n])
    keep = np.ones(n, bool) if task == "infill" else ~((kind == SEG_PRINT) & (role == ROLE_INFILL))
    segs: list[list] = []
    for a, e, k in zip(start[keep], end[keep], kind[keep]):
        printing = k == SEG_PRINT
        if not printing and segs and not segs[-1][2]:
            segs[-1][1] = e  # merge consecutive travel moves into one
            continue
        if printing and segs and segs[-1][2] and np.linalg.norm(segs[-1][1] - a) > 1e-6:
            segs.append([segs[-1][1], a, False])  # a jump between print segments: travel
        segs.append([a, e, printing])
    while segs and not segs[0][2]:
        segs.pop(0)
    while segs and not segs[-1][2]:
        segs.pop()
    if not segs:
        raise ValueError(f"slice {batch.names[b] if batch.names else b}: no print segment for the {task} task")
    return segs


def outline_band(target: np.ndarray, width_px: float) -> np.ndarray:
    """The part of a filled target (R, R) bool within `width_px` pixels of its boundary (outer
    rings and holes): the area an outline bead of that width is meant to cover."""
    inside = ndimage.distance_transform_edt(target)
    return target & (inside <= width_px)


def build_routes(batch: SliceBatch, task: str) -> Routes:
    """Routes of every slice of `batch` for `task` ('outline' or 'infill').

    Targets: the infill task's target is the filled slice; the outline task's is the band of
    one bead width inside the slice's boundary (`outline_band`), so that a perfect outline print
    has zero average offset. Path images: the print segments drawn one bead width wide.
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    B, R = batch.n_slices, batch.resolution
    per = [_task_segments(batch, b, task) for b in range(B)]
    S = max(len(p) for p in per)
    start = np.zeros((B, S, 2), np.float32)
    end = np.zeros((B, S, 2), np.float32)
    is_print = np.zeros((B, S), bool)
    s0 = np.zeros((B, S), np.float32)
    s1 = np.zeros((B, S), np.float32)
    run_end = np.zeros((B, S), np.float32)
    next_start = np.zeros((B, S), np.float32)
    first_s = np.zeros(B, np.float32)
    total = np.zeros(B, np.float32)
    printed = np.zeros(B, np.float32)
    target = np.zeros((B, R, R), np.uint8)
    path = np.zeros((B, R, R), np.uint8)
    px = batch.bed_size_mm / R
    w = batch.bead_width_mm
    for b, segs in enumerate(per):
        m = len(segs)
        a = np.array([s[0] for s in segs])
        e = np.array([s[1] for s in segs])
        pr = np.array([s[2] for s in segs])
        ln = np.linalg.norm(e - a, axis=1)
        c0 = np.concatenate([[0.0], np.cumsum(ln)[:-1]])
        c1 = c0 + ln
        # run ends, backwards: a print segment's run ends where the last print segment before
        # the next travel ends
        re = np.zeros(m)
        nx = np.zeros(m)
        cur_end, cur_next = c1[-1], c1[-1]
        for i in range(m - 1, -1, -1):
            if pr[i]:
                re[i], nx[i] = cur_end, cur_next
            else:
                re[i], nx[i] = c1[i], c1[i]
                cur_end, cur_next = c0[i], c1[i]
        start[b, :m], end[b, :m] = a, e
        start[b, m:], end[b, m:] = e[-1], e[-1]
        is_print[b, :m] = pr
        s0[b, :m], s1[b, :m] = c0, c1
        s0[b, m:] = s1[b, m:] = c1[-1]
        run_end[b, :m], next_start[b, :m] = re, nx
        run_end[b, m:] = next_start[b, m:] = c1[-1]
        first_s[b], total[b] = c0[0], c1[-1]
        printed[b] = float(np.sum(ln[pr]))
        tgt = np.asarray(batch.target[b], bool)
        target[b] = outline_band(tgt, w / px) if task == "outline" else tgt
        lines = [shapely.LineString([tuple(p), tuple(q)]) for p, q, k in zip(a, e, pr) if k]
        foot = shapely.union_all([ln_.buffer(0.5 * w, cap_style="round") for ln_ in lines])
        path[b] = rasterize(foot, batch.bed_size_mm, R)
    j = jnp.asarray
    return Routes(
        start=j(start), end=j(end), is_print=j(is_print), s0=j(s0), s1=j(s1), run_end=j(run_end),
        next_start=j(next_start), first_s=j(first_s), total=j(total),
        outline_length=j(np.asarray(batch.outline_length, np.float32)), printed_length=j(printed),
        target=j(target), path=j(path),
    )


def take(routes: Routes, index) -> Routes:
    """Route `index` (int or traced scalar), without the B axis."""
    return jax.tree_util.tree_map(lambda x: x[index], routes)


# ---- device-side look-ups (one route, no B axis) -------------------------------------------
def _segment_ending_at_or_after(route: Routes, s):
    """Index of the segment with s0 <= s <= s1 (the earlier one at a joint)."""
    i = jnp.searchsorted(route.s1, s, side="left")
    return jnp.clip(i, 0, route.s1.shape[0] - 1)


def segment_after(route: Routes, s):
    """Index of the segment that continues from arc s (s0 <= s < s1), skipping zero-length ones."""
    i = jnp.searchsorted(route.s1, s, side="right")
    return jnp.clip(i, 0, route.s1.shape[0] - 1)


def direction(route: Routes, i):
    """Unit direction (2,) of segment i (x axis for a zero-length one)."""
    d = route.end[i] - route.start[i]
    n = jnp.sqrt(jnp.sum(d * d))
    return jnp.where(n > 1e-9, d / jnp.maximum(n, 1e-9), jnp.array([1.0, 0.0]))


def point_at(route: Routes, s):
    """Position (2,) mm at arc s and the unit direction (2,) of the segment it lies on."""
    i = _segment_ending_at_or_after(route, s)
    ln = route.s1[i] - route.s0[i]
    f = jnp.where(ln > 1e-9, (s - route.s0[i]) / jnp.maximum(ln, 1e-9), 1.0)
    p = route.start[i] + jnp.clip(f, 0.0, 1.0) * (route.end[i] - route.start[i])
    return p, direction(route, i)


def heading_at(route: Routes, s):
    """Print direction (rad) of the segment that continues from arc s."""
    d = direction(route, segment_after(route, s))
    return jnp.arctan2(d[1], d[0])


def clearance_to_earlier_print(route: Routes, s, margin_mm: float):
    """Distance (mm) from the point at arc s to the route printed before arc s - margin_mm (the
    print segments up to there; travel lays nothing); a large number (1e6) where none was.

    Where it is small the path comes back beside (or across) material it laid earlier: a hairpin,
    a wall printed next to its own return. `margin_mm` leaves out the stretch just laid that
    leads to s (on a straight line its nearest earlier point is margin_mm away)."""
    cut = s - margin_mm
    p, _ = point_at(route, s)
    ln = route.s1 - route.s0  # (S,)
    # each segment cut off at arc `cut`: [start, start + t_max (end - start)] with t_max in [0, 1]
    t_max = jnp.clip((cut - route.s0) / jnp.maximum(ln, 1e-9), 0.0, 1.0)
    d = route.end - route.start  # (S, 2)
    t = jnp.sum((p - route.start) * d, axis=-1) / jnp.maximum(jnp.sum(d * d, axis=-1), 1e-12)
    nearest = route.start + jnp.clip(t, 0.0, t_max)[:, None] * d
    dist = jnp.sqrt(jnp.sum((nearest - p) ** 2, axis=-1))
    before = route.is_print & (route.s0 < cut)
    return jnp.min(jnp.where(before, dist, 1e6))


class Advance(NamedTuple):
    """One control step along a route (`advance`): where the nozzle goes, and what follows.

    xy: (2,) mm, the step's end point moved `offset_mm` to the left of the path. s_new: arc at
    the step's end (a step stops at its run's end). run_done, path_done: bool, the step ended its
    run / the whole route. s_next: arc the next step starts from (the next run's start after a
    run ends, else s_new); next_xy: (2,) mm, the point there (where a travel move goes)."""

    xy: jax.Array
    s_new: jax.Array
    run_done: jax.Array
    path_done: jax.Array
    s_next: jax.Array
    next_xy: jax.Array


def advance(route: Routes, s, step_mm: float, offset_mm) -> Advance:
    """One control step of `step_mm` along the route from arc s with a sideways offset (mm):
    the kinematics of the env's step, shared with the printer driver (`diwbench.printer`)."""
    i_now = segment_after(route, s)
    run_end = route.run_end[i_now]
    s_new = jnp.minimum(s + step_mm, run_end)
    xy, d = point_at(route, s_new)
    normal = jnp.array([-d[1], d[0]])
    run_done = s_new >= run_end - 1e-5
    path_done = s_new >= route.total - 1e-5
    s_next = jnp.where(run_done & ~path_done, route.next_start[i_now], s_new)
    next_xy, _ = point_at(route, s_next)
    return Advance(xy + offset_mm * normal, s_new, run_done, path_done, s_next, next_xy)


advance_jit = jax.jit(advance, static_argnums=2)
"""`advance` compiled once, for loops over steps on the host (the printer session, the mismatch
tool's run clock): one route of `take`, arc s and offset as arrays."""
