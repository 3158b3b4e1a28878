"""The flow-estimate observer controller (diwbench.control.flow_estimate)."""

import types

import numpy as np
import pytest

from diwbench.control import flow_estimate
from diwbench.control.spec import needed_overrides, parse_policy
from diwbench.envs.bead_profile import profile_distances_mm
from diwbench.envs.print_env import STEP_MM, action_speed, speed_action

H = flow_estimate.HISTORY


def _state(speeds, ratios):
    """(1, 2 H + 12) state: executed actions at `speeds` (mm/s, newest first), then the profile."""
    actions = np.stack([speed_action(np.asarray(speeds, np.float32)), np.zeros(H, np.float32)], -1)
    return np.concatenate([actions.reshape(-1), np.asarray(ratios, np.float32)])[None].astype(np.float32)


def _speed(action) -> float:
    return float(action_speed(np.asarray(action)[0, 0]))


def test_each_profile_point_is_given_the_step_that_laid_it():
    steps = flow_estimate.laying_steps(H)
    assert steps.tolist() == [0, 1, 1, 2, 2, 2, 3, 3, 4, 4, 4, 5]
    d = profile_distances_mm()
    assert np.all(d >= steps * STEP_MM) and np.all(d < (steps + 1) * STEP_MM)  # laid during that move
    assert flow_estimate.laying_steps(2).tolist() == [0, 1, 1] + [1] * 9  # older points: the oldest action
    with pytest.raises(ValueError, match="history must be"):
        flow_estimate.laying_steps(0)


def test_estimate_undoes_the_speeds_that_laid_the_bead():
    """A bead laid at speed v_i with flow factor f reads r_i = f v_planned / v_i: the estimate is f
    whatever the speeds were, and points showing no bead are left out."""
    speeds = np.array([1.0, 1.4, 0.8, 1.2, 1.6, 0.6])
    f, planned = 1.3, 1.1
    ratios = f * planned / speeds[flow_estimate.laying_steps(H)]
    est, seen = flow_estimate.estimated_flow(_state(speeds, ratios), planned)
    assert bool(seen[0]) and float(est[0]) == pytest.approx(f, rel=1e-4)
    ratios[:3] = 0.1  # the newest points show no bead yet: the others still give f
    est, seen = flow_estimate.estimated_flow(_state(speeds, ratios), planned)
    assert bool(seen[0]) and float(est[0]) == pytest.approx(f, rel=1e-4)
    est, seen = flow_estimate.estimated_flow(_state(speeds, np.zeros(12)), planned)
    assert not bool(seen[0])


def test_law_speeds_up_with_the_flow_and_holds_without_a_bead():
    law = flow_estimate.estimate_policy(1.35, 1.0, gain=1.0)
    speeds = np.full(H, 1.2)
    laid = speeds[flow_estimate.laying_steps(H)]

    def speed(f):
        a = np.asarray(law({"state": _state(speeds, f * 1.0 / laid)}))
        assert a.shape == (1, 2) and a[0, 1] == 0.0 and a.dtype == np.float32
        return _speed(a)

    assert speed(1.0) == pytest.approx(1.35, rel=1e-4)
    assert speed(1.2) == pytest.approx(1.35 * 1.2, rel=1e-4)  # more flow: faster, in proportion at gain 1
    assert speed(0.8) == pytest.approx(1.35 * 0.8, rel=1e-4)
    assert speed(3.0) == pytest.approx(2.0, rel=1e-4)  # clipped to the action box
    assert _speed(law({"state": _state(speeds, np.zeros(12))})) == pytest.approx(1.2, rel=1e-4)  # held
    half = flow_estimate.estimate_policy(1.35, 1.0, gain=0.5)
    assert _speed(half({"state": _state(speeds, 1.21 / laid)})) == pytest.approx(1.35 * 1.1, rel=1e-4)
    # fallback "centre" (the masked env's): the centre speed where no point shows a bead
    centred = flow_estimate.estimate_policy(1.35, 1.0, fallback="centre")
    assert _speed(centred({"state": _state(speeds, np.zeros(12))})) == pytest.approx(1.35, rel=1e-4)
    assert _speed(centred({"state": _state(speeds, 1.2 / laid)})) == pytest.approx(1.35 * 1.2, rel=1e-4)


def test_the_record_takes_its_fallback_from_the_envs_mask(monkeypatch):
    from diwbench.control import calibration

    monkeypatch.setattr(calibration, "speed_for", lambda env, path=None: 1.2)
    plain = types.SimpleNamespace(task="outline", planned_speed_mm_s=1.0, **flow_estimate.ENV_OVERRIDES)
    masked = types.SimpleNamespace(task="outline", planned_speed_mm_s=1.0, bead_mask_overlap=True,
                                   **flow_estimate.ENV_OVERRIDES)
    assert flow_estimate.centre_record(plain)["fallback"] == "hold"
    rec = flow_estimate.centre_record(masked)
    assert rec["fallback"] == "centre" and rec["centre_speed_mm_s"] == pytest.approx(1.2)
    law = flow_estimate.from_record(rec)
    assert _speed(law({"state": _state(np.full(H, 0.7), np.zeros(12))})) == pytest.approx(1.2, rel=1e-4)
    old = {k: v for k, v in rec.items() if k != "fallback"}  # a record written before the field: hold
    assert _speed(flow_estimate.from_record(old)({"state": _state(np.full(H, 0.7), np.zeros(12))})) == \
        pytest.approx(0.7, rel=1e-4)
    with pytest.raises(ValueError, match="fallback must be one of"):
        flow_estimate.from_record({**rec, "fallback": "stop"})


def test_bad_input_names_what_is_missing():
    law = flow_estimate.estimate_policy(1.35, 1.0)
    with pytest.raises(ValueError, match="action_history=6"):
        law({"state": np.zeros((1, 14), np.float32)})
    with pytest.raises(ValueError, match="gain must be"):
        flow_estimate.estimate_policy(1.35, 1.0, gain=-1.0)
    with pytest.raises(ValueError, match="centre_speed_mm_s"):
        flow_estimate.estimate_policy(5.0, 1.0)
    with pytest.raises(ValueError, match="near must be"):
        flow_estimate.estimate_policy(1.35, 1.0, near=13)
    with pytest.raises(ValueError, match="outline task"):
        flow_estimate.make_policy(types.SimpleNamespace(task="infill"))
    coverage = types.SimpleNamespace(task="outline", **{**flow_estimate.ENV_OVERRIDES, "deposit_view": "coverage"})
    with pytest.raises(ValueError, match="deposit_view=height"):
        flow_estimate.make_policy(coverage)
    with pytest.raises(ValueError, match="flow-estimate:GAIN"):
        parse_policy("flow-estimate:fast", None)


@pytest.mark.slow
def test_law_by_name_on_the_env_the_tools_make():
    """The tools add the law's env overrides; after a reset (no bead yet) it holds the planned speed."""
    import jax

    import diwbench

    overrides = needed_overrides(["baseline", "flow-estimate"])
    assert overrides == flow_estimate.ENV_OVERRIDES
    env = diwbench.make("Outline-Tiny-Noisy-v0", **overrides)
    fn, info = parse_policy("flow-estimate:0.8", env)
    assert info["policy"] == "flow-estimate" and info["gain"] == 0.8
    state = jax.jit(env.reset_to)(jax.random.PRNGKey(0), 0)
    batch = jax.tree_util.tree_map(lambda x: x[None], state.obs)
    assert _speed(np.asarray(fn(batch, None))) == pytest.approx(env.planned_speed_mm_s, rel=1e-5)


# a residual policy over the law (brax_ppo --action-center flow_estimate) ------------------------


class FakeBeadEnv:
    """A cheap env with the law's observation: "state" holds 6 actions at 1 mm/s and a bead
    profile that says flow factor 1.2 (so the law commands 1.2 x its centre); the env records
    the action it receives in info["received"]."""

    task = "outline"
    planned_speed_mm_s = 1.0
    episode_limit = 4
    n_slices = 2
    backend = "fake"
    observe_action, action_history, observe_bead, deposit_view = True, 6, True, "height"

    @property
    def observation_size(self):
        return {"pixels/view": (16, 16, 3), "state": (2 * H + 12,)}

    @property
    def action_size(self):
        return 2

    def _state(self):
        import jax.numpy as jnp

        return jnp.asarray(_state(np.ones(H), np.full(12, 1.2))[0])

    def reset_to(self, rng, slice_index):
        import jax.numpy as jnp
        from brax.envs.base import State

        obs = {"pixels/view": jnp.full((16, 16, 3), 0.1 * (slice_index + 1), jnp.float32), "state": self._state()}
        return State(pipeline_state=None, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics={"average_offset_mm": jnp.zeros(())},
                     info={"t": jnp.zeros(()), "received": jnp.zeros(2)})

    def reset(self, rng):
        import jax

        return self.reset_to(rng, jax.random.randint(rng, (), 0, self.n_slices))

    def step(self, state, action):
        import jax.numpy as jnp

        t = state.info["t"] + 1
        reward = -jnp.abs(action[0] - 0.1)
        return state.replace(reward=reward, done=(t >= self.episode_limit).astype(jnp.float32),
                             info={**state.info, "t": t, "received": action})


def test_residual_wrapper_adds_the_policy_to_the_laws_action_on_the_same_observation(monkeypatch):
    import jax
    import jax.numpy as jnp

    from diwbench.control import calibration
    from diwbench.envs.wrappers import ResidualActionWrapper

    monkeypatch.setattr(calibration, "speed_for", lambda env, path=None: 1.0)
    env = FakeBeadEnv()
    law = flow_estimate.make_policy(env, centre_factor=1.25)
    wrapped = ResidualActionWrapper(env, law, scale=(0.5, 0.0))
    state = wrapped.reset_to(jax.random.PRNGKey(0), 0)
    out = wrapped.step(state, jnp.array([0.2, 1.0]))
    received = np.asarray(out.info["received"])
    assert float(action_speed(received[0] - 0.1)) == pytest.approx(1.25 * 1.2, rel=1e-4)  # law: 1.2 x 1.25 mm/s
    assert received[1] == 0.0  # the offset channel's scale is 0


@pytest.mark.slow
def test_ppo_run_centred_on_the_law_records_it_and_its_policy_applies_it(tmp_path, monkeypatch):
    import json
    import os

    import jax

    from baselines.brax_ppo import PPOConfig
    from baselines.brax_ppo import train as ppo_train
    from diwbench.control import calibration
    from diwbench.control.checkpoint import center_controller, load_policy

    monkeypatch.setattr(calibration, "speed_for", lambda env, path=None: 1.0)
    with pytest.raises(ValueError, match="--env observe_bead=true"):
        PPOConfig(task="fake", action_center="flow_estimate").validate()
    cfg = PPOConfig(task="fake", num_timesteps=32, num_envs=4, unroll_length=4, batch_size=4, num_minibatches=2,
                    num_updates_per_batch=1, conv_channels=(4,), conv_kernels=(4,), conv_strides=(4,),
                    hidden_sizes=(8,), action_center="flow_estimate", center_speed_factor=1.25,
                    action_scale=(0.0, 1.0), anneal_segments=1, env_overrides=dict(flow_estimate.ENV_OVERRIDES))
    out = str(tmp_path / "run")
    ppo_train.train(cfg, out, env=FakeBeadEnv(), progress=False)
    with open(os.path.join(out, "config.json")) as f:
        law = json.load(f)["action_center_law"]
    assert law["law"] == "flow_estimate" and law["centre_speed_mm_s"] == pytest.approx(1.25)
    policy = load_policy(out)
    assert policy.center_law == law
    env = FakeBeadEnv()
    obs = jax.tree_util.tree_map(lambda x: x[None], env.reset_to(jax.random.PRNGKey(0), 0).obs)
    a = np.asarray(policy.batched(obs, jax.random.PRNGKey(0)))
    assert _speed(a) == pytest.approx(1.25 * 1.2, rel=1e-4)  # the speed channel is the law's (scale 0)
    assert _speed(policy(jax.tree_util.tree_map(lambda x: np.asarray(x[0]), obs))[None]) == pytest.approx(1.5, rel=1e-4)
    with pytest.raises(ValueError, match="unknown law"):
        center_controller({"law": "other"})
