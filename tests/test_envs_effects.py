"""diwbench.envs.effects: the physics terms the mismatch tool fits, off by default. With every
effect off the env's step is the nominal one to the bit; each term does what it says; a task
spec's effects table is checked and named in its errors."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diwbench.envs import effects as fx_lib
from diwbench.envs.effects import PARAMS, Effects, check_effects


def test_off_values_are_the_defaults_and_in_range():
    off = Effects.off()
    for k, (v, lo, hi, _) in PARAMS.items():
        assert float(getattr(off, k)) == v and lo <= v <= hi
    assert Effects.from_values({}).to_dict() == {} and check_effects({k: v[0] for k, v in PARAMS.items()}) == {}


@pytest.mark.parametrize("bad, match", [
    ({"flow_gian": 1.2}, r"effects: unknown effect parameter 'flow_gian'"),
    ({"flow_gain": "1.2"}, r"effects.flow_gain must be a finite number"),
    ({"flow_gain": float("nan")}, r"effects.flow_gain must be a finite number"),
    ({"pressure_lag_s": -1.0}, r"effects.pressure_lag_s must be in \[0.0, 30.0\] s"),
    ({"backlash_mm": True}, r"effects.backlash_mm must be a finite number"),
    ([1, 2], r"effects must be a table of effect parameters"),
])
def test_bad_effects_are_named(bad, match):
    with pytest.raises(ValueError, match=match):
        check_effects(bad)


def test_a_task_override_of_effects_is_checked_before_anything_is_built():
    import diwbench

    with pytest.raises(ValueError, match="effects: unknown effect parameter 'gain'"):
        diwbench.make("Outline-Tiny-v0", effects={"gain": 1.2})


def test_pressure_lag_is_the_step_average_of_the_build_up():
    fx = Effects.from_values({"pressure_lag_s": 0.8, "flow_gain": 1.1})
    for t0, dt in ((0.0, 0.79), (0.5, 0.26), (3.0, 0.26)):
        gain, extra = fx_lib.flow_terms(fx, jnp.float32(t0), jnp.float32(10.0), jnp.float32(dt), False)
        ts = np.linspace(t0, t0 + dt, 20001)
        want = 1.1 * np.mean(1.0 - np.exp(-ts / 0.8))
        assert float(gain) == pytest.approx(want, rel=1e-4) and float(extra) == 0.0
    off, _ = fx_lib.flow_terms(Effects.off(), jnp.float32(0.0), jnp.float32(0.0), jnp.float32(0.79), True)
    assert float(off) == 1.0


def test_ooze_is_laid_only_by_the_step_that_stops_and_drift_follows_the_clock():
    fx = Effects.from_values({"ooze_mm3": 0.05, "flow_drift_per_s": -0.02})
    g_stop, e_stop = fx_lib.flow_terms(fx, jnp.float32(2.0), jnp.float32(10.0), jnp.float32(0.5), True)
    g_run, e_run = fx_lib.flow_terms(fx, jnp.float32(2.0), jnp.float32(10.0), jnp.float32(0.5), False)
    assert float(e_stop) * 0.5 == pytest.approx(0.05) and float(e_run) == 0.0
    assert float(g_run) == pytest.approx(1.0 - 0.02 * 10.25)
    g_late, _ = fx_lib.flow_terms(fx, jnp.float32(2.0), jnp.float32(100.0), jnp.float32(0.5), False)
    assert float(g_late) == 0.0  # a drift never makes the flow negative


def test_backlash_is_a_play_operator_per_axis():
    fx = Effects.from_values({"backlash_mm": 0.1})
    pos = jnp.array([0.0, 0.0])
    path = []
    for cmd in ([0.3, 0.0], [0.6, 0.0], [0.3, 0.0], [0.0, 0.2]):  # +x, +x, reversal in x, then +y
        pos = fx_lib.backlash(fx, pos, jnp.array(cmd))
        path.append(np.asarray(pos))
    np.testing.assert_allclose(path, [[0.25, 0.0], [0.55, 0.0], [0.35, 0.0], [0.05, 0.15]], atol=1e-6)
    np.testing.assert_array_equal(fx_lib.backlash(Effects.off(), jnp.array([0.3, 0.1]), jnp.array([0.5, 0.2])),
                                  jnp.array([0.5, 0.2]))


def test_bed_gap_camera_and_evaporation_terms():
    fx = Effects.from_values({"bed_height_mm": 0.05, "bed_tilt_x": 0.01, "camera_gain": 0.8, "camera_bias": 0.1,
                              "camera_offset_x_mm": 0.2, "evaporation_per_s": 0.1})
    z = fx_lib.nozzle_z(fx, jnp.array([[3.0, 3.0], [5.0, 3.0]]), 0.254, 6.0)
    np.testing.assert_allclose(z, [0.204, 0.184], atol=1e-6)
    assert float(fx_lib.nozzle_z(Effects.from_values({"bed_height_mm": 0.5}), jnp.array([3.0, 3.0]), 0.254, 6.0)) \
        == pytest.approx(fx_lib.MIN_GAP_MM)
    keep = np.ones((4, 4), bool)
    keep[1:3, 1:3] = False
    ch = jnp.array(np.r_[0.0, 0.5, 1.0, 1.0] * np.ones((4, 1)), jnp.float32)
    out = np.asarray(fx_lib.camera_response(fx, ch, keep))
    assert out[0, 0] == pytest.approx(0.1) and out[0, 1] == pytest.approx(0.5) and out[0, 3] == pytest.approx(0.9)
    assert out[1, 1] == 0.5 and out[1, 2] == 1.0  # under the mask: as it was
    np.testing.assert_allclose(fx_lib.camera_centre(fx, jnp.array([1.0, 2.0])), [1.2, 2.0])
    h = fx_lib.evaporate(fx, jnp.ones((2, 2)), 2.0)
    np.testing.assert_allclose(h, math.exp(-0.2), rtol=1e-6)


@pytest.fixture(scope="module")
def tiny():
    import diwbench

    return diwbench.make("Outline-Tiny-Noisy-v0")


def _run(env, step, n=12):
    def go(key):
        st = env.reset_to(key, 0)

        def body(st, a):
            st = step(st, a)
            return st, (st.obs["pixels/view"], st.reward, st.metrics, st.pipeline_state.sim)

        acts = jnp.stack([jnp.array([0.1, 0.3]), jnp.array([-0.2, -0.5])] * (n // 2))
        return jax.lax.scan(body, st, acts)[1]

    return jax.tree_util.tree_leaves(jax.jit(go)(jax.random.PRNGKey(3)))


@pytest.mark.slow
def test_every_effect_off_is_the_nominal_step_to_the_bit(tiny):
    """The env without effects and with every effect at its off value step identically (flow
    noise on), and so do a replay at a given flow and one under traced effects all off
    (`step_with_effects`, as the mismatch tool replays): the same views, rewards, metrics and
    simulator states, bit for bit."""
    import diwbench

    explicit = diwbench.make("Outline-Tiny-Noisy-v0", effects={k: v[0] for k, v in PARAMS.items()})
    assert explicit.effects is None
    ref = _run(tiny, tiny.step)
    got = _run(explicit, explicit.step)
    replay = _run(tiny, lambda st, a: tiny.step_with_flow(st, a, 1.1))
    traced = _run(tiny, lambda st, a: tiny.step_with_effects(st, a, Effects.off(), 1.1))
    for want, leaves in ((ref, got), (replay, traced)):
        assert len(leaves) == len(want)
        for a, b in zip(want, leaves):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow
def test_effects_on_change_the_print_as_they_say():
    """A flow gain lays that much more ink; a bias brightens the empty bed of the view but leaves
    the deposit (and the reward) as they were; a raised bed brings the nozzle closer."""
    import diwbench

    a = jnp.array([0.0, 0.0])
    out = {}
    for name, fx in (("nominal", None), ("gain", {"flow_gain": 1.25}), ("bias", {"camera_bias": 0.2}),
                     ("bed", {"bed_height_mm": 0.05})):
        env = diwbench.make("Outline-Tiny-v0", effects=fx)
        st = jax.jit(env.reset_to)(jax.random.PRNGKey(0), 0)
        step = jax.jit(env.step)
        for _ in range(6):
            st = step(st, a)
        out[name] = (env.sim.volumes(st.pipeline_state.sim)["emitted_volume_mm3"], st.obs["pixels/view"][..., 0],
                     st.reward, st.pipeline_state.sim.nozzle_pos)
    assert float(out["gain"][0]) == pytest.approx(1.25 * float(out["nominal"][0]), rel=0.02)
    view_n, view_b = np.asarray(out["nominal"][1]), np.asarray(out["bias"][1])
    assert view_b[0, 0] == pytest.approx(0.2) and view_n[0, 0] == 0.0 and view_b[40, 40] == 0.0  # mask untouched
    assert float(out["bias"][2]) == float(out["nominal"][2]) and float(out["bias"][0]) == float(out["nominal"][0])
    assert float(out["bed"][3][2]) == pytest.approx(0.254 - 0.05, abs=1e-6)


@pytest.mark.slow
def test_observe_of_a_given_deposit_leaves_the_camera_effects_out():
    """`PrintEnv.observe` (a printer's camera builds its policy's input with it, from a frame that
    has its camera's errors already) is the nominal env's view of the deposit; the env's own step
    views it through the camera effects (offset, gain, bias)."""
    import diwbench
    from diwbench.envs.observation import PIXELS_KEY

    camera = {"camera_gain": 0.7, "camera_bias": 0.05, "camera_offset_x_mm": 0.3}
    env, nominal = diwbench.make("Outline-Tiny-v0", effects=camera), diwbench.make("Outline-Tiny-v0")
    st = jax.jit(env.reset_to)(jax.random.PRNGKey(0), 0)
    step = jax.jit(env.step)
    for _ in range(6):
        st = step(st, jnp.array([0.0, 0.0]))
    ps = st.pipeline_state
    args = (env.sim.deposit(ps.sim), ps.slice_index, ps.s, ps.sim.nozzle_pos[:2], ps.recent_actions)
    seen, want = jax.jit(env.observe)(*args), jax.jit(nominal.observe)(*args)
    for k in want:
        np.testing.assert_array_equal(np.asarray(seen[k]), np.asarray(want[k]))
    stepped = np.asarray(st.obs[PIXELS_KEY])[..., 0]
    assert stepped[0, 0] == pytest.approx(0.05) and np.asarray(seen[PIXELS_KEY])[0, 0, 0] == 0.0
    assert np.abs(stepped - np.asarray(seen[PIXELS_KEY])[..., 0]).max() > 0.1
