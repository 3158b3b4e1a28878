"""Printing a polyline: split it into short moves, plan junction speeds under the acceleration
limit, and run the moves through the simulator (a `lax.scan`, in chunks for progress reports).
"""

from __future__ import annotations

from typing import Callable

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from diwbench.sim.simulator import Simulator
from diwbench.sim.state import SimState


def volume_flow_mm3_s(speed_mm_s: float, bead_width_mm: float, print_height_mm: float) -> float:
    """Flow (mm^3/s) that lays a bead of `bead_width_mm` at `speed_mm_s` by volume: an
    elliptical cross-section of the bead width by the nozzle height, width x height x pi/4."""
    return float(speed_mm_s * bead_width_mm * print_height_mm * np.pi / 4.0)


def plan_polyline(waypoints, feed: float, max_accel: float, step_mm: float = 0.315):
    """Split the polyline `waypoints` (N, 3) mm into moves of at most `step_mm` and give each its
    exit speed: `feed` along straight runs, the cosine-law junction speed at corners, 0 at the
    end, then lowered (backward pass) so every move can brake in time for the next.
    Returns (targets (M, 3) mm, exit_speeds (M,) mm/s)."""
    w = np.asarray(waypoints, np.float64)
    if w.ndim != 2 or w.shape[1] != 3 or len(w) < 2:
        raise ValueError(f"waypoints must have shape (N, 3) with N >= 2, got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("waypoints must be finite")
    if not (np.isfinite(feed) and feed > 0):
        raise ValueError(f"feed must be a positive speed in mm/s, got {feed!r}")
    targets, exits, lengths = [], [], []
    dirs = []
    for a, b in zip(w[:-1], w[1:]):
        seg = b - a
        ln = float(np.linalg.norm(seg))
        if ln < 1e-9:
            continue
        dirs.append(seg / ln)
        n = int(np.ceil(ln / step_mm - 1e-9))
        for k in range(1, n + 1):
            targets.append(a + seg * (k / n))
            lengths.append(ln / n)
            exits.append(feed)
        # the last step of this segment meets the next segment's first
        exits[-1] = -1.0  # placeholder: corner, filled below
    corner_idx = [i for i, e in enumerate(exits) if e < 0]
    for j, i in enumerate(corner_idx):
        if j + 1 < len(dirs):
            cos = float(np.dot(dirs[j], dirs[j + 1]))
            exits[i] = feed * max(cos, 0.0) ** 4
        else:
            exits[i] = 0.0
    exits = np.asarray(exits)
    lengths = np.asarray(lengths)
    for i in range(len(exits) - 2, -1, -1):
        exits[i] = min(exits[i], np.sqrt(exits[i + 1] ** 2 + 2.0 * max_accel * lengths[i + 1]))
    return np.asarray(targets, np.float32), exits.astype(np.float32)


@flax.struct.dataclass
class MoveTable:
    """A sequence of M moves for `run_moves`: target (M, 3) mm, feed (M,) mm/s, exit speed
    (M,) mm/s, flow (M,) mm^3/s, and the least duration of each (M,) s (dwells)."""

    target: jnp.ndarray
    feed: jnp.ndarray
    exit_speed: jnp.ndarray
    flow: jnp.ndarray
    min_duration: jnp.ndarray

    @property
    def n_moves(self) -> int:
        return int(self.target.shape[0])

    @staticmethod
    def concat(*tables: "MoveTable") -> "MoveTable":
        return jax.tree_util.tree_map(lambda *a: np.concatenate(a), *tables)

    def padded(self, n: int) -> "MoveTable":
        """This table grown to `n` moves with zero-length, zero-duration moves at its last
        target (they take no time), e.g. to stack tables or fill a compiled chunk."""
        m = self.n_moves
        if m >= n:
            return self
        return MoveTable.concat(self, move_table(np.repeat(np.asarray(self.target[-1:]), n - m, 0), 1.0, 0.0, 0.0, 0.0))


def move_table(targets, feed, exit_speeds, flow, min_duration=0.0) -> MoveTable:
    """A `MoveTable` from targets (M, 3) and per-move or scalar speeds, flows and durations."""
    t = np.asarray(targets, np.float32).reshape(-1, 3)
    m = len(t)
    full = lambda v: np.broadcast_to(np.asarray(v, np.float32), (m,)).copy()  # noqa: E731
    return MoveTable(t, full(feed), full(exit_speeds), full(flow), full(min_duration))


def dwell_table(position, duration_s: float, chunk_s: float = 0.32) -> MoveTable:
    """Zero-length moves holding the nozzle at `position` (3,) for `duration_s` in total."""
    n = max(1, int(np.ceil(duration_s / chunk_s)))
    return move_table(np.repeat(np.asarray(position, np.float32)[None], n, 0), 1.0, 0.0, 0.0, duration_s / n)


def line_table(config, start, end, feed: float, flow: float, settle_s: float = 0.0) -> MoveTable:
    """Print the straight line `start` -> `end` ((2,) mm, at print height) at `feed` (mm/s) and
    `flow` (mm^3/s), lift 1 mm, then settle for `settle_s` (s; none if 0). `config`: SimConfig."""
    z = config.print_height_mm
    a = np.array([*start, z], np.float32)
    b = np.array([*end, z], np.float32)
    tg, ex = plan_polyline(np.stack([a, b]), feed, config.gantry_max_accel_mm_s2)
    table = move_table(tg, feed, ex, flow)
    lift = b + np.array([0, 0, 1.0], np.float32)
    table = MoveTable.concat(table, move_table(lift[None], 1.0, 0.0, 0.0))
    if settle_s > 0:
        table = MoveTable.concat(table, dwell_table(lift, settle_s))
    return table


def run_moves(
    sim: Simulator, state: SimState, table: MoveTable, *, chunk: int = 8,
    on_chunk: Callable[[int, SimState], None] | None = None,
) -> SimState:
    """Execute a `MoveTable` through `sim.move`, `chunk` moves per compiled call (a short last
    chunk is padded with zero-length, zero-duration moves, which take no time).
    `on_chunk(moves_done, state)` is called after each chunk (progress bars)."""
    m = table.n_moves
    fn = _chunk_runner(sim, chunk)
    done = 0
    while done < m:
        part = jax.tree_util.tree_map(lambda a: np.asarray(a[done : done + chunk]), table)
        real = part.target.shape[0]
        part = part.padded(chunk)
        state = fn(state, jax.tree_util.tree_map(jnp.asarray, part))
        done += real
        if on_chunk is not None:
            on_chunk(done, state)
    return state


_RUNNERS: dict = {}


def _chunk_runner(sim: Simulator, chunk: int):
    key = (id(sim), chunk)
    if key not in _RUNNERS:

        def run(state, part: MoveTable):
            def body(st, mv):
                return sim.move(st, mv.target, mv.feed, mv.exit_speed, mv.flow, mv.min_duration), None

            state, _ = jax.lax.scan(body, state, part)
            return state

        _RUNNERS[key] = jax.jit(run)
    return _RUNNERS[key]
