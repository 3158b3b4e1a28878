"""Pre-sliced batches in fixed-size padded arrays, for sampling a slice per env inside jax.jit.

A `SliceBatch` holds B slices; every per-slice array has leading axis B. Segments are padded
to S = max_segments: padding entries have valid False, kind SEG_TRAVEL and start = end = the
slice's last valid end point (zero-length), so code that forgets the mask does not move.
Images are bool (R, R) indexed [iy, ix] (see diwbench.geometry.raster).

    batch = stack_slices(slices, max_segments=1024, dataset_id=...)
    one = take_slice(batch, idx)                  # idx may be traced; arrays lose the B axis
    idx = sample_indices(key, batch.n_slices, n)  # one slice per env
"""

from __future__ import annotations

import math
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from diwbench.geometry.errors import ParameterError, SegmentOverflowError
from diwbench.geometry.paths import SEG_PRINT, SEG_TRAVEL  # noqa: F401  (re-exported constants)
from diwbench.geometry.pipeline import Slice


@struct.dataclass
class SliceBatch:
    """B slices (B axis first; after `take_slice` the B axis is gone). Units mm.

    seg_start, seg_end: (B, S, 2) float32, segment end points (x, y) on the bed.
    seg_kind: (B, S) int32, SEG_PRINT = 0 / SEG_TRAVEL = 1.
    seg_role: (B, S) int32, ROLE_OUTLINE = 0 / ROLE_INFILL = 1 / ROLE_TRAVEL = 2.
    seg_valid: (B, S) bool; n_segments: (B,) int32 valid count (valid = first n_segments).
    target: (B, R, R) bool filled target; path_image: (B, R, R) bool planned print path.
    outline_length: (B,) float32, l (target boundary length); target_area: (B,) mm^2;
    printed_length, travel_length: (B,) float32; n_islands, n_holes: (B,) int32.
    Static (not traced): bed_size_mm, resolution, bead_width_mm, names (B slice names),
    dataset_id (split identity string).
    """

    seg_start: jax.Array
    seg_end: jax.Array
    seg_kind: jax.Array
    seg_role: jax.Array
    seg_valid: jax.Array
    n_segments: jax.Array
    target: jax.Array
    path_image: jax.Array
    outline_length: jax.Array
    target_area: jax.Array
    printed_length: jax.Array
    travel_length: jax.Array
    n_islands: jax.Array
    n_holes: jax.Array
    bed_size_mm: float = struct.field(pytree_node=False, default=18.0)
    resolution: int = struct.field(pytree_node=False, default=512)
    bead_width_mm: float = struct.field(pytree_node=False, default=0.6)
    names: tuple[str, ...] = struct.field(pytree_node=False, default=())
    dataset_id: str = struct.field(pytree_node=False, default="")

    @property
    def n_slices(self) -> int:
        """B (for a batched SliceBatch)."""
        return int(self.seg_start.shape[0]) if self.seg_start.ndim == 3 else 1

    @property
    def max_segments(self) -> int:
        return int(self.seg_start.shape[-2])

    @property
    def pixel_area_mm2(self) -> float:
        return (self.bed_size_mm / self.resolution) ** 2


def segments_needed(slices: Sequence[Slice]) -> int:
    """The largest segment count among the slices."""
    return max((len(s.path) for s in slices), default=0)


def stack_slices(
    slices: Sequence[Slice],
    max_segments: int | None = None,
    dataset_id: str = "",
    round_to: int = 64,
) -> SliceBatch:
    """Stack slices into one SliceBatch with a fixed segment axis S.

    max_segments None: the largest count rounded up to a multiple of `round_to`. A slice with
    more segments than `max_segments` raises SegmentOverflowError naming it and its count.
    All slices must share bed size, resolution and bead width.
    """
    if not slices:
        raise ParameterError("slices: expected at least one slice to stack (the split is empty or every slice was skipped)")
    cfg = slices[0].config
    for s in slices:
        c = s.config
        if (c.bed_size_mm, c.resolution, c.bead_width_mm) != (cfg.bed_size_mm, cfg.resolution, cfg.bead_width_mm):
            raise ParameterError(f"{s.name}: its bed size / resolution / bead width differ from {slices[0].name}'s")
    need = segments_needed(slices)
    if max_segments is None:
        max_segments = max(round_to, int(math.ceil(need / round_to)) * round_to)
    if isinstance(max_segments, bool) or not isinstance(max_segments, int) or max_segments < 1:
        raise ParameterError(f"max_segments: expected a positive integer, got {max_segments!r}")
    for s in slices:
        if len(s.path) > max_segments:
            raise SegmentOverflowError(
                f"{s.name}: its path has {len(s.path)} segments, more than max_segments = {max_segments} "
                f"(raise max_segments to at least {need})"
            )
    B, S, R = len(slices), max_segments, cfg.resolution
    start = np.zeros((B, S, 2), np.float32)
    end = np.zeros((B, S, 2), np.float32)
    kind = np.full((B, S), SEG_TRAVEL, np.int32)
    role = np.full((B, S), 2, np.int32)
    valid = np.zeros((B, S), bool)
    target = np.zeros((B, R, R), bool)
    path_img = np.zeros((B, R, R), bool)
    for b, s in enumerate(slices):
        p = s.path
        n = len(p)
        start[b, :n] = p.start
        end[b, :n] = p.end
        kind[b, :n] = p.kind
        role[b, :n] = p.role
        valid[b, :n] = True
        start[b, n:] = p.end[-1]
        end[b, n:] = p.end[-1]
        target[b] = s.target_image
        path_img[b] = s.path_image

    def f32(values):
        return jnp.asarray(np.asarray(values, np.float32))

    def i32(values):
        return jnp.asarray(np.asarray(values, np.int32))

    return SliceBatch(
        seg_start=jnp.asarray(start),
        seg_end=jnp.asarray(end),
        seg_kind=jnp.asarray(kind),
        seg_role=jnp.asarray(role),
        seg_valid=jnp.asarray(valid),
        n_segments=i32([len(s.path) for s in slices]),
        target=jnp.asarray(target),
        path_image=jnp.asarray(path_img),
        outline_length=f32([s.outline_length_mm for s in slices]),
        target_area=f32([s.target_area_mm2 for s in slices]),
        printed_length=f32([s.path.printed_length for s in slices]),
        travel_length=f32([s.path.travel_length for s in slices]),
        n_islands=i32([s.islands for s in slices]),
        n_holes=i32([s.holes for s in slices]),
        bed_size_mm=float(cfg.bed_size_mm),
        resolution=int(cfg.resolution),
        bead_width_mm=float(cfg.bead_width_mm),
        names=tuple(s.name for s in slices),
        dataset_id=dataset_id,
    )


def take_slice(batch: SliceBatch, index) -> SliceBatch:
    """Slice `index` (int or traced int32 scalar) of a batched SliceBatch, without the B axis.
    jit/vmap safe: `jax.vmap(lambda i: take_slice(batch, i))(indices)` gives one per env."""
    return jax.tree_util.tree_map(lambda x: x[index], batch)


def sample_indices(key: jax.Array, n_slices: int, n: int) -> jax.Array:
    """n slice indices drawn uniformly (with replacement) from [0, n_slices), int32 (n,)."""
    return jax.random.randint(key, (n,), 0, n_slices, dtype=jnp.int32)
