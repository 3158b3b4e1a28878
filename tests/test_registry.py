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


# broken task specs: each fails alone, by name ---------------------------------------------------

@pytest.fixture
def spec_folder(tmp_path, monkeypatch):
    """The registry reading its specs from a folder of the test's (the shipped ones copied in)."""
    from diwbench import registry

    for p in (Path(__file__).resolve().parents[1] / "tasks").glob("*.toml"):
        (tmp_path / p.name).write_text(p.read_text())
    monkeypatch.setattr(registry, "_spec_folder", lambda: tmp_path)
    registry._load.cache_clear()
    yield tmp_path
    registry._load.cache_clear()


@pytest.mark.parametrize("toml, message", [
    ('[Bad-v0]\nbase = "Outline-v0"\nnoize = 1.0\n', "tasks/zz.toml [Bad-v0]: unknown keys ['noize']"),
    ('[Bad-v0]\nbase = "Outline-v0"\nnoise = "high"\n', "tasks/zz.toml [Bad-v0]: noise must be a number, got 'high'"),
    ('[Bad-v0]\nbase = "Outline-v0"\nepisode_limit = 2.5\n', "[Bad-v0]: episode_limit must be an integer, got 2.5"),
    ('[Bad-v0]\nbase = "Outline-v0"\nobserve_action = "yes"\n', "[Bad-v0]: observe_action must be true or false"),
    ('[Bad-v0]\nbase = "Outline-v0"\nsim = { pool_size = "many" }\n', "[Bad-v0]: sim.pool_size must be an integer"),
    ('[Bad-v0]\nbase = "Outline-v0"\nsim = { pool = 3 }\n', "[Bad-v0]: sim: unknown field 'pool'"),
    ('[Bad-v0]\nbase = "Outline-v0"\nsim = 3\n', "[Bad-v0]: sim must be a table"),
    ('[Bad-v0]\nbase = "Outline-v0"\neffects = 1.2\n', "[Bad-v0]: effects must be a table"),
    ('[Bad-v0]\nbase = "Outline-v0"\neffects = { flow_gainn = 1.2 }\n',
     "[Bad-v0]: effects: unknown effect parameter 'flow_gainn'"),
    ('[Bad-v0]\nbase = "Outline-v0"\neffects = { flow_gain = 9.0 }\n', "[Bad-v0]: effects.flow_gain must be in [0.05, 5.0]"),
    ('[Bad-v0]\nbase = "Outline-v0"\nhide_views = ["nozzle"]\n',
     "[Bad-v0]: hide_views must be a list of view names from ['bed', 'target', 'path']"),
    ('[Bad-v0]\nbase = "Outline-v0"\nreward = "late"\n',
     "[Bad-v0]: reward must be one of ['privileged', 'immediate', 'delayed'], got 'late'"),
    ('[Bad-v0]\nbase = "Outline-v0"\nreward = 1\n', "[Bad-v0]: reward must be a string, got 1"),
    ('[Outline-v0]\ntask = "outline"\n', "task id 'Outline-v0' is defined twice"),
])
def test_a_broken_spec_fails_alone_and_by_name(spec_folder, capsys, toml, message):
    import diwbench.envs  # noqa: F401  (imported before: registering with Brax must not raise)
    from diwbench import registry
    from diwbench.cli import main

    (spec_folder / "zz.toml").write_text(toml)
    registry._load.cache_clear()
    registry.register_with_brax()  # what `import diwbench.envs` does: no error for one broken spec
    assert "Infill-Noisy-v0" in registry.task_ids()
    assert registry.spec("Infill-Noisy-v0")["noise"] == 1.0  # the other tasks work
    broken = "Bad-v0" if "Bad-v0" in toml else "Outline-v0"
    with pytest.raises(ValueError) as err:
        diwbench.make(broken)
    assert message in str(err.value)
    assert main(["tasks"]) == 1
    out, err_text = capsys.readouterr()
    assert broken in out and "broken" in out and message in " ".join(err_text.split()) and "Traceback" not in err_text
    assert main(["tasks", "--json"]) == 1
    import json

    rows = {r.get("id"): r for r in json.loads(capsys.readouterr().out)}
    assert message in rows[broken]["error"] and "error" not in rows["Infill-Noisy-v0"]


def test_a_task_based_on_a_broken_one_names_both(spec_folder):
    from diwbench import registry

    (spec_folder / "zz.toml").write_text('[Bad-v0]\nbase = "Outline-v0"\nnoise = "x"\n\n'
                                         '[Child-v0]\nbase = "Bad-v0"\n')
    registry._load.cache_clear()
    with pytest.raises(ValueError, match="task 'Child-v0' is based on 'Bad-v0', which is broken: tasks/zz.toml"):
        registry.spec("Child-v0")


def test_a_spec_file_that_is_not_toml_is_reported_and_the_rest_work(spec_folder, capsys):
    from diwbench import registry
    from diwbench.cli import main

    (spec_folder / "zz.toml").write_text("[Broken-v0\ntask = ")
    registry._load.cache_clear()
    assert "Outline-v0" in registry.task_ids() and registry.spec("Outline-v0")["task"] == "outline"
    with pytest.raises(ValueError, match="unknown task id 'Broken-v0'.*tasks/zz.toml: not valid TOML"):
        registry.spec("Broken-v0")
    assert main(["tasks"]) == 1
    assert "tasks/zz.toml: not valid TOML" in " ".join(capsys.readouterr().err.split())


@pytest.mark.parametrize("override, message", [
    ({"noise": "abc"}, "override noise must be a number, got 'abc'"),
    ({"episode_limit": "10"}, "override episode_limit must be an integer"),
    ({"pool_size": 1.5}, "override pool_size must be an integer"),
    ({"observe_bead": 1}, "override observe_bead must be true or false"),
    ({"hide_views": "bed"}, r"override hide_views must be a list of view names from \['bed', 'target', 'path'\]"),
    ({"effects": {"ooze_mm3": "x"}}, "override effects.ooze_mm3 must be a finite number"),
])
def test_overrides_of_the_wrong_type_are_refused_by_name(override, message):
    with pytest.raises(ValueError, match=message):
        diwbench.make("Outline-Tiny-v0", **override)


def test_the_shipped_specs_have_no_errors():
    from diwbench.registry import spec_errors

    assert spec_errors() == {}


def test_every_spec_key_has_a_type():
    """A key added to SPEC_KEYS without an entry in SPEC_TYPES would go unchecked."""
    from diwbench.registry import SPEC_TYPES

    assert set(SPEC_TYPES) == set(SPEC_KEYS)
