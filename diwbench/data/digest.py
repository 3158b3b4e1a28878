"""Content digests of built slices: what a suite manifest freezes and a result records, so that
a changed slicer, mesh or setting shows as a different digest, not as silently different
numbers.

A slice's digest is the sha256 (first 16 hex) of its bed (size, resolution, bead width), its
filled target image and its print path (segment end points rounded to 0.1 um after a float32
cast, kinds and roles), the same whether it is read from a built `Slice` or from a row of a
`SliceBatch` (which holds float32 end points).
"""

from __future__ import annotations

import hashlib

import numpy as np


def slice_digest(target, seg_start, seg_end, seg_kind, seg_role, bed_size_mm: float, resolution: int,
                 bead_width_mm: float) -> str:
    """16-hex digest of one slice from its arrays: target (R, R) bool, seg_start and seg_end
    (n, 2) mm, seg_kind and seg_role (n,) ints (the valid segments only)."""
    h = hashlib.sha256()
    h.update(f"bed={float(bed_size_mm):.6f},R={int(resolution)},w={float(bead_width_mm):.6f}".encode())
    h.update(np.packbits(np.asarray(target, bool)).tobytes())
    for ends in (seg_start, seg_end):
        mm = np.round(np.asarray(ends, np.float32).astype(np.float64), 4)
        h.update(np.ascontiguousarray(np.rint(mm * 1e4).astype(np.int64)).tobytes())
    h.update(np.asarray(seg_kind, np.int8).tobytes())
    h.update(np.asarray(seg_role, np.int8).tobytes())
    return h.hexdigest()[:16]


def digest_of_slice(sl) -> str:
    """The digest of a built `diwbench.geometry.pipeline.Slice`."""
    p, c = sl.path, sl.config
    return slice_digest(sl.target_image, p.start, p.end, p.kind, p.role, c.bed_size_mm, c.resolution, c.bead_width_mm)


def batch_digests(batch) -> list[str]:
    """The digest of every slice of a `diwbench.data.SliceBatch`."""
    out = []
    for b in range(batch.n_slices):
        n = int(batch.n_segments[b])
        out.append(slice_digest(np.asarray(batch.target[b]), np.asarray(batch.seg_start[b])[:n],
                                np.asarray(batch.seg_end[b])[:n], np.asarray(batch.seg_kind[b])[:n],
                                np.asarray(batch.seg_role[b])[:n], batch.bed_size_mm, batch.resolution,
                                batch.bead_width_mm))
    return out


def content_digest(digests, name: str = "") -> str:
    """16-hex digest of a list of slice digests in order (a suite's content hash)."""
    return hashlib.sha256((name + "|" + ",".join(digests)).encode()).hexdigest()[:16]
