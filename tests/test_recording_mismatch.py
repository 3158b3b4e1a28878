"""diwbench.recording.mismatch: recordings made in the simulator under a known flow that the
replay leaves out; the tool must locate the mismatch, name that physics, and fit it."""

import json

import numpy as np
import pytest

from diwbench.recording import read_print_log

TASK = "Infill-Tiny-v0"  # two runs per slice: a run start mid-print
GRID = 6  # a coarser grid than the default 12: half the replays' cost


@pytest.fixture(scope="module")
def setup():
    import diwbench
    from diwbench.control import calibration
    from diwbench.control import planner as path_planner
    from diwbench.recording.mismatch import run_clock

    env = diwbench.make(TASK)
    a = np.asarray(path_planner.action_for(calibration.speed_for(env), 0.0))
    actions = np.repeat(a[None], 40, axis=0)
    elapsed, starts = run_clock(env, 0, actions)
    return env, actions, elapsed, starts


def _recording(tmp_path, setup, factors, name):
    from diwbench.recording.simulated import record_with_flow

    env, actions, _, _ = setup
    path = tmp_path / f"{name}.mcap"
    record_with_flow(path, env, 0, actions, factors, task=TASK)
    return read_print_log(path)


def test_run_clock_restarts_at_each_run(setup):
    env, actions, elapsed, starts = setup
    assert starts[0] and starts.sum() == 2  # the infill's outline, then its second run
    k = int(np.flatnonzero(starts)[1])
    assert elapsed[k] < elapsed[k - 1] and elapsed[0] == pytest.approx(elapsed[k], rel=0.2)
    assert np.all(np.diff(elapsed[:k]) > 0)


@pytest.mark.slow
def test_pressure_build_up_is_named_and_fitted(setup, tmp_path):
    from diwbench.recording.mismatch import explain_mismatch

    env, _, elapsed, _ = setup
    log = _recording(tmp_path, setup, 1.0 - np.exp(-elapsed / 0.8), "lag")
    out = explain_mismatch(log, env=env, grid=GRID, windows=2)
    assert out["located"]["recording_holds"] == "less material"
    assert out["located"]["first_step_over"] is not None
    lag = out["models"]["pressure_lag"]
    assert out["best"] == "pressure_lag"
    assert 0.5 < lag["params"]["tau_s"] < 1.2 and 0.85 < lag["params"]["k"] < 1.15
    assert lag["improvement"] > 0.7 and lag["expected_residual"] < 0.3 * out["located"]["expected_residual"]
    # the models nest: each fits at least as well as the flow gain it starts from
    assert lag["residual"] <= out["models"]["flow_gain"]["residual"] + 1e-9
    assert out["models"]["flow_drift"]["residual"] <= out["models"]["flow_gain"]["residual"] + 1e-9


@pytest.mark.slow
def test_a_flow_level_is_named_as_the_gain(setup, tmp_path):
    from diwbench.recording.mismatch import explain_mismatch

    env, actions, _, _ = setup
    log = _recording(tmp_path, setup, np.full(len(actions), 1.3), "gain")
    out = explain_mismatch(log, env=env, grid=GRID, windows=2)
    assert out["best"] == "flow_gain" and abs(out["models"]["flow_gain"]["params"]["k"] - 1.3) < 0.05
    assert out["located"]["recording_holds"] == "more material"
    assert out["models"]["flow_gain"]["improvement"] > 0.7


@pytest.mark.slow
def test_no_model_is_named_when_the_flow_is_right(setup, tmp_path, capsys):
    """A recording at the nominal flow replays exactly: nothing to explain, and the CLI says so."""
    from diwbench.cli import main

    env, actions, _, _ = setup
    log = _recording(tmp_path, setup, np.ones(len(actions)), "nominal")
    out_json = tmp_path / "m.json"
    assert main(["mismatch", log.path, "--no-progress", "--grid", str(GRID), "--json", str(out_json),
                 "--png", str(tmp_path / "m.png")]) == 0
    s = json.loads(out_json.read_text())
    assert s["best"] is None and s["models"] == {} and s["replays"] == 1
    assert s["located"]["residual"] < 1e-4 and s["located"]["first_step_over"] is None
    assert (tmp_path / "m.png").stat().st_size > 10_000
    assert "nothing to explain" in " ".join(capsys.readouterr().err.split())


def test_a_log_without_views_is_refused(tmp_path, capsys):
    from diwbench.cli import main
    from diwbench.recording import PrintLogWriter

    with PrintLogWriter(tmp_path / "p.mcap", source="printer", task=TASK, slice=0) as log:
        for t in range(5):
            log.write_step(step=t, time_s=0.1 * (t + 1), action=[0, 0], speed_mm_s=1.1, offset_mm=0,
                           nozzle_mm=[t, 0, 0.25], done=False)
    assert main(["mismatch", str(tmp_path / "p.mcap"), "--no-progress"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "the log has no views" in err and "Traceback" not in err


def test_record_with_flow_checks_its_shapes(setup, tmp_path):
    from diwbench.recording.simulated import record_with_flow

    env, actions, _, _ = setup
    with pytest.raises(ValueError, match=r"actions must be \(T, 2\) and flow_factor \(T,\)"):
        record_with_flow(tmp_path / "x.mcap", env, 0, actions, np.ones(3), task=TASK)
