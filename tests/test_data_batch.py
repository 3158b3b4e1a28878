"""SliceBatch: padded fixed-size arrays, overflow error, indexing inside jit / vmap, identity."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diwbench.data import (
    build_slice,
    load_slice_batch,
    procedural_dataset,
    procedural_spec,
    sample_indices,
    stack_slices,
    take_slice,
)
from diwbench.geometry import SEG_PRINT, SEG_TRAVEL, ParameterError, SegmentOverflowError, SliceConfig

CFG = SliceConfig(resolution=128)


@pytest.fixture(scope="module")
def slices():
    return [build_slice(procedural_spec(n), CFG) for n in ("square", "gear", "plate-holes:2")]


def test_stack_shapes_and_padding(slices):
    b = stack_slices(slices, max_segments=512, dataset_id="test/all@x")
    B, S, R = 3, 512, 128
    assert b.seg_start.shape == (B, S, 2) and b.seg_end.shape == (B, S, 2)
    assert b.seg_kind.shape == b.seg_valid.shape == b.seg_role.shape == (B, S)
    assert b.target.shape == b.path_image.shape == (B, R, R) and b.target.dtype == jnp.bool_
    assert b.seg_start.dtype == jnp.float32 and b.seg_kind.dtype == jnp.int32
    assert b.n_slices == 3 and b.max_segments == 512 and b.dataset_id == "test/all@x"
    assert b.names == tuple(s.name for s in slices)
    for i, s in enumerate(slices):
        n = len(s.path)
        assert int(b.n_segments[i]) == n
        assert bool(jnp.all(b.seg_valid[i, :n])) and not bool(jnp.any(b.seg_valid[i, n:]))
        np.testing.assert_allclose(np.asarray(b.seg_start[i, :n]), s.path.start, atol=1e-5)
        np.testing.assert_array_equal(np.asarray(b.seg_kind[i, :n]), s.path.kind)
        # padding: zero-length travel at the last end point
        assert bool(jnp.all(b.seg_kind[i, n:] == SEG_TRAVEL))
        np.testing.assert_allclose(np.asarray(b.seg_start[i, n:]), np.broadcast_to(s.path.end[-1], (512 - n, 2)), atol=1e-5)
        np.testing.assert_allclose(np.asarray(b.seg_end[i, n:]), np.asarray(b.seg_start[i, n:]))
        np.testing.assert_array_equal(np.asarray(b.target[i]), s.target_image)
        assert float(b.outline_length[i]) == pytest.approx(s.outline_length_mm, rel=1e-6)
        assert float(b.printed_length[i]) == pytest.approx(s.path.printed_length, rel=1e-5)
    assert b.pixel_area_mm2 == pytest.approx((18 / 128) ** 2)


def test_default_max_segments_rounds_up(slices):
    b = stack_slices(slices)
    need = max(len(s.path) for s in slices)
    assert b.max_segments >= need and b.max_segments % 64 == 0 and b.max_segments - need < 64


def test_overflow_is_a_clear_error(slices):
    need = max(len(s.path) for s in slices)
    first = next(s for s in slices if len(s.path) > 16)
    pattern = rf"{first.name}: its path has {len(first.path)} segments, more than max_segments = 16 .*at least {need}"
    with pytest.raises(SegmentOverflowError, match=pattern):
        stack_slices(slices, max_segments=16)
    stack_slices(slices, max_segments=need)  # exactly enough is fine
    with pytest.raises(ParameterError, match="at least one slice"):
        stack_slices([])


def test_take_slice_inside_jit_and_vmap(slices):
    b = stack_slices(slices, max_segments=512)

    @jax.jit
    def printed(batch, i):
        one = take_slice(batch, i)
        seg = jnp.linalg.norm(one.seg_end - one.seg_start, axis=-1)
        return jnp.sum(jnp.where(one.seg_valid & (one.seg_kind == SEG_PRINT), seg, 0.0)), one.target.sum()

    for i, s in enumerate(slices):
        length, area_px = printed(b, jnp.int32(i))
        assert float(length) == pytest.approx(s.path.printed_length, rel=1e-5)
        assert int(area_px) == int(s.target_image.sum())
    idx = sample_indices(jax.random.PRNGKey(0), b.n_slices, 8)
    assert idx.shape == (8,) and bool(jnp.all((idx >= 0) & (idx < 3)))
    per_env = jax.jit(jax.vmap(lambda i: take_slice(b, i)))(idx)
    assert per_env.seg_start.shape == (8, 512, 2) and per_env.target.shape == (8, 128, 128)
    np.testing.assert_array_equal(np.asarray(per_env.n_segments), np.asarray(b.n_segments)[np.asarray(idx)])


def test_load_slice_batch_records_split_identity():
    batch, report = load_slice_batch("procedural", "held_out", CFG, n=12, seed=5)
    ds = procedural_dataset(12, 5)
    ident = ds.identity("held_out", CFG)
    assert batch.dataset_id == ident["split_id"] == report.identity["split_id"]
    assert report.identity["slice_config"] == ident["slice_config"]
    assert set(batch.names) == {s.name for s in ds.specs_for("held_out")} - {n for n, _, _ in report.skipped}
    summary = report.summary()
    assert summary["built"] == batch.n_slices and summary["requested"] == len(ds.specs_for("held_out"))
    assert set(summary["stage_seconds"]) >= {"paths", "thin", "raster"}
