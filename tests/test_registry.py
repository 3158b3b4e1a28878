"""Every registered task builds and steps; Brax's own registry and auto-reset are safe to use.

The smoke test makes each task small (a 6 mm bed at 96 cells, one 2.5 mm square, 32 particles,
4 substeps) so that it compiles in seconds; what it checks is each spec's own settings (task,
material, noise, view, observation keys), which the overrides leave as they are.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diwbench
from diwbench.registry import SPEC_KEYS, spec, task_ids

SMALL = dict(dataset="procedural", dataset_kwargs={"n": 1, "shapes": ["square:2.5"]}, split="all",
             bed_size_mm=6.0, bed_cells=96, pool_size=32, substeps=4, travel_substeps=1, final_settle_s=0.2)


@pytest.mark.slow
@pytest.mark.parametrize("task_id", task_ids())
def test_every_task_resolves_builds_resets_and_steps(task_id):
    s = spec(task_id)
    assert s["task"] in ("outline", "infill") and s["id"] == task_id
    env = diwbench.make(task_id, **SMALL)
    assert env.task == s["task"] and env.noise_amplitude == s.get("noise", 0.0)
    assert env.sim.config.material.name == s.get("material", "medium")
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = jax.jit(env.step)(state, jnp.array([0.2, -0.3]))
    obs_shapes = {k: tuple(v.shape) for k, v in state.obs.items()}
    assert obs_shapes == {k: tuple(v) for k, v in env.observation_size.items()}
    leaves = jax.tree_util.tree_leaves((state.obs, state.reward, state.metrics, state.pipeline_state))
    assert all(np.isfinite(np.asarray(x)).all() for x in leaves if jnp.issubdtype(x.dtype, jnp.floating))
    assert int(state.pipeline_state.steps) == 1


def test_the_spec_keys_are_documented():
    text = (Path(__file__).resolve().parents[1] / "tasks" / "README.md").read_text()
    missing = [k for k in SPEC_KEYS if f"`{k}`" not in text]
    assert missing == [], f"tasks/README.md does not describe {missing}"


@pytest.mark.slow
def test_brax_create_restarts_each_episode_fresh():
    """`brax.envs.create` wraps the env in Brax's AutoResetWrapper, which would restart every
    episode from the first reset's cached state (the same slice, the same noise draw). The env
    refreshes that state each step: an episode that ends restarts with an episode key of its
    own, and every restart with another one."""
    import brax.envs

    import diwbench.envs  # noqa: F401  (registers the tasks)

    env = brax.envs.create("diwbench/Outline-Tiny-Noisy-v0", episode_length=1000, batch_size=2, final_settle_s=0.0)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    episode_keys = [np.asarray(state.pipeline_state.key)]
    for _ in range(120):
        state = step(state, jnp.zeros((2, 2)))
        key = np.asarray(state.pipeline_state.key)
        if not (key == episode_keys[-1]).all():
            episode_keys.append(key)
        if len(episode_keys) == 3:
            break
    assert len(episode_keys) == 3, "no two restarts within 120 steps"
    first, second, third = episode_keys
    assert (first != second).all(axis=1).all() and (second != third).all(axis=1).all()
    assert (first != third).all(axis=1).all()
    assert int(state.pipeline_state.steps.max()) < 60  # a restarted episode counts from 0 again


@pytest.mark.slow
def test_an_env_outside_brax_wrappers_carries_no_reset_copy():
    env = diwbench.make("Outline-Tiny-v0")
    state = jax.jit(env.step)(jax.jit(env.reset)(jax.random.PRNGKey(0)), jnp.zeros(2))
    assert "first_pipeline_state" not in state.info
