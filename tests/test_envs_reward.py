"""Tests of the whole-bed reward (diwbench.envs.reward) and metrics (diwbench.envs.metrics)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diwbench.envs.metrics import average_offset, height_std_um
from diwbench.envs.reward import (
    coverage,
    dense_reward,
    height_std_mm,
    infill_score,
    outline_score,
    pixel_area_mm2,
)

R = 64
L = 18.0
PX = L / R
PA = PX * PX


def square(n, x0=20, y0=16, r=R):
    img = np.zeros((r, r), np.float32)
    img[y0 : y0 + n, x0 : x0 + n] = 1.0
    return img


def test_pixel_area():
    assert pixel_area_mm2(18.0, 512) == pytest.approx((18.0 / 512) ** 2)
    with pytest.raises(ValueError, match="resolution"):
        pixel_area_mm2(18.0, 0)
    with pytest.raises(ValueError, match="bed_size_mm"):
        pixel_area_mm2(0.0, 512)


def test_coverage_is_strictly_above_threshold():
    h = jnp.array([[0.0, 0.05], [0.0500001, 0.3]], jnp.float32)
    c = coverage(h, 0.05)
    assert c.dtype == jnp.float32
    np.testing.assert_array_equal(c, [[0, 0], [1, 1]])


@pytest.mark.parametrize("k", [0, 1, 3, 7])
def test_outline_score_of_shifted_square(k):
    n = 10
    T = square(n)
    C = square(n, x0=20 + k)  # T shifted k pixels along +x
    # Overlap (n - k) * n pixels, excess k * n pixels.
    expected = ((n - k) * n - k * n) * PA
    np.testing.assert_allclose(outline_score(C, T, PA), expected, rtol=1e-6)


def test_infill_score_subtracts_weighted_height_std():
    rng = np.random.default_rng(0)
    T = square(12)
    C = square(12, x0=22)  # 10 x 12 overlap, 2 x 12 excess
    h = (rng.uniform(0.2, 0.4, (R, R)) * C).astype(np.float32)
    on = (C * T) > 0
    std = np.std(h[on].astype(np.float64))
    np.testing.assert_allclose(height_std_mm(h, C, T), std, rtol=1e-5)
    base = (120 - 24) * PA
    np.testing.assert_allclose(infill_score(C, T, h, PA), base - 1.0 * std, rtol=1e-5)
    np.testing.assert_allclose(infill_score(C, T, h, PA, std_weight=50.0), base - 50.0 * std,
                               rtol=1e-5)
    # Heights off C*T do not enter the std.
    h_off = h + 5.0 * (1 - C * T)
    np.testing.assert_allclose(height_std_mm(h_off, C, T), std, rtol=1e-5)


def test_height_std_of_empty_overlap_is_zero():
    T = square(5)
    C = square(5, x0=40)
    h = np.ones((R, R), np.float32)
    assert float(height_std_mm(h, C, T)) == 0.0
    assert float(height_std_um(h, C, T)) == 0.0


def test_dense_rewards_telescope_over_an_episode():
    """An env-style scan: each step deposits a line; rewards sum to final - initial score."""
    rng = np.random.default_rng(1)
    T = jnp.asarray(square(20))
    steps = 12
    deposits = rng.uniform(0.0, 0.3, (steps, R, R)).astype(np.float32)
    deposits *= rng.uniform(size=(steps, R, R)) > 0.8
    h0 = jnp.zeros((R, R), jnp.float32)
    thr = 0.1

    def score(h):
        return infill_score(coverage(h, thr), T, h, PA, std_weight=10.0)

    def step(carry, d):
        h, s = carry
        h = h + d
        s_new = score(h)
        return (h, s_new), dense_reward(s, s_new)

    (h_final, _), rewards = jax.jit(lambda: jax.lax.scan(step, (h0, score(h0)), deposits))()
    assert rewards.shape == (steps,)
    np.testing.assert_allclose(jnp.sum(rewards), score(h_final) - score(h0), rtol=1e-5, atol=1e-5)
    assert np.any(np.abs(np.asarray(rewards)) > 1e-3)


def test_dense_reward_sign():
    T = square(10)
    h0 = np.zeros((R, R), np.float32)
    inside = h0.copy()
    inside[20, 25] = 0.3  # on the target
    outside = h0.copy()
    outside[50, 50] = 0.3  # off the target
    s0 = outline_score(coverage(h0, 0.1), T, PA)
    assert float(dense_reward(s0, outline_score(coverage(inside, 0.1), T, PA))) == pytest.approx(PA)
    s_out = outline_score(coverage(outside, 0.1), T, PA)
    assert float(dense_reward(s0, s_out)) == pytest.approx(-PA)


@pytest.mark.parametrize("k", [1, 2, 5])
def test_average_offset_of_shifted_square(k):
    n = 16
    T = square(n)
    C = square(n, x0=20 + k, y0=16)
    length = 4 * n * PX  # outline length of the square, mm
    out = average_offset(C, T, length, PA)
    assert set(out) == {"average_offset_mm", "under_mm", "over_mm"}
    # k columns of n pixels are missed and k columns are in excess.
    expected = k * n * PA / length
    np.testing.assert_allclose(out["under_mm"], expected, rtol=1e-6)
    np.testing.assert_allclose(out["over_mm"], expected, rtol=1e-6)
    np.testing.assert_allclose(out["average_offset_mm"], 2 * expected, rtol=1e-6)
    # = k * PX / 4 * 2: a shift of k pixels averages k/4 pixel pitches per unit outline, each side.
    np.testing.assert_allclose(out["average_offset_mm"], k * PX / 2, rtol=1e-6)


def test_average_offset_dilated_and_eroded_square():
    n, g = 20, 2
    T = square(n, x0=20, y0=20)
    grown = square(n + 2 * g, x0=20 - g, y0=20 - g)
    shrunk = square(n - 2 * g, x0=20 + g, y0=20 + g)
    length = 4 * n * PX
    over = average_offset(grown, T, length, PA)
    under = average_offset(shrunk, T, length, PA)
    assert float(over["under_mm"]) == 0.0 and float(under["over_mm"]) == 0.0
    np.testing.assert_allclose(over["over_mm"], ((n + 2 * g) ** 2 - n**2) * PA / length, rtol=1e-6)
    np.testing.assert_allclose(under["under_mm"], (n**2 - (n - 2 * g) ** 2) * PA / length,
                               rtol=1e-6)
    exact = average_offset(T, T, length, PA)
    assert float(exact["average_offset_mm"]) == 0.0


def test_height_std_um():
    rng = np.random.default_rng(2)
    T = square(10)
    h = rng.uniform(0.1, 0.2, (R, R)).astype(np.float32)
    C = np.ones((R, R), np.float32)
    np.testing.assert_allclose(height_std_um(h, C, T), 1000 * np.std(h[T > 0]), rtol=1e-4)


def test_jit_vmap_over_envs():
    rng = np.random.default_rng(3)
    hs = rng.uniform(0.0, 0.3, (4, R, R)).astype(np.float32)
    T = jnp.asarray(square(20))

    def all_terms(h):
        C = coverage(h, 0.15)
        return (outline_score(C, T, PA), infill_score(C, T, h, PA),
                average_offset(C, T, 4 * 20 * PX, PA), height_std_um(h, C, T))

    batched = jax.jit(jax.vmap(all_terms))(hs)
    for i in range(4):
        single = all_terms(hs[i])
        jax.tree_util.tree_map(
            lambda b, s: np.testing.assert_allclose(b[i], s, rtol=1e-5), batched, single
        )


def test_bad_arguments_raise():
    T = square(5)
    with pytest.raises(ValueError, match="same shape"):
        outline_score(np.zeros((R, R + 1), np.float32), T, PA)
    with pytest.raises(ValueError, match="pixel_area"):
        outline_score(T, T, 0.0)
    with pytest.raises(ValueError, match="heightmap"):
        infill_score(T, T, np.zeros((R, 3), np.float32), PA)
    with pytest.raises(ValueError, match="outline_length_mm"):
        average_offset(T, T, 0.0, PA)
    with pytest.raises(ValueError, match="2-D"):
        average_offset(T[0], T[0], 1.0, PA)
