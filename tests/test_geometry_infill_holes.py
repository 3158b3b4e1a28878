"""Infill of plates with holes against a direct shapely reference: every scan line at bead-width
spacing that meets the infill (inner-offset) region is printed over each of its pieces, and no
print segment enters a hole."""

import math

import numpy as np
import pytest
import shapely
from shapely import affinity
from shapely.geometry import Point, box

from diwbench.data.procedural import make_shape
from diwbench.geometry import ROLE_INFILL, SEG_PRINT, SEG_TRAVEL, SliceConfig, slice_region

W = 0.6


def _plate_holes():
    return affinity.translate(make_shape("plate-holes:3", bead_width_mm=W), 9.0, 9.0)


def _rect_hole():  # the region of tests/test_geometry_rectangle.py
    return box(4.0, 6.0, 14.0, 12.0).difference(Point(9.0, 9.0).buffer(1.0, quad_segs=128))


@pytest.fixture(scope="module", params=[("plate-holes:3", "miter"), ("plate-holes:3", "round"), ("rect-hole", "miter")])
def sl(request):
    name, join = request.param
    region = _plate_holes() if name == "plate-holes:3" else _rect_hole()
    return slice_region(region, SliceConfig(bead_width_mm=W, join=join), name=name)


def _reference_rows(clip, spacing):
    """{y: [(x0, x1), ...]}: horizontal lines at `spacing`, centred over the clip's height,
    intersected with the clip by shapely (pieces shorter than w/4 are not printed). Lines that
    fall on the clip's extreme y are moved 1e-4 mm inside, as the slicer does."""
    x0, y0, x1, y1 = clip.bounds
    n = int(math.floor((y1 - y0) / spacing + 1e-6)) + 1
    ys = y0 + ((y1 - y0) - (n - 1) * spacing) / 2 + spacing * np.arange(n)
    ys = np.clip(ys, y0 + 1e-4, y1 - 1e-4)
    rows = {}
    for y in ys:
        cut = shapely.intersection(shapely.LineString([(x0 - 1, y), (x1 + 1, y)]), clip)
        parts = [p for p in shapely.get_parts(cut) if p.geom_type == "LineString" and p.length >= W / 4]
        rows[float(y)] = sorted((min(p.coords[0][0], p.coords[-1][0]), max(p.coords[0][0], p.coords[-1][0])) for p in parts)
    return rows


def _infill_prints(path):
    sel = (path.kind == SEG_PRINT) & (path.role == ROLE_INFILL)
    return path.start[sel], path.end[sel]


def test_infill_region_is_target_inset_by_1p5_w(sl):
    clip = sl.plan.infill_region
    ref = sl.region.buffer(-1.5 * W, quad_segs=64, join_style="mitre", mitre_limit=2.0)
    assert clip.symmetric_difference(ref).area < 0.01 * ref.area


def test_infill_length_matches_shapely_scanlines(sl):
    rows = _reference_rows(sl.plan.infill_region, W)
    ref_total = sum(b - a for r in rows.values() for a, b in r)
    assert ref_total > 0
    a, b = _infill_prints(sl.path)
    along = np.abs(b[:, 1] - a[:, 1]) < 1e-9  # line pieces; the rest are zig-zag connectors
    line_total = float(np.linalg.norm(b[along] - a[along], axis=1).sum())
    assert line_total == pytest.approx(ref_total, rel=0.03)
    # every reference piece is printed, as one print segment, on its own scan line
    got = sorted((round(float(s[1]), 6), round(min(s[0], e[0]), 4), round(max(s[0], e[0]), 4)) for s, e in zip(a[along], b[along]))
    want = sorted((round(y, 6), round(x0, 4), round(x1, 4)) for y, r in rows.items() for x0, x1 in r)
    assert got == want
    # connectors only join neighbouring lines and stay inside the infill region
    conn = ~along
    assert np.allclose(np.abs(b[conn, 1] - a[conn, 1]), W, atol=1e-3)
    inside = sl.plan.infill_region.buffer(0.02 * W)
    assert all(inside.covers(shapely.LineString([p, q])) for p, q in zip(a[conn], b[conn]))


def test_no_travel_along_a_printable_scanline_piece(sl):
    rows = _reference_rows(sl.plan.infill_region, W)
    p = sl.path
    trav = p.kind == SEG_TRAVEL
    pieces = shapely.union_all([shapely.LineString([(x0, y), (x1, y)]) for y, r in rows.items() for x0, x1 in r])
    moves = shapely.linestrings(np.stack([p.start[trav], p.end[trav]], axis=1))
    overlap = shapely.length(shapely.intersection(moves, pieces.buffer(1e-6, cap_style="flat")))
    assert float(np.max(overlap, initial=0.0)) < 1e-3


def test_no_print_segment_inside_a_hole(sl):
    holes = [shapely.Polygon(r) for poly in sl.region.geoms for r in poly.interiors]
    assert holes
    p = sl.path
    pr = p.kind == SEG_PRINT
    segs = shapely.linestrings(np.stack([p.start[pr], p.end[pr]], axis=1))
    for hole in holes:
        assert float(shapely.length(shapely.intersection(segs, hole)).max()) < 1e-9
        # printed centrelines keep w/2 (outline) or 1.5 w (infill) from the hole edge
        assert float(shapely.distance(segs, hole).min()) >= W / 2 - 1e-3
