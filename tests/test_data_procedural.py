"""The embedded procedural generator: every family builds, deterministic by seed, the plain
square, difficulty relative to the bead width, spec parsing errors."""

import pytest

from diwbench.data import (
    SHAPES,
    build_slice,
    make_shape,
    parse_shape_spec,
    procedural_dataset,
    procedural_spec,
    procedural_specs,
)
from diwbench.geometry import ParameterError, check_orientation

FAMILIES = {"square", "rounded-rect", "plate-holes", "plate-square-holes", "l-bracket", "t-bracket", "gear", "star", "slot", "ribs", "concave"}


def test_families_present():
    assert FAMILIES <= set(SHAPES)


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_every_family_builds_nominal_and_seeded(name):
    for seed in (None, 1, 2):
        sl = build_slice(procedural_spec(name, seed=seed))
        assert check_orientation(sl.region)
        assert sl.target_image.any() and len(sl.path) > 0
        x0, y0, x1, y1 = sl.region.bounds
        assert 0 <= x0 < x1 <= 18 and 0 <= y0 < y1 <= 18
        assert ((x0 + x1) / 2, (y0 + y1) / 2) == pytest.approx((9.0, 9.0), abs=1e-6)


def test_deterministic_by_seed():
    for name in SHAPES:
        a, b = make_shape(name, seed=7), make_shape(name, seed=7)
        assert a.equals_exact(b, 0.0), name
        assert make_shape(name).equals_exact(make_shape(name), 0.0)
    assert not make_shape("gear", seed=1).equals_exact(make_shape("gear", seed=2), 1e-9)
    s1 = procedural_specs(24, seed=3)
    s2 = procedural_specs(24, seed=3)
    assert s1 == s2 and s1 != procedural_specs(24, seed=4)
    assert procedural_dataset(24, 3).name == procedural_dataset(24, 3).name


def test_plain_square():
    sq = make_shape("square")
    assert sq.area == pytest.approx(100.0) and sq.bounds == pytest.approx((-5, -5, 5, 5))
    assert make_shape("square:8").area == pytest.approx(64.0)
    sl = build_slice(procedural_spec("square"))
    assert sl.region.bounds == pytest.approx((4.0, 4.0, 14.0, 14.0))
    assert (sl.islands, sl.holes, sl.thin_features) == (1, 0, [])


def test_arguments_count():
    assert len(make_shape("plate-holes:4").geoms[0].interiors) == 4
    assert len(make_shape("slot:3").geoms[0].interiors) == 3
    gear = make_shape("gear:10").geoms[0]
    assert len(gear.interiors) == 1  # the bore


def test_difficulty_spans_easy_to_hard_relative_to_bead():
    for name in ("ribs", "plate-holes", "star"):
        easy = build_slice(procedural_spec(name, difficulty=0.0))
        hard = build_slice(procedural_spec(name, difficulty=1.0))
        assert easy.thin_features == [], name
        assert len(hard.thin_features) > 0, name
    # over a dataset, some shapes have thin features and most do not
    specs = procedural_specs(36, seed=0)
    with_thin = sum(bool(build_slice(s).thin_features) for s in specs)
    assert 0 < with_thin < len(specs)


def test_bad_shape_specs():
    with pytest.raises(ParameterError, match="unknown shape name 'blob'"):
        parse_shape_spec("blob")
    with pytest.raises(ParameterError, match="not a number"):
        parse_shape_spec("gear:x")
    with pytest.raises(ParameterError, match="integer"):
        parse_shape_spec("gear:2.5")
    with pytest.raises(ParameterError, match=r"\[3, 60\]"):
        parse_shape_spec("gear:1")
    with pytest.raises(ParameterError, match="difficulty"):
        make_shape("gear", difficulty=2.0)
    assert parse_shape_spec("Plate-Holes:3") == ("plate-holes", 3.0)
