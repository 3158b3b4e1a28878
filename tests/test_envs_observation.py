"""Tests of the in-situ view renderer (diwbench.envs.observation) and its brax hook-up."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diwbench.envs.observation import (
    MASK_VALUE,
    PIXELS_KEY,
    STATE_KEY,
    insitu_view,
    mask_bounds,
    pixels_observation,
    view_offsets_mm,
)

L = 18.0  # bed side, mm
R = 512  # bed resolution
PX = L / R  # bed pixel pitch, mm
P = 84  # view pixels
S = 3.5 / P  # view pixel pitch, mm
CENTRE = P / 2 - 0.5  # row/column index of the nozzle (41.5)
LO, HI = 36, 48  # masked square [LO, HI)

# Bed pixel-centre coordinates, (R, R) each, indexed [iy, ix].
YY, XX = np.meshgrid((np.arange(R) + 0.5) * PX, (np.arange(R) + 0.5) * PX, indexing="ij")
ZEROS = np.zeros((R, R), np.float32)
ONES = np.ones((R, R), np.float32)


@functools.partial(jax.jit, static_argnames=("threshold", "scale", "mask_fraction"))
def view(h, t, p, xy, heading, threshold=None, scale=1.0, mask_fraction=1 / 7):
    return insitu_view(h, t, p, xy, heading, bed_size_mm=L, height_threshold_mm=threshold,
                       height_scale_mm=scale, mask_fraction=mask_fraction)


def sample_points(xy, heading):
    """Independent (numpy, float64) bed coordinates of the view pixel centres."""
    c = (np.arange(P) + 0.5 - P / 2) * S
    v, u = np.meshgrid(c, c, indexing="ij")
    x = xy[0] + u * np.cos(heading) - v * np.sin(heading)
    y = xy[1] + u * np.sin(heading) + v * np.cos(heading)
    return x, y


def unmasked():
    keep = np.ones((P, P), bool)
    keep[LO:HI, LO:HI] = False
    return keep


def test_shape_and_dtype():
    out = view(ZEROS, ONES, ZEROS, jnp.array([9.0, 9.0]), jnp.float32(0.3))
    assert out.shape == (P, P, 3)
    assert out.dtype == jnp.float32


def line_image(axis_value, along):
    """A 0.3 mm wide straight line: along='y' -> x = axis_value, along='x' -> y = axis_value."""
    coord = XX if along == "y" else YY
    return (np.abs(coord - axis_value) < 0.15).astype(np.float32)


@pytest.mark.parametrize(
    "along,heading", [("y", np.pi / 2), ("x", 0.0), ("y", -np.pi / 2), ("x", np.pi)]
)
def test_path_along_travel_is_horizontal_through_centre(along, heading):
    path = line_image(9.0, along)
    out = np.asarray(view(ZEROS, ZEROS, path, jnp.array([9.0, 9.0]), jnp.float32(heading)))[..., 2]
    rows = np.arange(P)[:, None]
    band = np.abs(rows - CENTRE) * S <= 0.15 + S  # rows the 0.3 mm line may touch
    cols = np.r_[0:LO, HI:P]
    assert np.all(out[~band[:, 0]][:, cols] == 0.0)  # nothing off the centre band
    assert np.all(out[band[:, 0]][:, cols].max(axis=0) > 0.99)  # spans every column
    centroid = (out[:, cols] * rows).sum(0) / out[:, cols].sum(0)
    np.testing.assert_allclose(centroid, CENTRE, atol=0.05)


def test_path_across_travel_is_vertical():
    # Heading +y, path along bed x: it crosses the direction of travel, so it is a column.
    path = line_image(9.0, "x")
    out = view(ZEROS, ZEROS, path, jnp.array([9.0, 9.0]), jnp.float32(np.pi / 2))
    out = np.asarray(out)[..., 2]
    rows = np.r_[0:LO, HI:P]
    cols = np.arange(P)[None, :]
    centroid = (out[rows] * cols).sum(1) / out[rows].sum(1)
    np.testing.assert_allclose(centroid, CENTRE, atol=0.05)


@pytest.mark.parametrize("heading", [0.0, np.pi / 2, np.pi, -np.pi / 3, 2.3])
@pytest.mark.parametrize("offset,name", [((0.0, 1.0), "left"), ((1.0, 0.0), "ahead")])
def test_marks_left_and_ahead(heading, offset, name):
    xy = np.array([8.7, 9.2])
    ahead = np.array([np.cos(heading), np.sin(heading)])
    left = np.array([-np.sin(heading), np.cos(heading)])
    mark_xy = xy + offset[0] * ahead + offset[1] * left
    mark = (((XX - mark_xy[0]) ** 2 + (YY - mark_xy[1]) ** 2) < 0.2**2).astype(np.float32)
    out = np.asarray(view(ZEROS, mark, ZEROS, jnp.asarray(xy), jnp.float32(heading)))[..., 1]
    rr, cc = np.meshgrid(np.arange(P), np.arange(P), indexing="ij")
    row = (out * rr).sum() / out.sum()
    col = (out * cc).sum() / out.sum()
    # 1 mm = 24 view pixels: left of travel -> larger row, ahead -> larger column.
    np.testing.assert_allclose(
        (row, col), (CENTRE + offset[1] / S, CENTRE + offset[0] / S), atol=0.3
    )


def test_mask_is_exactly_the_central_square():
    assert mask_bounds(84, 1 / 7) == (LO, HI)
    out = np.asarray(view(ONES, ONES, ONES, jnp.array([9.0, 9.0]), jnp.float32(0.7)))
    masked = ~unmasked()
    assert masked.sum() == 12 * 12
    assert np.all(out[masked] == MASK_VALUE)
    assert np.all(out[~masked] == 1.0)
    no_mask = np.asarray(
        view(ONES, ONES, ONES, jnp.array([9.0, 9.0]), jnp.float32(0.7), mask_fraction=0.0)
    )
    assert np.all(no_mask == 1.0)


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.0])
def test_bilinear_sampling_of_linear_ramp_is_exact(heading):
    xy = np.array([9.1, 8.7])
    ramp = (0.03 * XX + 0.05 * YY).astype(np.float32)  # target channel: no scaling
    heights = (0.2 + 0.04 * XX - 0.02 * YY).astype(np.float32)  # mm, in (0, 2) here
    out = np.asarray(view(heights, ramp, ZEROS, jnp.asarray(xy), jnp.float32(heading), scale=2.0))
    x, y = sample_points(xy, heading)
    keep = unmasked()
    np.testing.assert_allclose(out[..., 1][keep], (0.03 * x + 0.05 * y)[keep], atol=2e-5)
    np.testing.assert_allclose(
        out[..., 0][keep], ((0.2 + 0.04 * x - 0.02 * y) / 2.0)[keep], atol=2e-5
    )


def test_out_of_bed_reads_zero():
    xy, heading = np.array([0.5, 0.3]), 0.4
    out = np.asarray(view(ONES, ONES, ONES, jnp.asarray(xy), jnp.float32(heading)))
    x, y = sample_points(xy, heading)
    keep = unmasked()
    outside = ((x < -1e-4) | (y < -1e-4)) & keep
    inside = (x > 1e-4) & (y > 1e-4) & keep
    assert outside.sum() > 1000 and inside.sum() > 1000
    assert np.all(out[outside] == 0.0)
    np.testing.assert_allclose(out[inside], 1.0, atol=1e-6)  # edge pixels clamp, no fade
    far = np.asarray(view(ONES, ONES, ONES, jnp.array([-5.0, 30.0]), jnp.float32(1.0)))
    assert np.all(far == 0.0)
    thr = np.asarray(view(ONES, ONES, ONES, jnp.asarray(xy), jnp.float32(heading), threshold=-1.0))
    assert np.all(thr[outside, 0] == 0.0)


@pytest.mark.parametrize("xy", [(L - 0.4, L - 0.3), (0.4, 0.3)])
def test_edge_half_pixel_clamps_to_border_pixels(xy):
    # Between the outermost pixel centres and the bed edge the sampled ramp is flat.
    xy, heading = np.asarray(xy), 0.3
    ramp = ((XX + 2 * YY) / (3 * L)).astype(np.float32)
    out = np.asarray(view(ZEROS, ramp, ZEROS, jnp.asarray(xy), jnp.float32(heading)))[..., 1]
    x, y = sample_points(xy, heading)
    lo, hi = 1e-4, L - 1e-4
    inside = (x > lo) & (x < hi) & (y > lo) & (y < hi) & unmasked()
    xc, yc = np.clip(x, PX / 2, L - PX / 2), np.clip(y, PX / 2, L - PX / 2)
    assert (inside & ((xc != x) | (yc != y))).sum() > 20  # some samples in the border band
    np.testing.assert_allclose(out[inside], ((xc + 2 * yc) / (3 * L))[inside], atol=2e-5)
    assert np.all(out[(x < -lo) | (x > L + lo) | (y < -lo) | (y > L + lo)] == 0.0)


def test_height_channel_scaled_or_thresholded():
    heights = np.where(XX < 9.0, 0.3, 0.05).astype(np.float32)
    xy = jnp.array([9.0, 9.0])
    scaled = np.asarray(view(heights, ZEROS, ZEROS, xy, jnp.float32(0.0), scale=0.6))[..., 0]
    binary = np.asarray(view(heights, ZEROS, ZEROS, xy, jnp.float32(0.0), threshold=0.1))[..., 0]
    keep = unmasked()
    left_cols, right_cols = keep.copy(), keep.copy()
    left_cols[:, 38:] = False  # view columns < 38 sample x < 9 - 0.1 mm
    right_cols[:, :46] = False
    np.testing.assert_allclose(scaled[left_cols], 0.5, atol=1e-6)
    np.testing.assert_allclose(scaled[right_cols], 0.05 / 0.6, atol=1e-6)
    assert set(np.unique(binary)) <= {0.0, 1.0}
    assert np.all(binary[left_cols] == 1.0) and np.all(binary[right_cols] == 0.0)
    clipped = np.asarray(view(heights, ZEROS, ZEROS, xy, jnp.float32(0.0), scale=0.1))[..., 0]
    assert np.all(clipped[left_cols] == 1.0)
    # A traced, per-env threshold (vmapped) gives the same as the static one.
    per_env = jax.vmap(lambda thr: insitu_view(heights, ZEROS, ZEROS, xy, 0.0, bed_size_mm=L,
                                               height_threshold_mm=thr))(jnp.array([0.1, 0.5]))
    np.testing.assert_array_equal(per_env[0, ..., 0], binary)
    assert np.all(per_env[1, ..., 0] == 0.0)


def test_jit_and_vmap_match_unbatched():
    rng = np.random.default_rng(0)
    h = rng.uniform(0, 1, (4, R, R)).astype(np.float32)
    t = (rng.uniform(size=(4, R, R)) > 0.5).astype(np.float32)
    p = (rng.uniform(size=(4, R, R)) > 0.9).astype(np.float32)
    xy = rng.uniform(1.0, 17.0, (4, 2)).astype(np.float32)
    heading = rng.uniform(-np.pi, np.pi, 4).astype(np.float32)
    kw = dict(bed_size_mm=L, height_scale_mm=0.8)
    batched = jax.jit(jax.vmap(lambda *a: insitu_view(*a, **kw)))(h, t, p, xy, heading)
    assert batched.shape == (4, P, P, 3)
    for i in range(4):
        single = insitu_view(h[i], t[i], p[i], xy[i], heading[i], **kw)  # eager, unbatched
        # float32 sample coordinates (~256 px) round differently fused vs eager: ~1e-4 px,
        # times these white-noise images' unit jumps between neighbours.
        np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(single), atol=2e-4)
    assert not np.allclose(batched[0], batched[1])


def test_batched_views_match_single_views():
    """A batch of 12 envs that share the nozzle, heading and target and differ in their
    deposits: each view shows its own deposit. (XLA's CPU backend with its loop-fusion emitters
    off, which the suite once used, repeated the first 4 views across the batch; tests/conftest.py.)"""
    rng = np.random.default_rng(3)
    h = np.linspace(0.05, 0.6, 12)[:, None, None] * (0.5 + rng.uniform(size=(1, R, R))).astype(np.float32)
    t = jnp.asarray((rng.uniform(size=(R, R)) > 0.5).astype(np.float32))
    xy, heading = jnp.array([9.0, 9.0]), jnp.float32(0.3)
    kw = dict(bed_size_mm=L, height_scale_mm=0.5)
    batched = jax.jit(jax.vmap(lambda hm: insitu_view(hm, t, ZEROS, xy, heading, **kw)))(jnp.asarray(h, jnp.float32))
    for i in range(12):
        single = jax.jit(lambda hm: insitu_view(hm, t, ZEROS, xy, heading, **kw))(jnp.asarray(h[i], jnp.float32))
        np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(single), atol=1e-5, err_msg=f"env {i}")


def test_view_offsets():
    u, v = view_offsets_mm(3.5, 84)
    assert u.shape == v.shape == (84, 84)
    np.testing.assert_allclose(u[0, [0, 83]], [-3.5 / 2 + S / 2, 3.5 / 2 - S / 2], rtol=1e-6)
    np.testing.assert_allclose(v[[0, 83], 0], [-3.5 / 2 + S / 2, 3.5 / 2 - S / 2], rtol=1e-6)


@pytest.mark.parametrize(
    "kwargs,images,match",
    [
        (dict(pixels=0), None, "pixels"),
        (dict(pixels=8.5), None, "pixels"),
        (dict(view_mm=0.0), None, "view_mm"),
        (dict(bed_size_mm=-1.0), None, "bed_size_mm"),
        (dict(mask_fraction=1.5), None, "mask_fraction"),
        (dict(height_scale_mm=0.0), None, "height_scale_mm"),
        (dict(height_threshold_mm=np.zeros(2)), None, "height_threshold_mm"),
        ({}, (ZEROS, np.zeros((R, R + 1), np.float32), ZEROS), "target"),
        ({}, (ZEROS, ZEROS, np.zeros((64, 64), np.float32)), "same shape"),
        ({}, (np.zeros((R,), np.float32), ZEROS, ZEROS), "heightmap"),
    ],
)
def test_bad_static_arguments_raise(kwargs, images, match):
    images = images or (ZEROS, ZEROS, ZEROS)
    kw = dict(bed_size_mm=L) | kwargs
    with pytest.raises(ValueError, match=match):
        insitu_view(*images, jnp.array([9.0, 9.0]), jnp.float32(0.0), **kw)


def test_bad_nozzle_and_state_shapes_raise():
    with pytest.raises(ValueError, match="nozzle_xy"):
        insitu_view(ZEROS, ZEROS, ZEROS, jnp.zeros(3), 0.0, bed_size_mm=L)
    with pytest.raises(ValueError, match="heading_rad"):
        insitu_view(ZEROS, ZEROS, ZEROS, jnp.zeros(2), jnp.zeros(2), bed_size_mm=L)
    with pytest.raises(ValueError, match="state"):
        pixels_observation(ZEROS, ZEROS, ZEROS, jnp.zeros(2), 0.0, bed_size_mm=L,
                           state=jnp.zeros((2, 2)))


def test_pixels_observation_dict():
    obs = pixels_observation(ZEROS, ONES, ZEROS, jnp.array([9.0, 9.0]), 0.0, bed_size_mm=L)
    assert list(obs) == [PIXELS_KEY] and PIXELS_KEY.startswith("pixels/")
    assert obs[PIXELS_KEY].shape == (P, P, 3) and obs[PIXELS_KEY].dtype == jnp.float32
    obs = pixels_observation(ZEROS, ONES, ZEROS, jnp.array([9.0, 9.0]), 0.0, bed_size_mm=L,
                             state=jnp.arange(3.0))
    assert set(obs) == {PIXELS_KEY, STATE_KEY}
    assert obs[STATE_KEY].shape == (3,) and obs[STATE_KEY].dtype == jnp.float32


@pytest.mark.slow
@pytest.mark.parametrize("with_state", [False, True])
def test_brax_vision_ppo_networks_take_the_dict(with_state):
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks_vision

    rng = np.random.default_rng(1)
    batch = 4
    t = (rng.uniform(size=(batch, R, R)) > 0.5).astype(np.float32)
    xy = rng.uniform(2.0, 16.0, (batch, 2)).astype(np.float32)
    heading = rng.uniform(-np.pi, np.pi, batch).astype(np.float32)
    state = rng.normal(size=(batch, 5)).astype(np.float32) if with_state else None

    def one_env(t, xy, heading, state):
        return pixels_observation(t, t, t, xy, heading, state=state, bed_size_mm=L)

    obs = jax.vmap(one_env)(t, xy, heading, state)
    # As brax.training.agents.ppo.train does: per-env shapes, normalizer over non-pixel keys.
    obs_shape = jax.tree_util.tree_map(lambda x: x.shape[1:], obs)
    key = STATE_KEY if with_state else ""
    net = networks_vision.make_ppo_networks_vision(
        observation_size=obs_shape,
        action_size=2,
        policy_hidden_layer_sizes=(8,),
        value_hidden_layer_sizes=(8,),
        cnn_output_channels=(4, 4),
        cnn_kernel_size=(8, 4),
        cnn_stride=(4, 2),
        policy_obs_key=key,
        value_obs_key=key,
    )
    normalizer = running_statistics.init_state(
        {k: specs.Array(s, jnp.dtype("float32")) for k, s in obs_shape.items()
         if not k.startswith("pixels/")}
    )
    normalizer = running_statistics.update(
        normalizer, {k: v for k, v in obs.items() if not k.startswith("pixels/")}
    )
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    policy_params = net.policy_network.init(k1)
    value_params = net.value_network.init(k2)
    logits = net.policy_network.apply(normalizer, policy_params, obs)
    value = net.value_network.apply(normalizer, value_params, obs)
    assert logits.shape == (batch, 4)  # tanh-normal: mean and scale per action
    assert value.shape == (batch,)
    assert np.all(np.isfinite(logits)) and np.all(np.isfinite(value))
    # The pixels do feed the network: a blank view changes the output.
    blank = {**obs, PIXELS_KEY: jnp.zeros_like(obs[PIXELS_KEY])}
    assert not np.allclose(net.policy_network.apply(normalizer, policy_params, blank), logits)
