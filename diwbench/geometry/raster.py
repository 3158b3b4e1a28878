"""Rasterisation at bed resolution. Units mm.

Bed frame: the bed spans [0, L] x [0, L]. Images are (R, R) arrays indexed [iy, ix] (row = y);
pixel (iy, ix) has its centre at x = (ix + 0.5) L / R, y = (iy + 0.5) L / R. A pixel is set when
its centre lies inside the geometry (or on its boundary).
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from diwbench.geometry.paths import PrintPath, path_multilinestring


def pixel_centres(bed_size_mm: float, resolution: int) -> np.ndarray:
    """(R,) pixel-centre coordinates along either axis, mm."""
    return (np.arange(resolution) + 0.5) * (bed_size_mm / resolution)


def _edges(geom: BaseGeometry) -> np.ndarray:
    """(E, 2, 2) edges of every ring (exteriors and holes) of the polygon parts of geom."""
    rings = []
    for poly in shapely.get_parts(geom):
        if poly.geom_type != "Polygon" or poly.is_empty:
            continue
        for ring in (poly.exterior, *poly.interiors):
            xy = np.asarray(ring.coords, dtype=np.float64)
            rings.append(np.stack([xy[:-1], xy[1:]], axis=1))
    return np.concatenate(rings) if rings else np.zeros((0, 2, 2))


def rasterize(geom: BaseGeometry, bed_size_mm: float = 18.0, resolution: int = 512) -> np.ndarray:
    """(R, R) bool image of the (polygonal) geometry: True where the pixel centre is inside.

    Even-odd scan-line fill over pixel-centre rows (numpy): an edge crosses the rows whose
    centre y is in [y_low, y_high); a pixel is set when its centre x is in [x_in, x_out) of a
    crossing pair. Exact for the pixel-centre rule (same result as shapely.contains_xy except
    for centres exactly on the boundary)."""
    img = np.zeros((resolution, resolution), dtype=bool)
    if geom is None or geom.is_empty:
        return img
    e = _edges(geom)
    px = bed_size_mm / resolution
    ya, yb = e[:, 0, 1], e[:, 1, 1]
    ylo, yhi = np.minimum(ya, yb), np.maximum(ya, yb)
    r0 = np.clip(np.ceil(ylo / px - 0.5), 0, resolution).astype(np.int64)
    r1 = np.clip(np.ceil(yhi / px - 0.5), 0, resolution).astype(np.int64)
    count = r1 - r0
    if count.sum() == 0:
        return img
    edge = np.repeat(np.arange(len(e)), count)
    row = r0[edge] + (np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count))
    y = (row + 0.5) * px
    xa, xb = e[edge, 0, 0], e[edge, 1, 0]
    x = xa + (y - ya[edge]) * (xb - xa) / (yb[edge] - ya[edge])
    order = np.lexsort((x, row))
    row, x = row[order], x[order]
    left_row, xl, xr = row[0::2], x[0::2], x[1::2]
    ia = np.clip(np.ceil(xl / px - 0.5), 0, resolution).astype(np.int64)
    ib = np.clip(np.ceil(xr / px - 0.5), 0, resolution).astype(np.int64)
    acc = np.zeros((resolution, resolution + 1), dtype=np.int32)
    np.add.at(acc, (left_row, ia), 1)
    np.add.at(acc, (left_row, ib), -1)
    img[:] = np.cumsum(acc, axis=1)[:, :resolution] > 0
    return img


def path_footprint(path: PrintPath, width_mm: float) -> BaseGeometry:
    """The area within width/2 of the print segments (round caps and joins), mm."""
    lines = path_multilinestring(path)
    if lines.is_empty:
        return lines
    return lines.buffer(width_mm / 2.0, quad_segs=4)


def rasterize_path(path: PrintPath, width_mm: float, bed_size_mm: float = 18.0, resolution: int = 512) -> np.ndarray:
    """(R, R) bool image of the planned print path drawn `width_mm` wide (travel not drawn)."""
    return rasterize(path_footprint(path, width_mm), bed_size_mm, resolution)


def image_area_mm2(image: np.ndarray, bed_size_mm: float = 18.0) -> float:
    """Area (mm^2) of the set pixels of an (R, R) image."""
    return float(np.count_nonzero(image)) * (bed_size_mm / image.shape[0]) ** 2
