"""The flow oracle (diwbench/control/flow_oracle.py, studies/flow_oracle.py): a privileged speed reference, paired with the planner."""

import json

import jax
import numpy as np
import pytest

import diwbench
from diwbench.control.flow_oracle import MAX_DELAY_STEPS, FlowOracleEnv
from diwbench.control.planner import speed_action
from studies import flow_oracle


@pytest.mark.slow
def test_the_oracle_commands_the_speed_times_this_steps_flow_factor():
    env = diwbench.make("Outline-Tiny-Noisy-v0")
    oracle = FlowOracleEnv(env, 1.2)
    st = jax.jit(env.reset_to)(jax.random.PRNGKey(4), 0)
    step = jax.jit(env.step)
    factors = []
    for _ in range(3):  # the factor the env's own step applies: the metric of the step
        a = np.asarray(oracle.oracle_action(st))
        st_next = step(st, a)
        f = float(st_next.metrics["flow_factor"])
        np.testing.assert_allclose(a, [float(speed_action(1.2 * f)), 0.0], atol=1e-5)
        factors.append(f)
        st = st_next
    assert len(set(np.round(factors, 6))) > 1  # noise on: the factor moves, and the speed with it
    assert oracle.n_slices == env.n_slices and oracle.task == "outline"  # the rest is the env's
    with pytest.raises(ValueError, match="speed_mm_s must be in"):
        FlowOracleEnv(env, 3.0)


@pytest.mark.slow
def test_a_delayed_oracle_commands_the_speed_times_the_factor_k_steps_back():
    env = diwbench.make("Outline-Tiny-Noisy-v0")
    oracle = FlowOracleEnv(env, 1.2, delay_steps=2)
    st = jax.jit(oracle.reset_to)(jax.random.PRNGKey(4), 0)
    step = jax.jit(oracle.step)
    applied = []  # the factor each step applied, from the env's metrics
    for t in range(6):
        want = 1.0 if t < 2 else applied[t - 2]  # factor 1 before the first two steps
        np.testing.assert_allclose(np.asarray(oracle.oracle_action(st)), [float(speed_action(1.2 * want)), 0.0],
                                   atol=1e-5)
        st = step(st, np.zeros(2, np.float32))
        applied.append(float(st.metrics["flow_factor"]))
    assert len(set(np.round(applied, 6))) > 1
    for bad in (-1, 1.5, True, MAX_DELAY_STEPS + 1):
        with pytest.raises(ValueError, match="delay_steps must be an integer"):
            FlowOracleEnv(env, 1.2, delay_steps=bad)


@pytest.mark.slow
def test_cli_pairs_the_oracle_with_the_planner_at_one_speed_or_several(tmp_path, capsys, monkeypatch):
    """(One test, so that the --speeds checks after it share its slices.)"""
    common = ["--task", "Outline-Tiny-Noisy-v0", "--split", "all", "--slices", "2", "--env", "episode_limit=8",
              "--no-progress"]
    out = tmp_path / "oracle.json"
    rc = flow_oracle.main(common + ["--speed", "1.2", "--json", str(out)])
    assert rc == 0
    r = json.loads(out.read_text())
    assert r["n_slices"] == 2 and r["oracle_speed_mm_s"] == 1.2 and r["slices"]["oracle_steps"] == [8, 8]
    s = r["slices"]
    np.testing.assert_allclose(s["improvement_mm"],
                               np.subtract(s["planner_average_offset_mm"], s["oracle_average_offset_mm"]), atol=1e-7)
    assert r["average_offset"]["n"] == 2
    # the oracle's speed follows the flow factor one for one, the planner's not at all
    assert r["flow_tracking"]["oracle"]["pooled_gain"] == pytest.approx(1.0, abs=1e-3)
    assert r["flow_tracking"]["planner"]["pooled_gain"] == pytest.approx(0.0, abs=1e-6)
    assert r["oracle_delay_steps"] == 0  # (the delayed oracle's steps: the test above)
    assert flow_oracle.main(common + ["--speed", "1.2", "--delay-steps", "-1"]) == 2
    assert "delay_steps must be an integer" in capsys.readouterr().err
    _check_speed_sweep(tmp_path, capsys, common, monkeypatch)
    # a task without noise has nothing to cancel: a one-line error
    assert flow_oracle.main(["--task", "Outline-Tiny-v0", "--speed", "1.2", "--no-progress"]) == 2
    assert "no flow noise" in capsys.readouterr().err


def _check_speed_sweep(tmp_path, capsys, common, monkeypatch):
    """--speeds on known per-slice offsets (the prints replaced, so no more compiling: each row
    is the --speed print at that speed by construction, the same _print on the same slices and
    seed, which the calls check): per speed the paired statistics, per slice the best speed."""
    offsets = {None: [0.10, 0.20], 0.9: [0.08, 0.25], 1.2: [0.12, 0.15]}  # planner, oracle at 0.9, at 1.2
    calls = []

    def fake_print(env, policy_fn, idx, seed, console, progress, label):
        speed = getattr(env, "speed_mm_s", None)
        calls.append((speed, seed, list(idx)))
        console.print(label)
        o = np.asarray(offsets[speed])
        return {"average_offset_mm": o, "under_mm": o / 2, "over_mm": o / 2}

    monkeypatch.setattr(flow_oracle, "_print", fake_print)
    out, png = tmp_path / "sweep.json", tmp_path / "sweep.png"
    assert flow_oracle.main(common + ["--speeds", "0.9,1.2", "--json", str(out), "--png", str(png)]) == 0
    assert calls == [(None, 0, [0, 1]), (0.9, 0, [0, 1]), (1.2, 0, [0, 1])]
    r = json.loads(out.read_text())
    assert r["speeds_mm_s"] == [0.9, 1.2] and r["n_slices"] == 2 and png.stat().st_size > 3_000
    np.testing.assert_allclose(r["slices"]["improvement_mm"], [[0.02, -0.05], [-0.02, 0.05]], atol=1e-12)
    np.testing.assert_allclose(r["slices"]["best_improvement_mm"], [0.02, 0.05], atol=1e-12)
    assert r["slices"]["best_speed_mm_s"] == [0.9, 1.2] and r["best_per_slice"]["n_improved"] == 2
    assert [row["n_improved"] for row in r["per_speed"]] == [1, 1]
    assert [row["slices_lost"] for row in r["per_speed"]] == [[1], [0]]
    assert r["best_single_speed_mm_s"] == 1.2  # one slice each: the larger mean gain (+0.015 mm) wins
    assert all(row["average_offset"]["n"] == 2 for row in r["per_speed"])
    assert "best speed per slice" in capsys.readouterr().err
    # bad speeds: one line that names them, before anything is printed
    assert flow_oracle.main(common + ["--speeds", "1.2,1.2"]) == 2
    assert "different speeds" in capsys.readouterr().err
    assert flow_oracle.main(common + ["--speeds", "1.2,2.5"]) == 2
    assert "speed_mm_s must be in" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        flow_oracle.main(common + ["--speeds", "1.2,x"])
    assert "expected speeds in mm/s" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        flow_oracle.main(common + ["--speed", "1.2", "--speeds", "1.0,1.2"])
