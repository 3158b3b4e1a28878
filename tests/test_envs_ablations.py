"""The paper's ablations as configuration, on the CPU-sized task: the view without its bed,
target or path channel (`hide_views`), and the action without its offset (velocity only) or
its speed (displacement only: `--action-scale 0,1`, the speed held at the centre's)."""

from __future__ import annotations

import functools
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diwbench
from diwbench.envs.observation import PIXELS_KEY, VIEWS, hide_channels
from diwbench.envs.print_env import action_speed
from diwbench.envs.wrappers import ResidualActionWrapper, residual_action

TASK = "Outline-Tiny-v0"
ABLATIONS = ([], ["bed"], ["target"], ["path"])


@functools.lru_cache(maxsize=None)
def env(hidden: tuple[str, ...] = ()):
    return diwbench.make(TASK, hide_views=list(hidden))


def _view_near_the_start(e):
    """The observation of slice 0 at its first point, with a bead laid just left of the nozzle
    (so that every channel has something to show), through the env's own `observe`."""
    from diwbench.envs import route as route_lib

    route = route_lib.take(e.routes, 0)
    s = route.first_s
    xy, _ = route_lib.point_at(route, s)
    cells = e.sim.config.bed_cells
    c = (np.arange(cells) + 0.5) * e.sim.config.bed_size_mm / cells
    yy, xx = np.meshgrid(c, c, indexing="ij")
    x0, y0 = np.asarray(xy)
    deposit = np.where((np.abs(yy - y0 - 0.6) < 0.2) & (np.abs(xx - x0) < 1.5), 0.3, 0.0).astype(np.float32)
    obs = e.observe(deposit, 0, s, xy, jnp.zeros((e.action_history, 2)))  # eager: faster than 4 compilations
    return np.asarray(obs[PIXELS_KEY])


def test_each_hidden_view_reads_zero_and_the_others_are_unchanged():
    full = _view_near_the_start(env())
    assert full.shape == (84, 84, 3)
    for c in range(3):
        assert full[..., c].max() > 0.5, f"channel {VIEWS[c]} shows nothing: the test would prove nothing"
    for hidden in ABLATIONS[1:]:
        e = env(tuple(hidden))
        assert e.observation_size == env().observation_size  # zeroed, not removed: one network for all
        assert e.describe()["hide_views"] == hidden
        view = _view_near_the_start(e)
        for c, name in enumerate(VIEWS):
            if name in hidden:
                assert np.all(view[..., c] == 0.0), name
            else:
                np.testing.assert_array_equal(view[..., c], full[..., c], err_msg=name)


def test_hide_channels_is_static_and_batches():
    views = jnp.asarray(np.random.default_rng(0).uniform(0.1, 1.0, (5, 84, 84, 3)), jnp.float32)
    out = jax.jit(jax.vmap(lambda v: hide_channels(v, ("bed", "path"))))(views)
    assert np.all(np.asarray(out)[..., [0, 2]] == 0.0)
    np.testing.assert_array_equal(np.asarray(out)[..., 1], np.asarray(views)[..., 1])
    # several names in any order hide the same channels; the env keeps them in VIEWS order
    assert diwbench.make(TASK, hide_views=["path", "bed"]).hide_views == ("bed", "path")


@pytest.mark.parametrize("bad", ["bed", ["bead"], ["bed", "bed"], [1], {"bed": True}, None])
def test_bad_hide_views_name_the_key_and_the_allowed_views(bad):
    with pytest.raises(ValueError, match=r"hide_views must be a list of view names from \['bed', 'target', 'path'\]"):
        diwbench.make(TASK, hide_views=bad)


def test_hide_views_in_a_task_spec_and_on_the_command_line():
    from diwbench.registry import OBSERVATION_KEYS, _spec_problem, check_spec_value, parse_override

    assert "hide_views" in OBSERVATION_KEYS  # a submission may set it: it changes only what the policy sees
    assert parse_override('hide_views=["target"]') == ("hide_views", ["target"])
    assert check_spec_value("hide_views", ["target", "bed"]) is None
    problem = _spec_problem({"task": "outline", "hide_views": ["nozzle"]})
    assert problem.startswith("hide_views must be a list of view names from ['bed', 'target', 'path']"), problem
    with pytest.raises(ValueError, match="no-bed ablation needs observe_bead=false"):
        diwbench.make(TASK, hide_views=["bed"], observe_bead=True)
    diwbench.make(TASK, hide_views=["path"], observe_bead=True)  # the read-out follows the plan, not the channel


def test_a_policy_checks_the_views_it_was_trained_without():
    """The ablation keeps the view's shape, so a policy's shape check alone would not see it."""
    from diwbench.control.checkpoint import Policy

    def policy(hidden):
        run = {"hyperparameters": {"env_overrides": {"hide_views": hidden}}} if hidden else {}
        return Policy(lambda obs, key: (jnp.zeros((1, 2)), {}), "run/1", 1, dict(env().observation_size), True, run=run)

    policy(["bed"]).check_env(env(("bed",)))
    policy([]).check_env(env())
    with pytest.raises(ValueError, match=r"trained with hide_views=\['bed'\], but the env hides \[\]"):
        policy(["bed"]).check_env(env())
    with pytest.raises(ValueError, match=r"trained with hide_views=\[\], but the env hides \['target'\]"):
        policy([]).check_env(env(("target",)))


# actions ---------------------------------------------------------------------------------------

EXTREME = np.array([[0.0, 0.0], [1.0, -1.0], [-7.0, 3.0], [1e30, -1e30], [np.inf, 0.5], [-np.inf, np.nan],
                    [np.nan, np.inf]], np.float32)


def test_offset_only_holds_the_centres_speed_whatever_the_network_outputs():
    from baselines.brax_ppo.config import PPOConfig
    from baselines.brax_ppo.train import action_center_for, action_scale_for
    from diwbench.control import calibration

    e = env()
    cfg = PPOConfig(task=TASK, action_scale=(0.0, 1.0)).validate()
    center, scale = np.asarray(action_center_for(cfg, e)), np.asarray(action_scale_for(cfg, e))
    executed = np.asarray(residual_action(jnp.asarray(EXTREME), center, scale))
    assert np.all(executed[:, 0] == np.float32(center[0]))  # exactly the centre, NaN and inf included
    np.testing.assert_allclose(action_speed(executed[:, 0]), calibration.speed_for(e), rtol=1e-6)
    # the offset channel still moves: clipped to the env's box (a NaN is no correction)
    np.testing.assert_allclose(executed[:, 1], [0.0, -1.0, 1.0, -1.0, 0.5, 0.0, 1.0])
    # velocity only, the mirror: the offset stays at the centre's 0 (on the planned path)
    vel = np.asarray(residual_action(jnp.asarray(EXTREME), center, np.array([1.0, 0.0], np.float32)))
    assert np.all(vel[:, 1] == 0.0) and np.all(np.isfinite(vel))


def test_a_loaded_offset_only_policy_holds_the_speed_too():
    """The bundle's side (`Policy`, as `diwbench evaluate` loads it) applies the same law."""
    from diwbench.control.checkpoint import Policy

    center = np.array([0.3, 0.0], np.float32)
    wild = jnp.asarray(EXTREME)
    p = Policy(lambda obs, key: (wild, {}), "run/1", 1, None, True, action_center=center, action_scale=(0.0, 1.0))
    out = np.asarray(p.batched({PIXELS_KEY: jnp.zeros((len(EXTREME), 84, 84, 3))}, jax.random.PRNGKey(0)))
    assert np.all(out[:, 0] == np.float32(0.3))


@pytest.mark.slow
def test_every_configuration_builds_and_steps():
    """Each observation ablation, and the offset-only action through the training wrapper: a few
    steps of the tiny task, finite rewards, and (offset only) every executed speed the centre's."""
    from baselines.brax_ppo.config import PPOConfig
    from baselines.brax_ppo.train import action_center_for, action_scale_for

    actions = jnp.asarray(np.clip(EXTREME, -5, 5))
    steps = {}
    for hidden in ABLATIONS:
        e = env(tuple(hidden))
        st = jax.jit(e.reset_to)(jax.random.PRNGKey(1), 0)
        steps[tuple(hidden)] = step = jax.jit(e.step)
        for a in actions[:3]:
            st = step(st, a)
            assert np.isfinite(float(st.reward))
            view = np.asarray(st.obs[PIXELS_KEY])
            for c, name in enumerate(VIEWS):
                assert (name in hidden) == (not view[..., c].any()), (hidden, name)
    # offset only, as training wraps the env (around the step compiled above: one compilation less)
    e = env()
    cfg = PPOConfig(task=TASK, action_scale=(0.0, 1.0)).validate()
    center = action_center_for(cfg, e)
    compiled = types.SimpleNamespace(action_size=e.action_size, step=steps[()])
    wrapped = ResidualActionWrapper(compiled, center, action_scale_for(cfg, e))
    st = start = jax.jit(e.reset_to)(jax.random.PRNGKey(1), 0)
    for a in jnp.asarray(EXTREME):
        st = wrapped.step(st, a)
        executed = np.asarray(st.pipeline_state.last_action)
        assert executed[0] == np.float32(center[0]), executed
        assert np.isfinite(float(st.reward))
    assert float(st.pipeline_state.s) > float(start.pipeline_state.s)
