"""Task routes: which segments a task prints, arc-length bookkeeping, and the look-ups."""

import jax.numpy as jnp
import numpy as np
import pytest

from diwbench.data import SliceConfig, build_slice, procedural_spec, stack_slices
from diwbench.envs import route as route_lib
from tests.route_helpers import polyline_route

CFG = SliceConfig(bed_size_mm=18.0, resolution=256)


def _batch(shape):
    return stack_slices([build_slice(procedural_spec(shape), CFG)])


def test_outline_route_of_a_ring_prints_both_rings_with_one_travel_between():
    batch = _batch("ring:2")
    r = route_lib.take(route_lib.build_routes(batch, "outline"), 0)
    valid = np.asarray(r.s1) > np.asarray(r.s0)
    kinds = np.asarray(r.is_print)[valid]
    # outer ring (print), one travel, hole ring (print)
    changes = np.flatnonzero(np.diff(kinds.astype(int)))
    assert kinds[0] and kinds[-1] and len(changes) == 2
    first_run_end = float(r.run_end[0])
    travel = int(np.flatnonzero(~kinds)[0])
    assert first_run_end == pytest.approx(float(r.s0[travel]))
    assert float(r.next_start[0]) == pytest.approx(float(r.s1[travel]))
    # the arc length is the printed length plus the travel
    ln = np.asarray(r.s1 - r.s0)
    assert float(r.total) == pytest.approx(ln.sum(), rel=1e-5)
    assert float(r.printed_length) == pytest.approx(ln[np.asarray(r.is_print)].sum(), rel=1e-5)
    # the outline band target is inside the filled target and about w * l in area
    band = np.asarray(r.target, bool)
    filled = np.asarray(batch.target[0], bool)
    assert (band <= filled).all() and band.sum() < filled.sum()
    px_area = (18.0 / 256) ** 2
    assert band.sum() * px_area == pytest.approx(0.6 * float(batch.outline_length[0]), rel=0.15)


def test_infill_route_keeps_every_print_segment_of_the_slice():
    batch = _batch("square:8")
    out = route_lib.take(route_lib.build_routes(batch, "outline"), 0)
    inf = route_lib.take(route_lib.build_routes(batch, "infill"), 0)
    assert float(inf.printed_length) == pytest.approx(float(batch.printed_length[0]), rel=1e-5)
    assert float(out.printed_length) < float(inf.printed_length)
    assert (np.asarray(inf.target, bool) == np.asarray(batch.target[0], bool)).all()


def test_point_and_heading_lookups_cross_corners():
    batch = _batch("square:6")
    r = route_lib.take(route_lib.build_routes(batch, "outline"), 0)
    seg0 = np.asarray(r.end[0] - r.start[0])
    l0 = float(r.s1[0])
    p, d = route_lib.point_at(r, jnp.asarray(0.5 * l0))
    np.testing.assert_allclose(np.asarray(p), np.asarray(r.start[0]) + 0.5 * seg0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(d), seg0 / np.linalg.norm(seg0), atol=1e-6)
    # at the joint the point is the corner, and the heading is the next segment's
    p, _ = route_lib.point_at(r, jnp.asarray(l0))
    np.testing.assert_allclose(np.asarray(p), np.asarray(r.end[0]), atol=1e-5)
    seg1 = np.asarray(r.end[1] - r.start[1])
    h = float(route_lib.heading_at(r, jnp.asarray(l0)))
    assert h == pytest.approx(np.arctan2(seg1[1], seg1[0]), abs=1e-5)


def test_unknown_task_is_rejected():
    with pytest.raises(ValueError, match="task must be one of"):
        route_lib.build_routes(_batch("square:6"), "spiral")


def test_clearance_to_earlier_print_finds_a_hairpins_return_and_ignores_the_stretch_just_laid():
    # out along x for 5 mm, a 0.6 mm step up, back along y = 0.6
    hairpin = polyline_route([[0, 0], [5, 0], [5, 0.6], [0, 0.6]], [True, True, True])
    c = lambda r, s, m=2.0: float(route_lib.clearance_to_earlier_print(r, jnp.asarray(s), m))
    assert c(hairpin, 4.0) == pytest.approx(2.0, abs=1e-5)  # straight: the point margin_mm back
    assert c(hairpin, 9.6) == pytest.approx(0.6, abs=1e-5)  # on the return at x = 1: the outgoing line
    assert c(hairpin, 1.0) == 1e6  # nothing printed before s - margin
    # travel lays nothing: the same return, reached by a travel move instead of printing the step
    travel = polyline_route([[0, 0], [5, 0], [5, 0.6], [0, 0.6]], [False, True, True])
    assert c(travel, 9.6) == pytest.approx(2.0, abs=1e-5)  # only the return's own stretch, margin_mm back
    ring = polyline_route([[0, 0], [4, 0], [4, 4], [0, 4], [0, 0]], [True] * 4)
    assert c(ring, 4.5) > 1.4  # 0.5 mm past a right-angle corner: the first leg is out of reach
    assert c(ring, 15.5, 2.0) == pytest.approx(0.5, abs=1e-5)  # closing the ring, beside its start


def test_overlapped_profile_points_flag_the_return_of_a_hairpin_only():
    from diwbench.envs.bead_profile import overlapped_points, profile_distances_mm

    hairpin = polyline_route([[0, 0], [6, 0], [6, 0.6], [0, 0.6]], [True, True, True])
    d = profile_distances_mm()
    on_return = np.asarray(overlapped_points(hairpin, jnp.asarray(10.6), bead_width_mm=0.6))  # at x = 2
    outgoing = np.asarray(overlapped_points(hairpin, jnp.asarray(4.0), bead_width_mm=0.6))
    assert on_return.shape == outgoing.shape == d.shape and on_return.dtype == bool
    assert on_return.all() and not outgoing.any()
    wide = polyline_route([[0, 0], [6, 0], [6, 3.0], [0, 3.0]], [True, True, True])  # 3 mm apart: out of reach
    assert not np.asarray(overlapped_points(wide, jnp.asarray(13.0), bead_width_mm=0.6)).any()
