"""Zig-zag infill: parallel lines at bead-width spacing, joined end to end with alternating
direction where the connector stays inside the infill region. Units mm.

Lines run along `angle_deg` (counter-clockwise from +x). In the rotated frame the scan lines
are horizontal at y_i = y_min + m + i w, i = 0 .. n-1, with n = floor(H / w) + 1 lines over
the region's height H and the leftover m = (H - (n - 1) w) / 2 split evenly at both sides.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import MultiPolygon

EDGE_EPS_MM = 1e-4
"""Scan lines are kept this far inside the region's extreme y, so none runs along an edge."""


def scanlines(clip: MultiPolygon, spacing: float) -> np.ndarray:
    """y (mm) of the horizontal scan lines over `clip`, spaced `spacing` apart, centred."""
    if clip.is_empty:
        return np.zeros(0)
    _, y0, _, y1 = clip.bounds
    height = y1 - y0
    n = int(math.floor(height / spacing + 1e-6)) + 1
    margin = (height - (n - 1) * spacing) / 2.0
    ys = y0 + margin + spacing * np.arange(n)
    return np.clip(ys, y0 + EDGE_EPS_MM, y1 - EDGE_EPS_MM) if height > 2 * EDGE_EPS_MM else np.array([(y0 + y1) / 2])


def scan_intervals(clip: MultiPolygon, ys: np.ndarray, min_run: float) -> list[list[tuple[float, float]]]:
    """Per scan line, the sorted (x_start, x_end) pieces of the line inside `clip`, each at
    least `min_run` long."""
    x0, _, x1, _ = clip.bounds
    lines = shapely.linestrings([[(x0 - 1.0, y), (x1 + 1.0, y)] for y in ys])
    shapely.prepare(clip)
    cuts = shapely.intersection(lines, clip)
    rows = []
    for cut in cuts:
        row = []
        for part in shapely.get_parts(cut):
            if part.geom_type == "LineString" and part.length >= max(min_run, 1e-9):
                xs = np.asarray(part.coords)[:, 0]
                row.append((float(xs.min()), float(xs.max())))
        row.sort()
        rows.append(row)
    return rows


def zigzag_runs(
    clip: MultiPolygon,
    spacing: float,
    angle_deg: float = 0.0,
    min_run: float = 0.0,
    max_connector: float = math.inf,
    origin: tuple[float, float] = (0.0, 0.0),
    tol: float = 1e-3,
) -> list[np.ndarray]:
    """Zig-zag infill of `clip` as polylines, each (K, 2) mm in the bed frame.

    A run starts at the left end of the lowest unused line piece, goes along it, then takes a
    connector to the nearest unused piece of the next line on the same side, which it runs in
    the opposite direction, and so on while the connector is at most `max_connector` long and
    lies inside `clip` (within `tol`). Rotation is about `origin`.
    """
    if clip.is_empty:
        return []
    rot = affinity.rotate(clip, -angle_deg, origin=origin) if angle_deg else clip
    ys = scanlines(rot, spacing)
    rows = scan_intervals(rot, ys, min_run)
    inside = rot.buffer(tol)
    shapely.prepare(inside)
    used = [[False] * len(r) for r in rows]
    runs: list[np.ndarray] = []
    for i0 in range(len(rows)):
        for j0 in range(len(rows[i0])):
            if used[i0][j0]:
                continue
            used[i0][j0] = True
            a, b = rows[i0][j0]
            pts = [(a, ys[i0]), (b, ys[i0])]
            direction, row = +1, i0
            while row + 1 < len(rows):
                nxt = row + 1
                end_x = pts[-1][0]
                best, best_dx = None, math.inf
                for j, (c, d) in enumerate(rows[nxt]):
                    if used[nxt][j]:
                        continue
                    entry = d if direction > 0 else c
                    dx = abs(entry - end_x)
                    if dx >= best_dx or math.hypot(dx, ys[nxt] - ys[row]) > max_connector:
                        continue
                    conn = shapely.linestrings([(end_x, ys[row]), (entry, ys[nxt])])
                    if inside.covers(conn):
                        best, best_dx = j, dx
                if best is None:
                    break
                used[nxt][best] = True
                c, d = rows[nxt][best]
                if direction > 0:
                    pts += [(d, ys[nxt]), (c, ys[nxt])]
                else:
                    pts += [(c, ys[nxt]), (d, ys[nxt])]
                direction, row = -direction, nxt
            runs.append(np.asarray(pts, dtype=np.float64))
    if angle_deg:
        th = math.radians(angle_deg)
        c, s = math.cos(th), math.sin(th)
        o = np.asarray(origin)
        runs = [(r - o) @ np.array([[c, s], [-s, c]]) + o for r in runs]
    return runs
