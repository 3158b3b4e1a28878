"""Unit tests of the simulator's parts: MJX step, gantry, nozzle, heightfield, determinism."""

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from diwbench.sim import gantry
from diwbench.sim import heightfield as hf
from diwbench.sim.config import NozzleGeometry, SimConfig
from diwbench.sim.mjx_step import particle_step
from diwbench.sim.nozzle import fit_nozzle_cad, nozzle_sdf
from diwbench.sim.printing import plan_polyline
from diwbench.sim.scene import build_model
from tests.sim_helpers import SMALL, small_sim

SHARED = Path(os.environ.get("DIWBENCH_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))


@pytest.mark.slow
def test_particle_step_equals_mjx_step():
    m = build_model(SimConfig(pool_size=32, bed_size_mm=4.0, bed_cells=64))
    mx = mjx.put_model(m)
    d = mjx.make_data(mx)
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    d = d.replace(qpos=jax.random.uniform(k1, (m.nq,)), qvel=jax.random.normal(k2, (m.nv,)),
                  mocap_pos=jnp.array([[1.0, 2.0, 0.3]]))
    # the timestep as an array, as the simulator passes each substep's: one program for both
    full, particle = jax.jit(mjx.step), jax.jit(particle_step)
    with_dt = {dt: mx.tree_replace({"opt.timestep": jnp.float32(dt)}) for dt in (m.opt.timestep, 0.037)}
    qpos = []
    for model in with_dt.values():
        a, b = full(model, d), particle(model, d)
        np.testing.assert_allclose(np.asarray(b.qpos), np.asarray(a.qpos), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(np.asarray(b.qvel), np.asarray(a.qvel), rtol=1e-6, atol=1e-7)
        qpos.append(np.asarray(a.qpos))
    assert not np.allclose(qpos[0], qpos[1])  # the timestep reached the step
    # gravity and drag: particles fall at the configured terminal speed
    cfg = SimConfig(pool_size=32, bed_size_mm=4.0, bed_cells=64)
    out = particle(with_dt[m.opt.timestep], d.replace(qvel=jnp.zeros(m.nv)))
    assert float(out.qvel[2]) == pytest.approx(-cfg.terminal_speed_mm_s, rel=0.02)


@pytest.mark.parametrize("v0, feed, v1, d", [(0.0, 1.0, 0.0, 0.315), (1.0, 1.0, 1.0, 0.315), (0.2, 2.0, 0.0, 3.0), (2.0, 0.2, 0.2, 0.315)])
def test_trapezoid_ends_at_target_within_limits(v0, feed, v1, d):
    start = jnp.array([1.0, 1.0, 0.25])
    target = start + jnp.array([d, 0.0, 0.0])
    prof = gantry.plan_move(start, target, v0, feed, v1, 2.0, 1.0)
    ts = np.linspace(0.0, float(prof.duration), 401)
    pos = np.array([np.asarray(gantry.position_at(prof, t)[0]) for t in ts])
    np.testing.assert_allclose(pos[-1], np.asarray(target), atol=1e-5)
    speed = np.diff(pos[:, 0]) / np.diff(ts)
    assert speed.max() <= max(feed, v0) + 1e-3 and speed.min() >= -1e-4
    acc = np.diff(speed) / np.diff(ts)[1:]
    if v0 <= feed:  # the planner's fault otherwise (documented): braking beyond the limit
        assert np.abs(acc).max() <= 1.0 + 0.05
    # closed-form duration: cruise case
    if v0 == feed == v1:
        assert float(prof.duration) == pytest.approx(d / feed, rel=1e-5)


def test_polyline_plan_stops_at_corners_and_end():
    way = np.array([[0, 0, 0.25], [2, 0, 0.25], [2, 2, 0.25]], np.float32)
    targets, exits = plan_polyline(way, 1.0, 1.0)
    assert len(targets) == 14
    assert exits[-1] == 0.0
    assert exits[6] == 0.0  # a right angle: full stop
    assert np.all(exits[1:5] == 1.0)  # straight runs carry the feed
    # braking distance v^2 / 2a honoured before every stop
    assert exits[5] <= np.sqrt(2 * 1.0 * 2 / 7) + 1e-6
    np.testing.assert_allclose(targets[-1], way[-1])


def test_travel_passes_its_waypoints_at_rest_and_waits():
    start = jnp.array([1.0, 1.0, 0.25])
    way = jnp.array([[1.0, 1.0, 1.25], [3.0, 1.0, 1.25], [3.0, 1.0, 0.25]])
    tr = gantry.plan_travel(start, way, 0.5, True, 2.0, 1.0)
    legs = np.asarray(tr.legs.duration)
    # each leg from rest to rest: 1 mm takes 2 s at 1 mm/s^2 (a triangle), 2 mm 2 * sqrt(2) s
    np.testing.assert_allclose(legs, [2.0, 2.0 * np.sqrt(2.0), 2.0], rtol=1e-5)
    assert float(tr.duration) == pytest.approx(legs.sum() + 0.5, rel=1e-6)
    np.testing.assert_allclose(np.asarray(tr.end), np.asarray(way[-1]), atol=1e-6)
    for t, expect in ((0.0, start), (legs[0], way[0]), (legs[:2].sum(), way[1]), (legs.sum() + 0.4, way[2])):
        np.testing.assert_allclose(np.asarray(gantry.travel_position(tr, t)), np.asarray(expect), atol=1e-5)
    # half-way through the second leg: the middle of the 2 mm move, lifted
    mid = gantry.travel_position(tr, legs[0] + 0.5 * legs[1])
    np.testing.assert_allclose(np.asarray(mid), [2.0, 1.0, 1.25], atol=1e-4)
    assert float(gantry.plan_travel(start, way, 0.5, False, 2.0, 1.0).duration) == 0.0


@pytest.mark.slow
def test_move_with_a_travel_ends_at_its_last_point_and_checks_its_substeps():
    sim = small_sim()
    st = sim.init(jax.random.PRNGKey(0), (2.0, 3.0, sim.config.print_height_mm))
    target = jnp.array([2.315, 3.0, sim.config.print_height_mm])
    way = jnp.stack([target + jnp.array([0.0, 0.0, 1.0])] * 3)
    with pytest.raises(ValueError, match="travel_substeps must be in"):
        sim.move(st, target, 1.0, 0.0, 0.0, travel=gantry.plan_travel(target, way, 0.2, True, 2.0, 1.0),
                 travel_substeps=sim.config.substeps)
    move = jax.jit(lambda s, on: sim.move(s, target, 1.0, 1.0, 0.0, travel=gantry.plan_travel(
        target, way, 0.2, on, 2.0, 1.0), travel_substeps=4))  # one compilation, on / off traced
    out, plain = move(st, True), move(st, False)
    np.testing.assert_allclose(np.asarray(out.nozzle_pos), np.asarray(way[-1]), atol=1e-5)
    assert float(out.nozzle_speed) == 0.0
    np.testing.assert_allclose(np.asarray(plain.nozzle_pos), np.asarray(target), atol=1e-6)
    # without the follow-up the move ends at its exit speed: from rest over 0.315 mm at 1 mm/s^2
    assert float(plain.nozzle_speed) == pytest.approx(np.sqrt(2 * 0.315), rel=1e-4)
    # the follow-up adds its time (lift 1 mm from rest to rest: 2 s, then 0.2 s) to the move's
    assert float(out.time) == pytest.approx(float(plain.time) + 2.2, rel=1e-4)


def test_nozzle_sdf_matches_brute_force_distance():
    geom = NozzleGeometry()
    tip = jnp.array([0.0, 0.0, 0.3])
    pts = jax.random.uniform(jax.random.PRNGKey(0), (2000, 3), minval=-1.0, maxval=1.0) + jnp.array([0, 0, 0.5])
    sdf, n = nozzle_sdf(pts, tip, geom)
    # brute force in the (rho, z) plane: distance to the tip face and the side line
    rel = np.asarray(pts - tip)
    rho = np.hypot(rel[:, 0], rel[:, 1])
    z = rel[:, 2]
    r0, k = 0.5 * geom.tip_outer_diameter_mm, geom.taper
    t = np.linspace(0, 3, 6001)
    side = np.stack([r0 + k * t, t], 1)
    face = np.stack([np.linspace(0, r0, 2001), np.zeros(2001)], 1)
    boundary = np.concatenate([side, face])
    dist = np.min(np.hypot(rho[:, None] - boundary[None, :, 0], z[:, None] - boundary[None, :, 1]), axis=1)
    inside = (z >= 0) & (rho <= r0 + k * z)
    expected = np.where(inside, -dist, dist)
    np.testing.assert_allclose(np.asarray(sdf), expected, atol=2e-3)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(n), axis=1), 1.0, atol=1e-5)
    # moving a point out along the normal by its depth puts it on the surface
    moved = pts + (0.01 - sdf)[:, None] * n
    np.testing.assert_allclose(np.asarray(nozzle_sdf(moved, tip, geom)[0]), 0.01, atol=2e-3)


@pytest.mark.skipif(not (SHARED / "nozzle" / "nozzle_cad.obj").exists(), reason="shared nozzle CAD absent")
def test_default_nozzle_shape_fits_the_cad():
    fit = fit_nozzle_cad(str(SHARED / "nozzle" / "nozzle_cad.obj"))
    geom = NozzleGeometry()
    assert fit["inner_over_outer"] == pytest.approx(geom.bore_diameter_mm / geom.tip_outer_diameter_mm, rel=0.01)
    assert fit["taper"] == pytest.approx(geom.taper, rel=0.02)


@pytest.mark.slow
def test_splat_spread_and_plow_conserve_volume():
    cfg = SMALL.replace(material="low")
    h = jnp.zeros((cfg.bed_cells, cfg.bed_cells))
    pts = jnp.array([[3.0, 3.0], [0.01, 0.01], [5.99, 3.0], [3.02, 3.01]])
    h = hf.splat(h, pts, jnp.array([1.0, 1.0, 1.0, 0.0]), cfg)
    assert float(hf.volume(h, cfg)) == pytest.approx(3 * cfg.particle_volume_mm3, rel=1e-5)
    h = hf.splat(h, jnp.full((200, 2), 3.0), jnp.ones(200), cfg)
    v0 = float(hf.volume(h, cfg))
    h2 = jax.jit(lambda h: hf.spread(h, 0.5, cfg))(h)
    assert float(hf.volume(h2, cfg)) == pytest.approx(v0, rel=1e-5)
    assert float(h2.min()) >= 0.0 and float(h2.max()) < float(h.max())
    h3 = hf.plow(h, jnp.array([3.0, 3.0, 0.1]), cfg)
    assert float(hf.volume(h3, cfg)) == pytest.approx(v0, rel=1e-5)
    # under the tip the deposit is cut to one spacing below it (here: to the plate)
    assert float(hf.sample(h3, jnp.array([3.0, 3.0]), cfg.cell_mm)) <= max(0.1 - cfg.spacing_mm, 0.0) + 1e-6
    assert float(hf.sample(h, jnp.array([3.0, 3.0]), cfg.cell_mm)) > 0.5  # it was tall before


@pytest.mark.slow
def test_coarse_spreading_conserves_each_block_and_follows_the_fine_film():
    """The film stepped on the 2x coarser grid: volume kept, no negative cell, and the spread
    mound close to the one stepped on the heightfield's own grid."""
    fine_cfg = SMALL.replace(material="low", spread_coarsening=1, max_spread_iterations=256)
    coarse_cfg = SMALL.replace(material="low", spread_coarsening=2, max_spread_iterations=256)
    a = jax.random.uniform(jax.random.PRNGKey(0), (150,), maxval=2 * np.pi)
    r = 0.5 * jnp.sqrt(jax.random.uniform(jax.random.PRNGKey(1), (150,)))
    h0 = hf.splat(jnp.zeros((SMALL.bed_cells,) * 2), 3.0 + jnp.stack([r * jnp.cos(a), r * jnp.sin(a)], 1),
                  jnp.ones(150), SMALL)
    fine, coarse = h0, h0
    for _ in range(10):
        fine = hf.spread(fine, 0.5, fine_cfg)
        coarse = hf.spread(coarse, 0.5, coarse_cfg)
    assert float(coarse.min()) >= 0.0
    n = SMALL.bed_cells // 2
    assert float(hf.volume(coarse, SMALL)) == pytest.approx(float(hf.volume(h0, SMALL)), rel=1e-5)
    assert float(jnp.abs(h0 - fine).sum()) > 0.2 * float(h0.sum())  # it did spread
    # same spread: the fine and coarse results differ by a small part of what moved, cell by
    # cell and, less still, block by block; same width (second moment) and peak
    assert float(jnp.abs(coarse - fine).sum()) < 0.2 * float(jnp.abs(h0 - fine).sum())
    block = lambda h: h.reshape(n, 2, n, 2).sum((1, 3))  # noqa: E731
    assert float(jnp.abs(block(coarse) - block(fine)).sum()) < 0.06 * float(jnp.abs(h0 - fine).sum())
    xs = (jnp.arange(SMALL.bed_cells) + 0.5) * SMALL.cell_mm - 3.0
    r2 = xs[None, :] ** 2 + xs[:, None] ** 2
    m2 = lambda h: float((h * r2).sum() / h.sum())  # noqa: E731
    assert m2(coarse) - m2(h0) == pytest.approx(m2(fine) - m2(h0), rel=0.1)
    assert float(coarse.max()) == pytest.approx(float(fine.max()), rel=0.05)


@pytest.mark.slow
def test_yield_stress_stops_a_paste_but_not_an_ink():
    h0 = jnp.zeros((SMALL.bed_cells, SMALL.bed_cells))
    # a mound about 0.2 mm high: 150 particles scattered over a 1 mm disc
    a = jax.random.uniform(jax.random.PRNGKey(0), (150,), maxval=2 * np.pi)
    r = 0.5 * jnp.sqrt(jax.random.uniform(jax.random.PRNGKey(1), (150,)))
    pts = 3.0 + jnp.stack([r * jnp.cos(a), r * jnp.sin(a)], 1)
    h0 = hf.splat(h0, pts, jnp.ones(150), SMALL)
    assert 0.1 < float(h0.max()) < 0.6
    moved = {}
    for name in ("low", "high"):
        cfg = SMALL.replace(material=name)
        h = h0
        for _ in range(50):
            h = hf.spread(h, 0.2, cfg)
        moved[name] = float(jnp.abs(h - h0).sum())
    assert moved["high"] == 0.0
    assert moved["low"] > 0.1 * float(h0.sum())


@pytest.mark.slow
def test_same_key_same_result_and_vmap_matches_single():
    sim = small_sim()
    z = sim.config.print_height_mm
    def run(key, flow):
        st = sim.init(key, jnp.array([2.0, 3.0, z]))
        return sim.move(st, jnp.array([2.63, 3.0, z]), 1.0, 0.0, flow)  # one move: one loop to compile
    f = jax.jit(run)
    a = f(jax.random.PRNGKey(3), 0.2)
    b = f(jax.random.PRNGKey(3), 0.2)
    c = f(jax.random.PRNGKey(4), 0.2)
    for la, lb in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(la), np.asarray(lb))
    assert not np.array_equal(np.asarray(a.positions), np.asarray(c.positions))  # the key matters
    keys = jnp.stack([jax.random.PRNGKey(3), jax.random.PRNGKey(4)])
    batch = jax.jit(jax.vmap(run))(keys, jnp.array([0.2, 0.2]))
    np.testing.assert_allclose(np.asarray(batch.heightfield[0]), np.asarray(a.heightfield), atol=1e-5)
    np.testing.assert_allclose(np.asarray(batch.data.qpos[1]).reshape(-1, 3), np.asarray(c.positions), atol=1e-4)
    assert int(batch.emitted[0]) == int(a.emitted)
