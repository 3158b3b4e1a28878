"""Neighbour search for the particle phase: a uniform grid of cells of the kernel radius H,
found by sorting particles by cell key. Cost grows as P log P (the sort) plus P * 9 * L.

Why our own: JAX has no cell list in its standard tools (jax-md's is not a dependency we want
for one function); this one is static-shaped, vmap-able and reads only sorted keys.

For each particle the candidates are the particles of its 27 surrounding cells, read as 9 rows
of 3 consecutive cells (x is the fastest key axis, so each row is one contiguous run of the
sorted order), each row truncated to `neighbors_per_row` entries (144 candidates at the default
16). About 14 of them lie within H of a particle at rest density, so `compact_candidates` keeps,
once per substep, those within H (1 + NEIGHBOR_SKIN) in a list of `max_neighbors` (32): the
PBF iterations, which gather every candidate each time, then read 32 instead of 144. The skin
covers the particles' moves during the iterations; the kernels still mask r >= H themselves.

Candidate lists hold pool indices as int16 when the pool allows (< 32767 slots): the (P, 144)
lists and their running counts are the largest arrays of a substep (150 M entries at 1024
particles x 1024 envs), so half-width indices halve the memory they move.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from diwbench.sim.config import SimConfig

_ROW_OFFSETS = jnp.array([(dy, dz) for dz in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=jnp.int32)
_INACTIVE_KEY = jnp.iinfo(jnp.int32).max
NEIGHBOR_SKIN = 0.2
"""Compacted lists keep candidates within (1 + NEIGHBOR_SKIN) H."""


def index_dtype(pool_size: int):
    """The integer type of candidate lists: int16 where every index and the empty marker
    (pool_size) fit, else int32."""
    return jnp.int16 if pool_size < jnp.iinfo(jnp.int16).max else jnp.int32


def cell_keys(positions: jnp.ndarray, active: jnp.ndarray, config: SimConfig):
    """Integer cell coordinates (P, 3) (with one ghost cell each side) and linear keys (P,)."""
    nx, ny, nz = config.grid_shape
    h = config.kernel_radius_mm
    c = jnp.floor(positions / h).astype(jnp.int32) + 1
    c = jnp.clip(c, 1, jnp.array([nx - 2, ny - 2, nz - 2], dtype=jnp.int32))
    key = c[:, 0] + nx * (c[:, 1] + ny * c[:, 2])
    key = jnp.where(active, key, _INACTIVE_KEY)
    return c, key


def search_sorted(sorted_key: jnp.ndarray, queries: jnp.ndarray) -> jnp.ndarray:
    """Left insertion points (int32, shape of `queries`) of `queries` in `sorted_key` (P,).

    On a GPU the binary search is unrolled ("scan_unrolled"): its ~log2(P) steps then run
    in one fused kernel. The default "scan" form is a loop of them, which on an H100 at
    1024 particles x 1024 envs took 2.6 ms of an 11.3 ms substep (the loop's kernels plus
    copies of its carried (E, P, 9) arrays every step; `bench sim --profile`). On the CPU
    the loop is the faster (2-core CPU: 12 vs 37 ms for the grid at 16 envs)."""
    def search(method):
        return lambda k, q: jnp.searchsorted(k, q, side="left", method=method).astype(jnp.int32)

    return jax.lax.platform_dependent(sorted_key, queries, cpu=search("scan"), default=search("scan_unrolled"))


def grid_candidates(positions: jnp.ndarray, active: jnp.ndarray, config: SimConfig):
    """Candidate neighbour indices of every particle.

    positions: (P, 3) mm; active: (P,) bool.
    Returns (candidates (P, 9*L) of `index_dtype(P)`, with P marking an empty slot; overflow
    () int32: the largest number of particles a row held beyond L, 0 when nothing was dropped).
    """
    p = positions.shape[0]
    itype = index_dtype(p)
    nx, ny, _ = config.grid_shape
    lim = config.neighbors_per_row
    cells, key = cell_keys(positions, active, config)
    order = jnp.argsort(key)
    sorted_key = key[order]
    order = order.astype(itype)
    # First key of each row (x - 1, y + dy, z + dz) and one past its last (x + 1, ...).
    lo = (cells[:, None, 0] - 1) + nx * ((cells[:, None, 1] + _ROW_OFFSETS[None, :, 0])
                                         + ny * (cells[:, None, 2] + _ROW_OFFSETS[None, :, 1]))
    bounds = search_sorted(sorted_key, jnp.concatenate([lo, lo + 3], axis=1))  # (P, 18)
    start, end = bounds[:, :9], bounds[:, 9:]
    slot = start[..., None] + jnp.arange(lim, dtype=jnp.int32)  # (P, 9, L)
    ok = (slot < end[..., None]) & active[:, None, None]
    cand = jnp.where(ok, order[jnp.minimum(slot, p - 1)], jnp.asarray(p, itype))
    overflow = jnp.max(jnp.where(active[:, None], end - start - lim, 0))
    return cand.reshape(p, 9 * lim), jnp.maximum(overflow, 0).astype(jnp.int32)


def compact_candidates(positions: jnp.ndarray, candidates: jnp.ndarray, config: SimConfig):
    """Keep the candidates within H (1 + NEIGHBOR_SKIN) of each particle, at most
    `max_neighbors`, in their grid order (a per-row scatter, no sort).

    positions: (P, 3) mm; candidates: (P, M) from `grid_candidates` (P = empty).
    Returns (compact (P, K), of the candidates' integer type, with P for empty slots; overflow
    () int32: the largest number of close candidates a particle had beyond K). With K >= M
    nothing is done.
    """
    p, m = candidates.shape
    k = config.max_neighbors
    itype = candidates.dtype
    if k >= m:
        return candidates, jnp.zeros((), jnp.int32)
    padded = jnp.concatenate([positions, jnp.full((1, 3), 1e6, positions.dtype)])
    d = positions[:, None, :] - padded[candidates]
    radius = config.kernel_radius_mm * (1.0 + NEIGHBOR_SKIN)
    keep = (jnp.sum(d * d, axis=-1) < radius * radius) & (candidates < p)
    keep = keep & (candidates != jnp.arange(p, dtype=itype)[:, None])
    count = jnp.cumsum(keep, axis=1, dtype=itype)  # at most M <= 32767 (static shape)
    # Kept candidate j goes to column count_j - 1; the others, and kept ones beyond K, to
    # column K + j, past the end: dropped without a write. So every index of a row is
    # distinct (kept columns rise with j) and the scatter needs no atomics or ordering
    # (with a shared discard column, the ~130 dropped writes of a row would collide).
    col = jnp.arange(m, dtype=jnp.int32)
    slot = jnp.where(keep & (count <= k), count.astype(jnp.int32) - 1, k + col)
    rows = jnp.broadcast_to(jnp.arange(p)[:, None], slot.shape)
    out = jnp.full((p, k), p, itype).at[rows, slot].set(candidates, mode="drop", unique_indices=True)
    overflow = jnp.max(count[:, -1].astype(jnp.int32)) - k
    return out, jnp.maximum(overflow, 0).astype(jnp.int32)


def dense_candidates(positions: jnp.ndarray, active: jnp.ndarray, radius: float):
    """Reference O(P^2) search (tests only): (P, P) bool, True where j != i are both active and
    |x_i - x_j| < radius."""
    d2 = jnp.sum((positions[:, None, :] - positions[None, :, :]) ** 2, axis=-1)
    p = positions.shape[0]
    both = active[:, None] & active[None, :] & ~jnp.eye(p, dtype=bool)
    return both & (d2 < radius * radius)


def pairs_within(positions, candidates, active, radius):
    """(P, P) bool adjacency from grid candidates, masked to |x_i - x_j| < radius (tests)."""
    p = positions.shape[0]
    padded = jnp.concatenate([positions, jnp.full((1, 3), 1e9, positions.dtype)])
    d2 = jnp.sum((positions[:, None, :] - padded[candidates]) ** 2, axis=-1)
    hit = (d2 < radius * radius) & (candidates != jnp.arange(p)[:, None]) & (candidates < p)
    adj = jnp.zeros((p, p + 1), bool).at[jnp.arange(p)[:, None], candidates].max(hit)
    return adj[:, :p] & active[:, None] & active[None, :]

