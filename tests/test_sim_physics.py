"""Physics invariants of the deposition simulator on CPU-sized scenes."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diwbench.demo import run_demo
from diwbench.sim import heightfield as hf
from diwbench.sim.measure import bead_widths
from diwbench.sim.neighbors import grid_candidates
from diwbench.sim.nozzle import nozzle_sdf
from diwbench.sim.pbf import density
from tests.sim_helpers import SMALL, print_line, small_sim


@pytest.mark.slow
def test_volume_is_conserved_over_a_full_print_of_the_square():
    cfg = SMALL.replace(bed_size_mm=7.0, bed_cells=190)
    result = run_demo(cfg, side_mm=3.0, settle_s=1.0)
    s = result.summary
    assert s["emitted_volume_mm3"] > 1.0  # a real print: about 12 mm of bead
    assert abs(s["deposited_volume_mm3"] - s["emitted_volume_mm3"]) <= 0.01 * s["emitted_volume_mm3"]
    # the deposit read-out (heightfield + splatted particles) carries the same volume
    assert np.sum(result.deposit) * cfg.cell_mm**2 == pytest.approx(s["emitted_volume_mm3"], rel=1e-3)


@pytest.mark.slow
def test_low_viscosity_spreading_conserves_volume():
    sim = small_sim(material="low")
    st = print_line(sim, (1.5, 3.0), (4.5, 3.0), 1.0, 0.12, settle_s=3.0)
    v = {k: float(x) for k, x in sim.volumes(st).items()}
    assert v["deposited_volume_mm3"] == pytest.approx(v["emitted_volume_mm3"], rel=1e-3)
    assert float(jnp.min(st.heightfield)) >= 0.0


def _clearances(sim, st):
    """(min nozzle SDF, min height above plate/deposit) over active particles, both in mm."""
    cfg = sim.config
    x = st.positions
    sdf, _ = nozzle_sdf(x, st.nozzle_pos, cfg.nozzle)
    floor = hf.sample(st.heightfield, x[:, :2], cfg.cell_mm) + cfg.particle_radius_mm
    gap = jnp.minimum(x[:, 2] - floor, x[:, 2] - cfg.particle_radius_mm)
    big = jnp.float32(1e9)
    return jnp.min(jnp.where(st.active, sdf, big)), jnp.min(jnp.where(st.active, gap, big)), jnp.sum(st.active)


@functools.lru_cache(maxsize=None)
def _jit_clearances(sim):
    return jax.jit(functools.partial(_clearances, sim))


def _check_constraints(sim, st, tol=2e-4):
    sdf, gap, n = _jit_clearances(sim)(st)
    if int(n) == 0:
        return 0
    assert float(sdf) >= sim.config.particle_radius_mm - tol, f"particle inside the nozzle: sdf {float(sdf):.4f} mm"
    assert float(gap) >= -tol, f"particle under the plate or deposit by {-float(gap):.4f} mm"
    return int(n)


@pytest.mark.slow
def test_no_particle_inside_nozzle_or_under_surface_after_any_substep():
    sim = small_sim()
    cfg = sim.config
    step = jax.jit(sim.substep)
    st = jax.jit(sim.init)(jax.random.PRNGKey(0), jnp.array([2.0, 3.0, cfg.print_height_mm]))
    # a settled bump taller than the nozzle tip on the way, so the nozzle plows into it
    st = st.replace(heightfield=hf.splat(st.heightfield, jnp.full((40, 2), 3.0), jnp.ones(40), cfg))
    seen = 0
    for k in range(90):
        tip = jnp.array([2.0 + 0.02 * k, 3.0, cfg.print_height_mm - (0.2 if 40 <= k < 60 else 0.0)])
        st = step(st, tip, 0.3, 0.02)
        seen = max(seen, _check_constraints(sim, st))
    assert seen > 30


@pytest.mark.parametrize(
    "tip_z, flow, feed",
    [(None, 2.0, 1.0), (None, 0.12, 0.2), (0.0, 0.5, 0.5)],
    ids=["max-pressure", "min-speed", "nozzle-at-plate"],
)
@pytest.mark.slow
def test_no_nan_or_inf_under_extremes(tip_z, flow, feed):
    sim = small_sim()
    cfg = sim.config
    z = cfg.print_height_mm if tip_z is None else tip_z
    st = jax.jit(sim.init)(jax.random.PRNGKey(1), jnp.array([2.0, 3.0, z]))
    move = sim.jit_move
    for k in range(4):
        st = move(st, jnp.array([2.0 + 0.315 * (k + 1), 3.0, z]), feed, feed, flow)
    for leaf in jax.tree_util.tree_leaves(st):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            assert bool(jnp.all(jnp.isfinite(leaf)))
    assert int(st.emitted) > 0
    _check_constraints(sim, st)
    v = sim.volumes(st)
    assert float(v["deposited_volume_mm3"]) == pytest.approx(float(v["emitted_volume_mm3"]), rel=1e-4)


def _batched_widths(sim, feeds, flows, settle_s):
    """Print one 3 mm line per env (vmap over feed and flow), return each bead's mean width."""
    from tests.sim_helpers import line_table

    tables = [line_table(sim, (1.5, 3.0), (4.5, 3.0), f, q, settle_s) for f, q in zip(feeds, flows)]
    m = max(t.n_moves for t in tables)
    tables = [_pad(t, m) for t in tables]
    batch = jax.tree_util.tree_map(lambda *a: np.stack(a), *tables)
    keys = jax.random.split(jax.random.PRNGKey(0), len(feeds))
    init = jax.jit(jax.vmap(sim.init))(keys, jnp.tile(jnp.array([[1.5, 3.0, sim.config.print_height_mm]]), (len(feeds), 1)))

    def run_all(state, table):
        def body(st, mv):
            return sim.move(st, mv.target, mv.feed, mv.exit_speed, mv.flow, mv.min_duration), None

        return jax.lax.scan(body, state, table)[0]

    states = jax.jit(jax.vmap(run_all))(init, batch)
    deps = np.asarray(jax.vmap(sim.deposit)(states))
    return [float(bead_widths(d, sim.config.cell_mm, (1.5, 3.0), (4.5, 3.0), margin_mm=0.8).mean()) for d in deps], states


def _pad(table, m):
    from diwbench.sim.printing import MoveTable, move_table

    extra = m - table.n_moves
    if extra == 0:
        return table
    return MoveTable.concat(table, move_table(np.repeat(table.target[-1:], extra, 0), 1.0, 0.0, 0.0, 0.0))


@pytest.mark.slow
def test_bead_width_grows_with_pressure_and_shrinks_with_speed():
    sim = small_sim()
    widths, states = _batched_widths(sim, feeds=[1.0, 1.0, 2.0], flows=[0.08, 0.16, 0.16], settle_s=0.0)
    low_flow, high_flow, fast = widths
    assert high_flow > low_flow * 1.15
    assert fast < high_flow * 0.9


@pytest.mark.slow
def test_low_viscosity_bead_is_wider_than_high_after_settling():
    out = {}
    for name in ("low", "high"):
        sim = small_sim(material=name)
        st = print_line(sim, (1.5, 3.0), (4.5, 3.0), 1.0, 0.12, settle_s=10.0)
        dep = np.asarray(sim.deposit(st))
        out[name] = float(bead_widths(dep, sim.config.cell_mm, (1.5, 3.0), (4.5, 3.0), margin_mm=0.8).mean())
    assert out["low"] > 1.15 * out["high"], out


@pytest.mark.slow
def test_pbf_holds_density_of_a_settled_blob():
    """A 10 x 10 x 4 blob of jittered particles settles under gravity in a 1 mm box (the bed's
    walls); the interior stays within 5% of the rest density, on average."""
    from diwbench.sim.config import SimConfig
    from diwbench.sim.simulator import Simulator

    cfg = SimConfig(pool_size=400, bed_size_mm=1.0, bed_cells=16, bake=False, max_spread_iterations=0)
    sim = Simulator(cfg)
    s, r = cfg.spacing_mm, cfg.particle_radius_mm
    g = np.arange(10) * s + r
    blob = np.stack(np.meshgrid(g, g, np.arange(4) * s + r, indexing="ij"), -1).reshape(-1, 3)
    blob += np.random.default_rng(0).uniform(-0.15, 0.15, blob.shape) * s
    st = sim.init_with_particles(jax.random.PRNGKey(0), blob, nozzle_pos=[0.5, 0.5, 2.0])
    for _ in range(4):  # 1.28 s in 64 substeps of 0.02 s
        st = sim.jit_dwell(st, 0.32, 0.0)
    x = st.positions
    cand, _ = grid_candidates(x, st.active, cfg)
    rho = np.asarray(density(x, cand, cfg))[: len(blob)]
    xb = np.asarray(x)[: len(blob)]
    h = cfg.kernel_radius_mm
    interior = np.all((xb[:, :2] > h) & (xb[:, :2] < cfg.bed_size_mm - h), axis=1) & (xb[:, 2] < xb[:, 2].max() - h)
    assert interior.sum() >= 80, "the blob slumped: it should keep its layers"
    err = np.abs(rho[interior] - 1.0).mean()
    assert err < 0.05, f"mean density error of the settled blob's interior: {err:.3f}"
    assert xb[:, 2].max() > 3 * s  # still four layers high, not a collapsed pile


def _dense_pbf_iteration(x, cfg):
    """One Jacobi PBF iteration over all pairs, in float64 NumPy: the reference for the grid
    and candidate-list version (Macklin & Mueller 2013, the constraint one-sided at -cohesion)."""
    from diwbench.sim.pbf import rest_density

    h, rho0 = cfg.kernel_radius_mm, rest_density(cfg)
    d = (x[:, None, :] - x[None, :, :]) / h  # (P, P, 3) in units of H
    q2 = np.sum(d * d, axis=2)
    valid = (q2 < 1.0) & ~np.eye(len(x), dtype=bool)
    poly6 = 315.0 / (64.0 * np.pi) * np.maximum(1.0 - q2, 0.0) ** 3
    rho = (315.0 / (64.0 * np.pi) + np.sum(np.where(valid, poly6, 0.0), axis=1)) / rho0
    c = np.maximum(rho - 1.0, -cfg.cohesion)
    q = np.sqrt(q2 + 1e-12)
    gmag = np.where(valid, 45.0 / np.pi * (1.0 - q) ** 2 / rho0, 0.0)
    grad = (-gmag / q)[..., None] * d  # (P, P, 3): grad_i C_i contribution of pair (i, j)
    lam = -c / (np.sum(np.sum(grad, axis=1) ** 2, axis=1) + np.sum(gmag**2, axis=1) + cfg.relaxation)
    return x + h * np.sum((lam[:, None] + lam[None, :])[..., None] * grad, axis=1)


@pytest.mark.slow
def test_pbf_projection_matches_a_dense_all_pairs_reference():
    """One density iteration from the grid's candidate lists moves every particle of a
    compressed, jittered blob as the all-pairs float64 reference does (each axis on its own, so
    a swapped or mis-gathered component fails), with the plate and the nozzle out of reach."""
    from diwbench.sim.config import SimConfig
    from diwbench.sim.pbf import project_density

    # 24 per row of 3 cells: a blob packed 20% too close overflows the default 16.
    cfg = SimConfig(pool_size=128, bed_size_mm=2.0, bed_cells=16, pbf_iterations=1, neighbors_per_row=24)
    s = cfg.spacing_mm
    g = np.arange(5) * 0.8 * s  # 20% closer than the rest spacing: the constraint pushes apart
    blob = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + [0.7, 0.6, 1.0]
    blob = blob + np.random.default_rng(3).uniform(-0.2, 0.2, blob.shape) * s
    x = np.zeros((cfg.pool_size, 3))
    x[: len(blob)] = blob
    x[len(blob):] = [1.8, 1.8, 1.8]  # the inactive rest of the pool, parked out of reach
    active = np.arange(cfg.pool_size) < len(blob)
    xj = jnp.asarray(x, jnp.float32)
    cand, overflow = grid_candidates(xj, jnp.asarray(active), cfg)
    assert int(overflow) == 0, "the grid's rows should hold the whole blob"
    tip = jnp.asarray([0.2, 1.8, 3.0], jnp.float32)  # nozzle far from the blob
    heightfield = jnp.zeros((cfg.bed_cells, cfg.bed_cells), jnp.float32)
    got = np.asarray(project_density(xj, jnp.asarray(active), cand, tip, heightfield, cfg))[: len(blob)]
    want = _dense_pbf_iteration(blob, cfg)
    moved = np.abs(want - blob).max()
    assert moved > 0.05 * s, "the reference should move a compressed blob"
    np.testing.assert_allclose(got, want, atol=1e-3 * moved, rtol=0)
