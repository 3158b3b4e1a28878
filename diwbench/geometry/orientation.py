"""Ring orientation (paper appendix): outer boundaries counter-clockwise, holes clockwise.

With that rule the material is always on the left of the direction of travel along any
boundary or outline ring, so controllers can use one convention ("inside is left").
Also: helpers to reduce any shapely geometry to a clean MultiPolygon.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient


def signed_area(ring_xy: np.ndarray) -> float:
    """Shoelace signed area (mm^2) of a ring given as (N, 2) vertices (closing vertex optional);
    positive for counter-clockwise."""
    xy = np.asarray(ring_xy, dtype=np.float64)
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def is_ccw(ring_xy: np.ndarray) -> bool:
    """True if the ring runs counter-clockwise (positive signed area)."""
    return signed_area(ring_xy) > 0.0


def polygons_of(geom: BaseGeometry | None, min_area: float = 0.0) -> list[Polygon]:
    """The non-empty polygon parts of any geometry (collections, multi-parts), area > min_area."""
    if geom is None or geom.is_empty:
        return []
    parts = shapely.get_parts(geom)
    out: list[Polygon] = []
    for part in parts:
        if isinstance(part, Polygon):
            if not part.is_empty and part.area > min_area:
                out.append(part)
        elif part.geom_type in ("MultiPolygon", "GeometryCollection"):
            out.extend(polygons_of(part, min_area))
    return out


def as_multipolygon(geom: BaseGeometry | None, min_area: float = 0.0) -> MultiPolygon:
    """Make `geom` valid and return its polygon parts (area > min_area) as a MultiPolygon."""
    if geom is None or geom.is_empty:
        return MultiPolygon()
    if not geom.is_valid:
        geom = shapely.make_valid(geom)
    return MultiPolygon(polygons_of(geom, min_area))


def orient_region(geom: BaseGeometry | None, min_area: float = 0.0) -> MultiPolygon:
    """A valid MultiPolygon with every exterior counter-clockwise and every hole clockwise.

    Islands are ordered by (min y, min x) of their bounding boxes so the result is
    deterministic."""
    polys = [orient(p, sign=1.0) for p in as_multipolygon(geom, min_area).geoms]
    polys.sort(key=lambda p: (round(p.bounds[1], 9), round(p.bounds[0], 9)))
    return MultiPolygon(polys)


def check_orientation(region: MultiPolygon) -> bool:
    """True if every exterior is CCW and every interior CW."""
    for poly in region.geoms:
        if not is_ccw(np.asarray(poly.exterior.coords)):
            return False
        if any(is_ccw(np.asarray(r.coords)) for r in poly.interiors):
            return False
    return True
