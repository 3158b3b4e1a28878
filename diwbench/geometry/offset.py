"""Polygon offsets with pyclipper (Clipper), the library the paper's slicer used. Units mm.

Coordinates are scaled to integers (`CLIPPER_SCALE` units per mm, i.e. 10 nm) for Clipper.
Join types: "miter" keeps sharp corners, cutting them off where the mitre would reach beyond
`miter_limit` x |delta| from the original vertex; "round" approximates corner arcs within
`arc_tolerance_mm`. An inward offset (delta < 0) of the material only creates joins at concave
corners of the material (e.g. around square holes); its convex corners stay sharp either way.
"""

from __future__ import annotations

import pyclipper
from shapely.geometry import MultiPolygon, Polygon

from diwbench.geometry.orientation import orient_region

CLIPPER_SCALE = 1e5
"""Integer units per mm given to Clipper."""

_JOIN = {"miter": pyclipper.JT_MITER, "round": pyclipper.JT_ROUND, "square": pyclipper.JT_SQUARE}


def _rings(region: MultiPolygon) -> list[list[tuple[float, float]]]:
    rings = []
    for poly in region.geoms:
        rings.append(list(poly.exterior.coords)[:-1])
        rings.extend(list(r.coords)[:-1] for r in poly.interiors)
    return rings


def _tree_to_polygons(node, out: list[Polygon]) -> None:
    for child in node.Childs:
        if child.IsHole:  # pragma: no cover - holes only appear below outers
            _tree_to_polygons(child, out)
            continue
        shell = pyclipper.scale_from_clipper(child.Contour, CLIPPER_SCALE)
        holes = [pyclipper.scale_from_clipper(h.Contour, CLIPPER_SCALE) for h in child.Childs if h.IsHole]
        if len(shell) >= 3:
            out.append(Polygon(shell, [h for h in holes if len(h) >= 3]))
        for hole in child.Childs:  # islands inside holes
            _tree_to_polygons(hole, out)


def offset_region(
    region: MultiPolygon,
    delta_mm: float,
    join: str = "miter",
    miter_limit: float = 2.0,
    arc_tolerance_mm: float = 0.005,
) -> MultiPolygon:
    """Offset `region` (oriented: outers CCW, holes CW) by `delta_mm`: negative shrinks the
    material, positive grows it. Returns an oriented MultiPolygon (possibly empty)."""
    if region.is_empty or delta_mm == 0.0:
        return orient_region(region)
    off = pyclipper.PyclipperOffset(miter_limit, arc_tolerance_mm * CLIPPER_SCALE)
    off.AddPaths(pyclipper.scale_to_clipper(_rings(region), CLIPPER_SCALE), _JOIN[join], pyclipper.ET_CLOSEDPOLYGON)
    tree = off.Execute2(delta_mm * CLIPPER_SCALE)
    polys: list[Polygon] = []
    _tree_to_polygons(tree, polys)
    return orient_region(MultiPolygon(polys) if polys else None, min_area=1e-12)
