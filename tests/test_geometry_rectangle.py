"""A 10 x 6 mm rectangle with a 2 mm round hole: orientation, outline offset, infill spacing
and lengths against analytic values, images and their pixel convention."""

import math

import numpy as np
import pytest
from shapely.geometry import Point, box

from diwbench.geometry import (
    ROLE_INFILL,
    ROLE_OUTLINE,
    SEG_PRINT,
    SEG_TRAVEL,
    SliceConfig,
    check_orientation,
    signed_area,
    slice_region,
)

W = 0.6
X0, Y0, X1, Y1 = 4.0, 6.0, 14.0, 12.0  # 10 x 6 mm
CX, CY, R_HOLE = 9.0, 9.0, 1.0


def _region():
    return box(X0, Y0, X1, Y1).difference(Point(CX, CY).buffer(R_HOLE, quad_segs=128))


@pytest.fixture(scope="module", params=["miter", "round"])
def sl(request):
    return slice_region(_region(), SliceConfig(bead_width_mm=W, join=request.param), name=f"rect-{request.param}")


def _rings(path, role):
    return [p for p in path.polylines(role)]


def test_target_orientation_outer_ccw_hole_cw(sl):
    poly = sl.region.geoms[0]
    assert signed_area(np.asarray(poly.exterior.coords)) > 0
    assert len(poly.interiors) == 1
    assert signed_area(np.asarray(poly.interiors[0].coords)) < 0
    assert check_orientation(sl.region)
    assert (sl.islands, sl.holes) == (1, 1)


def test_outline_rings_orientation_and_lengths(sl):
    rings = _rings(sl.path, ROLE_OUTLINE)
    assert len(rings) == 2
    outer, hole = rings  # outer ring is printed first
    assert np.allclose(outer[0], outer[-1]) and np.allclose(hole[0], hole[-1])
    assert signed_area(outer) > 0, "outer outline must run counter-clockwise"
    assert signed_area(hole) < 0, "hole outline must run clockwise"
    outer_len = np.sum(np.linalg.norm(np.diff(outer, axis=0), axis=1))
    hole_len = np.sum(np.linalg.norm(np.diff(hole, axis=0), axis=1))
    assert outer_len == pytest.approx(2 * ((10 - W) + (6 - W)), rel=0.01)  # 29.6 mm
    assert hole_len == pytest.approx(2 * math.pi * (R_HOLE + W / 2), rel=0.01)  # 8.17 mm
    # every outline vertex sits w/2 from the target's boundary
    from shapely import distance, points

    d = distance(points(np.vstack([outer, hole])), sl.region.boundary)
    assert np.allclose(d, W / 2, atol=1e-3)


def test_material_left_of_print_direction(sl):
    for ring in _rings(sl.path, ROLE_OUTLINE):
        a, b = ring[0], ring[1]
        mid = (a + b) / 2
        t = (b - a) / np.linalg.norm(b - a)
        left = mid + 0.1 * np.array([-t[1], t[0]])
        right = mid - 0.1 * np.array([-t[1], t[0]])
        assert sl.region.contains(Point(left))
        assert sl.region.contains(Point(right))  # still inside: the outline is w/2 in
        far_right = mid - (W / 2 + 0.05) * np.array([-t[1], t[0]])
        assert not sl.region.contains(Point(far_right))


def test_outline_length_and_area(sl):
    assert sl.outline_length_mm == pytest.approx(2 * (10 + 6) + 2 * math.pi * R_HOLE, rel=0.01)
    assert sl.target_area_mm2 == pytest.approx(60 - math.pi * R_HOLE**2, rel=0.01)


def _infill_lines(path):
    sel = (path.role == ROLE_INFILL) & (np.abs(path.start[:, 1] - path.end[:, 1]) < 1e-9)
    return path.start[sel], path.end[sel]


def test_infill_spacing_is_bead_width(sl):
    a, b = _infill_lines(sl.path)
    ys = np.unique(np.round(a[:, 1], 6))
    # infill clip region: the target inset by w/2 (outline) + w (infill inset) = 0.9 mm
    inset = 1.5 * W
    height = (Y1 - Y0) - 2 * inset
    n = int(math.floor(height / W + 1e-6)) + 1
    assert len(ys) == n == 8
    assert np.allclose(np.diff(ys), W, atol=1e-3)
    assert ys[0] >= Y0 + inset - 1e-6 and ys[-1] <= Y1 - inset + 1e-6


def test_infill_length_analytic(sl):
    a, b = _infill_lines(sl.path)
    total = np.sum(np.abs(b[:, 0] - a[:, 0]))
    inset = 1.5 * W
    r = R_HOLE + inset
    expected = 0.0
    for y in np.unique(np.round(a[:, 1], 6)):
        chord = 2 * math.sqrt(max(r * r - (y - CY) ** 2, 0.0))
        expected += (X1 - X0 - 2 * inset) - chord
    assert total == pytest.approx(expected, rel=0.01)


def test_infill_directions_alternate(sl):
    p = sl.path
    for poly in p.polylines(ROLE_INFILL):
        d = np.diff(poly, axis=0)
        horiz = d[np.abs(d[:, 1]) < 1e-9, 0]
        if len(horiz) > 1:
            assert np.all(np.sign(horiz[1:]) == -np.sign(horiz[:-1]))


def test_travel_moves_and_totals(sl):
    p = sl.path
    assert np.all(np.isin(p.kind, [SEG_PRINT, SEG_TRAVEL]))
    assert np.any(p.kind == SEG_TRAVEL)
    # consecutive segments are connected end to start
    assert np.allclose(p.end[:-1], p.start[1:])
    assert p.printed_length == pytest.approx(p.length(role=ROLE_OUTLINE) + p.length(role=ROLE_INFILL))
    wp = p.waypoints()
    assert set(np.round(wp[:, 2], 6)) == {0.254, 1.254}
    assert np.all(wp[wp[:, 3] == 1, 2] == pytest.approx(0.254))


def test_target_image_pixel_convention(sl):
    img = sl.target_image
    R, L = img.shape[0], sl.config.bed_size_mm
    assert img.shape == (512, 512) and img.dtype == bool
    px = L / R
    assert img.sum() * px * px == pytest.approx(sl.target_area_mm2, rel=0.01)

    def at(x, y):
        return img[int(y / px), int(x / px)]  # [iy, ix], centre (i + 0.5) * px

    assert at(13.5, 6.5) and not at(6.5, 13.5)  # row is y: the transpose would fail
    assert not at(CX, CY)  # hole
    assert not at(X0 - 0.1, 9.0) and at(X0 + 0.1, 9.0)
    # exact pixel-centre rule on the boundary column: centre x = (ix + 0.5) px
    ix = int(math.ceil(X0 / px - 0.5))
    assert img[int(9.0 / px), ix] and not img[int(9.0 / px), ix - 1]


def test_path_image_covers_target(sl):
    tgt, pth = sl.target_image, sl.path_image
    assert pth.sum() > 0
    covered = (tgt & pth).sum() / tgt.sum()
    assert covered > 0.9
    outside = (pth & ~tgt).sum() / pth.sum()
    assert outside < 0.01
