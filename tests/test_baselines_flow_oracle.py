"""The flow oracle (baselines/flow_oracle.py): a privileged speed reference, paired with the planner."""

import json

import jax
import numpy as np
import pytest

import diwbench
from baselines import flow_oracle
from baselines.path_planner import speed_action


def test_the_oracle_commands_the_speed_times_this_steps_flow_factor():
    env = diwbench.make("Outline-Tiny-Noisy-v0")
    oracle = flow_oracle.FlowOracleEnv(env, 1.2)
    st = env.reset_to(jax.random.PRNGKey(4), 0)
    factors = []
    for _ in range(3):  # the factor the env's own step applies: the metric of the step
        a = np.asarray(oracle.oracle_action(st))
        st_next = env.step(st, a)
        f = float(st_next.metrics["flow_factor"])
        np.testing.assert_allclose(a, [float(speed_action(1.2 * f)), 0.0], atol=1e-5)
        factors.append(f)
        st = st_next
    assert len(set(np.round(factors, 6))) > 1  # noise on: the factor moves, and the speed with it
    assert oracle.n_slices == env.n_slices and oracle.task == "outline"  # the rest is the env's
    with pytest.raises(ValueError, match="speed_mm_s must be in"):
        flow_oracle.FlowOracleEnv(env, 3.0)


def test_cli_pairs_the_oracle_with_the_planner(tmp_path, capsys):
    out = tmp_path / "oracle.json"
    rc = flow_oracle.main(["--task", "Outline-Tiny-Noisy-v0", "--speed", "1.2", "--split", "all", "--slices", "2",
                           "--env", "episode_limit=8", "--json", str(out), "--no-progress"])
    assert rc == 0
    r = json.loads(out.read_text())
    assert r["n_slices"] == 2 and r["oracle_speed_mm_s"] == 1.2 and r["slices"]["oracle_steps"] == [8, 8]
    s = r["slices"]
    np.testing.assert_allclose(s["improvement_mm"],
                               np.subtract(s["planner_average_offset_mm"], s["oracle_average_offset_mm"]), atol=1e-7)
    assert r["average_offset"]["n"] == 2
    # a task without noise has nothing to cancel: a one-line error
    assert flow_oracle.main(["--task", "Outline-Tiny-v0", "--speed", "1.2", "--no-progress"]) == 2
    assert "no flow noise" in capsys.readouterr().err
