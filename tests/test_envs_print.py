"""The Brax environments on the CPU-sized task (Outline-Tiny-v0: a 6 mm bed, 3 mm squares).

Compiled functions are shared across the tests of this module (compiling a step takes ~20 s).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diwbench
from diwbench.control import planner as path_planner
from diwbench.envs import route as route_lib
from diwbench.envs.observation import PIXELS_KEY, mask_bounds
from diwbench.envs.print_env import BEAD_POINTS
from diwbench.envs.wrappers import wrap_for_training
from diwbench.evaluation.rollout import print_slices
from tests.route_helpers import polyline_route

TASK = "Outline-Tiny-Noisy-v0"


@functools.lru_cache(maxsize=None)
def env():
    return diwbench.make(TASK)


@functools.lru_cache(maxsize=None)
def jit_fns():
    e = env()
    return jax.jit(e.reset_to), jax.jit(e.step)


@functools.lru_cache(maxsize=None)
def baseline_and_max_speed():
    """Slice 0 printed twice in one batch: env 0 by the calibrated baseline, env 1 at 2 mm/s.
    Both get the same flow noise (same episode key)."""
    e = env()
    base = path_planner.action_for(path_planner.calibration.speed_for(e))
    fast = path_planner.action_for(2.0)

    def policy(obs, key):
        return jnp.stack([base, fast])

    return print_slices(e, policy, [0, 0], jax.random.PRNGKey(3))


@pytest.mark.slow
def test_baseline_run_of_the_square_gives_a_finite_offset_and_finishes():
    res = baseline_and_max_speed()
    assert res["done"].all()
    off = res["average_offset_mm"][0]
    assert np.isfinite(off) and 0.0 < off < 0.3  # a bead on target: well under one bead width
    assert res["average_offset_mm"][0] == pytest.approx(res["under_mm"][0] + res["over_mm"][0], rel=1e-5)
    # 2.5 mm square, outline 0.3 mm inside: 7.6 mm of path in 0.315 mm steps
    assert res["steps"][0] == int(np.ceil(7.6 / 0.315))


@pytest.mark.slow
def test_mean_speed_is_the_commanded_speed_of_each_print():
    res = baseline_and_max_speed()
    planned = path_planner.calibration.speed_for(env())
    np.testing.assert_allclose(res["mean_speed_mm_s"], [planned, 2.0], rtol=1e-5)


def test_under_deposition_rises_when_speed_is_forced_to_maximum():
    res = baseline_and_max_speed()
    assert res["under_mm"][1] > res["under_mm"][0] + 0.02
    assert res["average_offset_mm"][1] > res["average_offset_mm"][0]


def test_reward_deltas_sum_to_the_final_score():
    res = baseline_and_max_speed()
    # the empty bed scores 0, so the rewards telescope to the final score
    np.testing.assert_allclose(res["return"], res["score"], rtol=1e-4, atol=1e-3)
    assert res["return"][0] > res["return"][1]  # the calibrated bead covers more target


@pytest.mark.slow
def test_observation_turns_a_path_heading_plus_y_horizontal_and_masks_the_centre():
    e = env()
    reset, _ = jit_fns()
    st = reset(jax.random.PRNGKey(0), 0)
    route = route_lib.take(e.routes, 0)
    # the middle of the square's right edge, printed heading +y (the outline runs CCW)
    ends = np.asarray(route.end) - np.asarray(route.start)
    i = int(np.flatnonzero((np.abs(ends[:, 0]) < 1e-6) & (ends[:, 1] > 1.0))[0])
    s_mid = 0.5 * float(route.s0[i] + route.s1[i])
    xy, _ = route_lib.point_at(route, jnp.asarray(s_mid))
    ps = st.pipeline_state
    sim = ps.sim.replace(nozzle_pos=ps.sim.nozzle_pos.at[:2].set(xy))
    # a deposit behind the nozzle only: a bead along the edge up to the nozzle
    cfg = e.sim.config
    ys = np.arange(float(route.start[i][1]), float(xy[1]), 0.05)
    pts = np.stack([np.full_like(ys, float(xy[0])), ys], 1)
    from diwbench.sim import heightfield as hf

    sim = sim.replace(heightfield=hf.splat(sim.heightfield, jnp.asarray(pts), jnp.full(len(ys), 20.0), cfg))
    ps = ps.replace(sim=sim, s=jnp.asarray(s_mid))
    view = np.asarray(jax.jit(lambda p: e._observation(p, route, e.sim.deposit(p.sim), e._target(route)))(ps)[PIXELS_KEY])
    assert view.shape == (84, 84, 3) and view.dtype == np.float32
    lo, hi = mask_bounds(84, 1 / 7)
    assert (view[lo:hi, lo:hi] == 0).all() and view[lo - 1, lo, 2] > 0.5  # only the centre is masked
    path = view[..., 2] > 0.5
    near = np.r_[lo - 8:lo, hi:hi + 8]  # within 0.58 mm of the nozzle, left and right of the mask
    # a horizontal band (0.6 mm wide) through the centre row: on there, off 0.58 mm (14 px)
    # above and below it
    assert path[42, near].all()
    assert not path[42 - 14, near].any() and not path[42 + 14, near].any()
    # the deposit lies behind the nozzle (columns left of the centre), none ahead
    height = view[..., 0]
    assert height[42, lo - 8:lo].min() > 0.5 and height[42, hi:].max() == 0.0


@pytest.mark.slow
def test_same_key_same_result_and_another_key_another_noise_draw():
    reset, step = jit_fns()
    a = path_planner.action_for(1.2, 0.1)

    def run(seed):
        st = reset(jax.random.PRNGKey(seed), 1)
        for _ in range(2):
            st = step(st, a)
        return st

    s1, s2, s3 = run(5), run(5), run(6)
    for x, y in zip(jax.tree_util.tree_leaves(s1), jax.tree_util.tree_leaves(s2)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert float(s1.metrics["flow_factor"]) != float(s3.metrics["flow_factor"])


@functools.lru_cache(maxsize=None)
def wrapped_fns():
    """Brax-style batch (VmapWrapper inside), episodes truncated after 2 steps."""
    wrapped = wrap_for_training(env(), episode_length=2)
    return jax.jit(wrapped.reset), jax.jit(wrapped.step)


@pytest.mark.slow
def test_jit_and_vmap_on_four_envs():
    reset, step = wrapped_fns()
    st = reset(jax.random.split(jax.random.PRNGKey(0), 4))
    st = step(st, jnp.zeros((4, 2)))
    assert st.obs[PIXELS_KEY].shape == (4, 84, 84, 3)
    assert st.reward.shape == (4,) and st.done.shape == (4,)
    assert st.reward.dtype == jnp.float32
    for name in ("average_offset_mm", "under_mm", "over_mm", "height_std_um", "progress"):
        assert st.metrics[name].shape == (4,) and np.isfinite(np.asarray(st.metrics[name])).all()
    assert np.asarray(st.pipeline_state.slice_index).shape == (4,)


@pytest.mark.slow
def test_auto_reset_draws_a_fresh_slice_and_noise_per_episode():
    reset, step = wrapped_fns()
    n = 4
    st = reset(jax.random.split(jax.random.PRNGKey(1), n))
    seen_slices = [np.asarray(st.pipeline_state.slice_index)]
    seen_noise = [np.asarray(st.pipeline_state.noise.hist[..., 0])]
    for _ in range(3):  # episodes end every 2 steps (truncation)
        st = step(st, jnp.zeros((n, 2)))
        st = step(st, jnp.zeros((n, 2)))
        seen_slices.append(np.asarray(st.pipeline_state.slice_index))
        seen_noise.append(np.asarray(st.pipeline_state.noise.hist[..., 0]))
        assert (np.asarray(st.pipeline_state.steps) == 0).all()  # every env restarted
    slices = np.stack(seen_slices)  # (episodes, envs)
    noise = np.stack(seen_noise)
    # Brax's AutoResetWrapper would repeat episode 0's slice and noise in every episode
    assert any(len(set(slices[:, j])) > 1 for j in range(n))
    assert all(len(set(noise[:, j].tolist())) == noise.shape[0] for j in range(n))


def _first_step_with_done(step_fns, truncate_after_one):
    """Four envs, episodes of 2 steps; the envs in `truncate_after_one` start at step 1, so
    they alone are done (and reset) after the first step."""
    reset, step = step_fns
    st = reset(jax.random.split(jax.random.PRNGKey(2), 4))
    st.info["steps"] = st.info["steps"].at[jnp.asarray(truncate_after_one)].set(1)
    return step(st, jnp.zeros((4, 2)))


@pytest.mark.slow
def test_auto_reset_of_a_gathered_group_equals_the_whole_batch_reset():
    group = wrap_for_training(env(), episode_length=2, max_resets=4)
    group_fns = (jax.jit(group.reset), jax.jit(group.step))
    one_fns = wrapped_fns()  # 4 envs: max_resets defaults to max(1, 4 // 16) = 1
    for done_envs in ([0, 2], [1]):
        a = _first_step_with_done(group_fns, done_envs)  # a group of 4 holds them
        b = _first_step_with_done(one_fns, done_envs)  # [0, 2]: more than 1, the whole batch is reset
        expect = np.isin(np.arange(4), done_envs)
        np.testing.assert_array_equal(np.asarray(a.done) > 0.5, expect)
        assert (np.asarray(a.pipeline_state.steps)[expect] == 0).all()  # restarted
        assert (np.asarray(a.pipeline_state.steps)[~expect] == 1).all()  # carried on
        # two compiled programs: their floats may differ in the last bit (fusion order), no more
        for x, y in zip(jax.tree_util.tree_leaves((a.pipeline_state, a.obs)),
                        jax.tree_util.tree_leaves((b.pipeline_state, b.obs))):
            x, y = np.asarray(x), np.asarray(y)
            if np.issubdtype(x.dtype, np.floating):
                np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-6)
            else:
                np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="max_resets must be an int >= 1"):
        wrap_for_training(env(), max_resets=0)


def test_unknown_task_and_bad_overrides_give_clear_errors():
    with pytest.raises(ValueError, match="unknown task id 'Outline-Nosy-v0'.*Outline-Noisy-v0"):
        diwbench.make("Outline-Nosy-v0")
    with pytest.raises(ValueError, match="unknown override 'nosie'"):
        diwbench.make("Outline-Tiny-v0", nosie=1.0)
    with pytest.raises(ValueError, match="noise must be in"):
        diwbench.make("Outline-Tiny-v0", noise=-1.0)
    with pytest.raises(ValueError, match="pool_size"):
        diwbench.make("Outline-Tiny-v0", pool_size=0)
    from diwbench.data import SliceConfig, build_slice, procedural_spec, stack_slices
    from diwbench.envs import OutlineEnv
    from diwbench.sim.config import SimConfig

    coarse = stack_slices([build_slice(procedural_spec("square:3"), SliceConfig(bed_size_mm=6.0, resolution=120))])
    with pytest.raises(ValueError, match="does not match the simulator's sim.bed_size_mm=6.0 at sim.bed_cells=160"):
        OutlineEnv(sim=SimConfig(pool_size=64, bed_size_mm=6.0, bed_cells=160), slices=coarse)
    with pytest.raises(ValueError, match="slice_index must be in"):
        env().reset_to(jax.random.PRNGKey(0), 99)


@pytest.mark.slow
def test_deposit_view_shows_coverage_or_height_and_rejects_other_names():
    from diwbench.sim import heightfield as hf

    coverage_env, height_env = env(), diwbench.make(TASK, deposit_view="height")
    assert (coverage_env.deposit_view, height_env.deposit_view) == ("coverage", "height")
    assert diwbench.make("Infill-Tiny-v0").deposit_view == "height"  # "auto" for infill
    reset, _ = jit_fns()
    ps = reset(jax.random.PRNGKey(0), 0).pipeline_state
    route = route_lib.take(coverage_env.routes, 0)
    cfg = coverage_env.sim.config
    nozzle = np.asarray(ps.sim.nozzle_pos[:2])
    # a low mound 0.5 mm to the nozzle's side (outside the masked centre)
    pts = nozzle[None] + np.array([[0.0, 0.5]])
    sim = ps.sim.replace(heightfield=hf.splat(ps.sim.heightfield, jnp.asarray(pts, jnp.float32), jnp.full(1, 2.0), cfg))
    ps = ps.replace(sim=sim)

    def deposit_channel(e):
        return np.asarray(e._observation(ps, route, e.sim.deposit(ps.sim), e._target(route))[PIXELS_KEY])[..., 0]

    covered, height = deposit_channel(coverage_env), deposit_channel(height_env)
    assert set(np.unique(covered)) <= {0.0, 1.0} and covered.max() == 1.0
    graded = height[(height > 0.0) & (height < 1.0)]
    assert graded.size > 10  # heights between 0 and 0.5 mm show as grey levels
    assert height.max() <= 1.0 and np.all(height[covered == 1.0] > 0.02 / 0.5 - 1e-3)
    with pytest.raises(ValueError, match="deposit_view must be one of"):
        diwbench.make(TASK, deposit_view="heights")


@pytest.mark.slow
def test_observe_action_adds_the_last_k_executed_actions_newest_first():
    from diwbench.envs.observation import STATE_KEY

    one = diwbench.make(TASK, observe_action=True)
    assert one.observation_size == {PIXELS_KEY: (84, 84, 3), STATE_KEY: (2,)} and one.action_history == 1
    assert STATE_KEY not in env().observation_size  # off by default
    assert one.describe()["observe_action"] is True
    assert diwbench.make(TASK, observe_bead=True).observation_size[STATE_KEY] == (BEAD_POINTS,)
    # the actions, then the bead across the path (observe_bead): one env, one compilation
    # (bead_mask_overlap: nothing is printed before the first steps, so no point is masked yet)
    e = diwbench.make(TASK, observe_action=True, action_history=3, observe_bead=True, bead_mask_overlap=True)
    assert e.observation_size[STATE_KEY] == (6 + BEAD_POINTS,) and e.describe()["action_history"] == 3
    assert e.describe()["observe_bead"] is True and e.describe()["bead_mask_overlap"] is True and BEAD_POINTS == 12
    st = jax.jit(e.reset_to)(jax.random.PRNGKey(0), 0)
    start = np.asarray(path_planner.action_for(1.0))  # before the first step: the planned speed, offset 0
    np.testing.assert_allclose(np.asarray(st.obs[STATE_KEY][:6]), np.tile(start, 3), atol=1e-6)
    assert np.all(np.asarray(st.obs[STATE_KEY][6:]) == 0.0)  # no bead yet
    step = jax.jit(e.step)
    for a in ([0.3, 0.5], [-0.2, 1.7], [0.9, -0.1], [0.0, 0.0]):
        st = step(st, jnp.array(a))
    assert st.obs[STATE_KEY].dtype == jnp.float32
    # newest first, each as executed (clipped: offset channel 1); the oldest has left the window
    np.testing.assert_allclose(np.asarray(st.obs[STATE_KEY][:6]), [0.0, 0.0, 0.9, -0.1, -0.2, 1.0], atol=1e-6)
    # the last step (1.1 mm/s, on the path) laid about the planned bead just behind the nozzle
    bead = np.asarray(st.obs[STATE_KEY][6:])
    assert np.isfinite(bead).all() and 0.5 < bead[0] < 1.6, bead
    np.testing.assert_allclose(np.asarray(st.pipeline_state.last_action), [0.0, 0.0], atol=1e-6)
    with pytest.raises(ValueError, match="observe_action must be true or false"):
        diwbench.make(TASK, observe_action="yes")
    with pytest.raises(ValueError, match="needs observe_action=true"):
        diwbench.make(TASK, action_history=3)
    with pytest.raises(ValueError, match="action_history"):
        diwbench.make(TASK, observe_action=True, action_history=0)
    with pytest.raises(ValueError, match="observe_bead must be true or false"):
        diwbench.make(TASK, observe_bead=1)
    with pytest.raises(ValueError, match="bead_mask_overlap .*needs observe_bead=true"):
        diwbench.make(TASK, bead_mask_overlap=True)
    with pytest.raises(ValueError, match="bead_mask_overlap must be true or false"):
        diwbench.make(TASK, observe_bead=True, bead_mask_overlap="yes")


@pytest.mark.slow
def test_bead_mask_overlap_zeroes_the_read_out_where_the_path_returns_beside_its_own_bead():
    """A hairpin (out along x, back 0.6 mm above), the view's coverage channel all covered:
    every profile point reads the full +-0.5 mm band; with the mask, the points on the return
    read 0 (their band holds the outgoing bead) and those on the way out keep the read."""
    import types

    from diwbench.envs.print_env import PrintEnv

    route = polyline_route([[0, 0], [6, 0], [6, 0.6], [0, 0.6]])
    covered = jnp.ones((84, 84), jnp.float32)

    def read(mask, s, xy, heading):
        fake = types.SimpleNamespace(deposit_view="coverage", bead_width_mm=0.6, bead_mask_overlap=mask)
        return np.asarray(PrintEnv._bead_profile(fake, covered, route, jnp.asarray(s), jnp.asarray(xy), heading))

    out_plain, out_masked = read(False, 4.0, [4.0, 0.0], 0.0), read(True, 4.0, [4.0, 0.0], 0.0)
    back_plain, back_masked = read(False, 10.6, [2.0, 0.6], np.pi), read(True, 10.6, [2.0, 0.6], np.pi)
    assert out_plain.shape == (BEAD_POINTS,) and np.all(out_plain > 1.5) and np.all(back_plain > 1.5)
    np.testing.assert_array_equal(out_masked, out_plain)
    assert np.all(back_masked == 0.0)


def test_every_task_is_registered_with_brax():
    import brax.envs

    e = brax.envs.get_environment("diwbench/Outline-Tiny-v0")
    assert type(e).__name__ == "OutlineEnv" and e.action_size == 2
    assert e.observation_size == {PIXELS_KEY: (84, 84, 3)}
    ids = diwbench.task_ids()
    for tid in ("Outline-v0", "Outline-Noisy-v0", "Infill-Noisy-v0", "Outline-Low-v0", "Infill-High-v0"):
        assert tid in ids
