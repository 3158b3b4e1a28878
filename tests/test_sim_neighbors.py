"""The grid neighbour search finds exactly the pairs the dense O(P^2) reference finds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diwbench.sim.config import SimConfig
from diwbench.sim.neighbors import dense_candidates, grid_candidates, pairs_within

CFG = SimConfig(pool_size=400, bed_size_mm=3.0, bed_cells=64)


def _random_cloud(seed, n, packing):
    key = jax.random.PRNGKey(seed)
    # A dense clump near a corner (boundary cells) plus scattered particles.
    k1, k2, k3 = jax.random.split(key, 3)
    s = CFG.spacing_mm
    clump = jax.random.uniform(k1, (n // 2, 3), minval=0.0, maxval=packing * s) + jnp.array([0.0, 0.0, 0.05])
    rest = jax.random.uniform(k2, (n - n // 2, 3)) * jnp.array([3.0, 3.0, 1.0])
    x = jnp.concatenate([clump, rest])
    active = jax.random.uniform(k3, (n,)) < 0.85
    return x, active


def test_grid_matches_dense_reference():
    h = CFG.kernel_radius_mm
    for seed in range(3):
        x, active = _random_cloud(seed, CFG.pool_size, packing=8.0)
        cand, overflow = jax.jit(grid_candidates, static_argnums=2)(x, active, CFG)
        assert int(overflow) == 0
        grid = np.asarray(pairs_within(x, cand, active, h))
        dense = np.asarray(dense_candidates(x, active, h))
        assert dense.sum() > 500  # the test has real neighbours to find
        np.testing.assert_array_equal(grid, dense)


def test_overflow_is_reported_not_hidden():
    x, active = _random_cloud(0, CFG.pool_size, packing=1.5)  # 200 particles in a tiny box
    _, overflow = grid_candidates(x, active, CFG)
    assert int(overflow) > 0


def test_inactive_particles_are_never_candidates():
    x, active = _random_cloud(1, CFG.pool_size, packing=8.0)
    cand, _ = grid_candidates(x, active, CFG)
    cand = np.asarray(cand)
    valid = cand[cand < CFG.pool_size]
    assert np.all(np.asarray(active)[valid])
    assert np.all(cand[~np.asarray(active)] == CFG.pool_size)


@pytest.mark.slow
def test_compacted_lists_keep_every_pair_within_the_kernel():
    from diwbench.sim.neighbors import compact_candidates

    h = CFG.kernel_radius_mm
    for seed in range(2):
        x, active = _random_cloud(seed, CFG.pool_size, packing=8.0)
        cand, _ = grid_candidates(x, active, CFG)
        compact, overflow = jax.jit(compact_candidates, static_argnums=2)(x, cand, CFG)
        assert compact.shape == (CFG.pool_size, CFG.max_neighbors) and int(overflow) == 0
        np.testing.assert_array_equal(np.asarray(pairs_within(x, compact, active, h)),
                                      np.asarray(dense_candidates(x, active, h)))
    # too many close neighbours for the list: reported, not hidden
    x, active = _random_cloud(0, CFG.pool_size, packing=1.5)
    cand, _ = grid_candidates(x, active, CFG.replace(neighbors_per_row=64))
    _, overflow = compact_candidates(x, cand, CFG)
    assert int(overflow) > 0


def test_compaction_matches_a_loop_reference_when_lists_overflow():
    """Per particle: the candidates within H (1 + skin), in grid order, the first K of them,
    padded with P; overflow = the largest count beyond K."""
    from diwbench.sim.neighbors import NEIGHBOR_SKIN, compact_candidates

    cfg = CFG.replace(max_neighbors=6)
    x, active = _random_cloud(2, cfg.pool_size, packing=3.0)
    cand, _ = grid_candidates(x, active, cfg)
    compact, overflow = jax.jit(compact_candidates, static_argnums=2)(x, cand, cfg)
    xs, cs, p, k = np.asarray(x), np.asarray(cand), cfg.pool_size, cfg.max_neighbors
    r2 = (cfg.kernel_radius_mm * (1.0 + NEIGHBOR_SKIN)) ** 2
    expected = np.full((p, k), p, cs.dtype)
    most = 0
    for i in range(p):
        kept = [j for j in cs[i] if j < p and j != i and np.sum((xs[i] - xs[j]) ** 2) < r2]
        most = max(most, len(kept))
        expected[i, :min(k, len(kept))] = kept[:k]
    assert most > k  # the lists really overflow
    assert compact.dtype == cand.dtype
    np.testing.assert_array_equal(np.asarray(compact), expected)
    assert int(overflow) == most - k


def test_search_sorted_matches_numpy():
    from diwbench.sim.neighbors import search_sorted

    rng = np.random.default_rng(0)
    keys = np.sort(rng.integers(0, 50, 200)).astype(np.int32)
    queries = rng.integers(-5, 60, (31, 18)).astype(np.int32)
    got = jax.jit(jax.vmap(search_sorted, in_axes=(None, 0)))(keys, queries)
    assert got.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(got), np.searchsorted(keys, queries, side="left"))
