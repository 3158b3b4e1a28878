"""Features thinner than the bead width: where a bead of width w cannot reach. Units mm.

The part of the region a bead of width w can cover is the morphological opening of the
region by a disk of radius w/2 (inward offset by w/2, then outward by w/2, round joins). What
the opening loses is a candidate; it is reported as a thin feature when it reaches at least
`min_depth` (default w/2) beyond the coverable part and has area >= `min_area` (default
0.05 w^2). Every convex corner of interior angle t loses a small fillet reaching
(w/2) (1/sin(t/2) - 1) deep: 0.21 w at 90 degrees (not reported), w/2 at 60 degrees; so spikes
sharper than 60 degrees are reported, as are thin ribs, narrow necks and islands narrower
than w.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPolygon

from diwbench.geometry.offset import offset_region
from diwbench.geometry.orientation import polygons_of


@dataclasses.dataclass(frozen=True)
class ThinFeature:
    """One thin feature. kind: "island" (a whole island narrower than the bead, nothing of it
    would be printed) or "narrow" (part of an island: rib, neck, spike). Lengths mm, area mm^2.

    centroid: (x, y); bbox: (x0, y0, x1, y1); width_mm: about twice the largest inscribed
    circle radius of the lost piece; depth_mm: how far it reaches beyond the printable part;
    island: index of the target island it belongs to."""

    kind: str
    island: int
    centroid: tuple[float, float]
    bbox: tuple[float, float, float, float]
    area_mm2: float
    width_mm: float
    depth_mm: float

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: (list(np.round(v, 4)) if isinstance(v, tuple) else (round(v, 4) if isinstance(v, float) else v)) for k, v in d.items()}


def find_thin_features(
    region: MultiPolygon,
    bead_width_mm: float,
    min_depth_mm: float | None = None,
    min_area_mm2: float | None = None,
    arc_tolerance_mm: float = 0.005,
) -> list[ThinFeature]:
    """Thin features of an oriented region, sorted by decreasing area."""
    w = bead_width_mm
    min_depth = 0.5 * w if min_depth_mm is None else min_depth_mm
    min_area = 0.05 * w * w if min_area_mm2 is None else min_area_mm2
    eroded = offset_region(region, -w / 2.0, "round", 2.0, arc_tolerance_mm)
    opened = offset_region(eroded, w / 2.0, "round", 2.0, arc_tolerance_mm)
    # tolerate the polygonal approximation of the opening's arcs
    lost = region.difference(opened.buffer(2 * arc_tolerance_mm, quad_segs=4)) if not opened.is_empty else region
    out: list[ThinFeature] = []
    islands = list(region.geoms)
    for piece in polygons_of(lost, min_area):
        if opened.is_empty:
            depth = float(np.inf)
        else:
            pts = shapely.points(np.asarray(piece.exterior.coords))
            depth = float(np.max(shapely.distance(pts, opened)))
        if depth < min_depth:
            continue
        rep = piece.representative_point()
        isl = next((k for k, isl in enumerate(islands) if isl.buffer(1e-6).covers(rep)), -1)
        whole = isl >= 0 and not islands[isl].intersects(opened)
        radius = float(shapely.maximum_inscribed_circle(piece, tolerance=0.01 * w).length)
        c = piece.centroid
        out.append(
            ThinFeature(
                kind="island" if whole else "narrow",
                island=isl,
                centroid=(float(c.x), float(c.y)),
                bbox=tuple(float(v) for v in piece.bounds),
                area_mm2=float(piece.area),
                width_mm=2.0 * radius,
                depth_mm=depth if np.isfinite(depth) else float(max(piece.bounds[2] - piece.bounds[0], piece.bounds[3] - piece.bounds[1])),
            )
        )
    out.sort(key=lambda f: -f.area_mm2)
    return out
