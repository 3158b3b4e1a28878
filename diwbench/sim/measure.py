"""Read-outs of a deposit heightmap (host side, numpy): bead width across a printed line and
the largest height."""

from __future__ import annotations

import numpy as np

WIDTH_THRESHOLD_MM = 0.02  # a cell counts as covered above this height


def sample_heights(heightmap: np.ndarray, points: np.ndarray, cell_mm: float) -> np.ndarray:
    """Bilinear heights (mm) of heightmap (n, n) [iy, ix] at points (..., 2) mm; 0 off the bed."""
    n = heightmap.shape[0]
    g = points / cell_mm - 0.5
    inside = np.all((g >= -0.5) & (g <= n - 0.5), axis=-1)
    g = np.clip(g, 0.0, n - 1.0)
    i0 = np.clip(np.floor(g).astype(int), 0, n - 2)
    f = g - i0
    ix, iy, fx, fy = i0[..., 0], i0[..., 1], f[..., 0], f[..., 1]
    h = (heightmap[iy, ix] * (1 - fx) + heightmap[iy, ix + 1] * fx) * (1 - fy) + (
        heightmap[iy + 1, ix] * (1 - fx) + heightmap[iy + 1, ix + 1] * fx
    ) * fy
    return np.where(inside, h, 0.0)


def bead_widths(
    heightmap, cell_mm: float, start, end, *, margin_mm: float = 1.0, every_mm: float = 0.1,
    half_span_mm: float = 2.0, threshold_mm: float = WIDTH_THRESHOLD_MM,
) -> np.ndarray:
    """Widths (mm) of the bead printed from `start` to `end` (2,) mm, measured on cross-sections
    perpendicular to it every `every_mm`, `margin_mm` clear of both ends: the covered length
    (height > threshold) of each cross-section, sampled at cell_mm / 4."""
    heightmap = np.asarray(heightmap, np.float64)
    a, b = np.asarray(start, float)[:2], np.asarray(end, float)[:2]
    length = float(np.linalg.norm(b - a))
    if length <= 2 * margin_mm:
        raise ValueError(f"line of {length:.3f} mm is too short for a {margin_mm} mm margin at each end")
    u = (b - a) / length
    nrm = np.array([-u[1], u[0]])
    along = np.arange(margin_mm, length - margin_mm + 1e-9, every_mm)
    ds = cell_mm / 4.0
    across = np.arange(-half_span_mm, half_span_mm + 1e-9, ds)
    pts = a + along[:, None, None] * u + across[None, :, None] * nrm
    h = sample_heights(heightmap, pts, cell_mm)
    return np.sum(h > threshold_mm, axis=1) * ds
