"""diwbench mismatch on recordings the simulator made under known physics: a print with a
pressure build-up is located, named and fitted (through the command line, with its report,
JSON and fitted task); a nominal print has nothing to explain; camera effects re-rendered from
a replay's deposit are the env's own views; bad input is refused with a clear message."""

import json

import numpy as np
import pytest

from diwbench.recording import PrintLogWriter, read_print_log


def test_a_log_without_views_is_refused(tmp_path, capsys):
    from diwbench.cli import main

    with PrintLogWriter(tmp_path / "p.mcap", source="printer", task="Outline-Tiny-v0", slice=0) as log:
        for t in range(8):
            log.write_step(step=t, time_s=0.3 * (t + 1), action=[0, 0], speed_mm_s=1.1, offset_mm=0,
                           nozzle_mm=[t, 0, 0.25], done=False)
    assert main(["mismatch", str(tmp_path / "p.mcap"), "--no-progress"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "the log has no views" in err and "Traceback" not in err


def test_bad_options_are_named(tmp_path, capsys):
    from diwbench.cli import main
    from diwbench.mismatch import explain_mismatch

    assert main(["mismatch", str(tmp_path / "none.mcap"), "--no-progress"]) == 2
    assert "none.mcap: no such file" in " ".join(capsys.readouterr().err.split())
    with pytest.raises(ValueError, match="unknown effects \\['gain'\\]"):
        explain_mismatch([], effects=["gain"])
    with pytest.raises(ValueError, match="chance must be >= 2"):
        explain_mismatch([read_print_log("logs/outline-tiny-noisy-slice0-s3.mcap")], chance=1)


def test_a_set_of_logs_must_be_one_task(tmp_path):
    from diwbench.mismatch.recordings import prepare

    a = read_print_log("logs/outline-tiny-noisy-slice0-s3.mcap")
    b = read_print_log("logs/outline-tiny-noisy-slice0-s3.mcap")
    b.metadata = {**b.metadata, "task": "Infill-Tiny-v0"}
    with pytest.raises(ValueError, match="a set must be prints of one task"):
        prepare([a, b])
    c = read_print_log("logs/outline-tiny-noisy-slice0-s3.mcap")
    c.time_s = c.time_s[::-1].copy()
    with pytest.raises(ValueError, match="time_s goes backwards"):
        prepare([c])


@pytest.fixture(scope="module")
def nominal(tmp_path_factory):
    """A nominal simulated print of Outline-Tiny-v0 and the tool's result on it."""
    import diwbench
    from diwbench.control import calibration, planner
    from diwbench.mismatch import explain_mismatch
    from diwbench.recording.simulated import record_with_flow

    env = diwbench.make("Outline-Tiny-v0")
    a = np.asarray(planner.action_for(calibration.speed_for(env), 0.0))
    path = tmp_path_factory.mktemp("nominal") / "nominal.mcap"
    record_with_flow(path, env, 0, np.repeat(a[None], 40, axis=0), np.ones(40), task="Outline-Tiny-v0")
    log = read_print_log(path)
    return log, explain_mismatch([log])


@pytest.mark.slow
def test_a_nominal_simulated_print_has_nothing_to_explain(nominal):
    log, out = nominal
    assert out["verdict"] == "none" and out["named"] == [] and out["candidates"] == []
    nom = out["nominal"]
    assert nom["residual"] < 1e-6 and nom["residual"] <= nom["floor_threshold"]
    rec = out["located"]["recordings"][0]
    assert rec["first_step_over"] is None and rec["clock"]["max_step_time_difference_s"] < 1e-4
    assert out["settings"]["floor_factor"] == 2.0  # a simulated log: no model error allowed


@pytest.mark.slow
def test_camera_effects_re_rendered_are_the_envs_own_views(nominal):
    """The camera's offset, gain and bias applied to a replay's deposit (no replay) give the views
    the env gives with those effects on, pixel for pixel."""
    import jax.numpy as jnp

    from diwbench.mismatch.render import render_fn
    from diwbench.mismatch.replay import Column

    log, out = nominal
    rp_env = out["_ctx"]["env"]
    camera = {"camera_offset_x_mm": 0.12, "camera_offset_y_mm": -0.07, "camera_gain": 0.8, "camera_bias": 0.05}
    base = out["_base"][0]
    res = out["_ctx"]["run"]([Column.of(0, camera)])[0]
    crops, origin = base.crops()
    args = (jnp.asarray(crops), jnp.asarray(origin), jnp.asarray(base.nozzle_mm[:, :2], jnp.float32),
            jnp.asarray(base.heading, jnp.float32))
    np.testing.assert_array_equal(np.asarray(render_fn(rp_env, False)(*args, jnp.array([0.0, 0.0, 1.0, 0.0]))),
                                  base.views())
    cam = jnp.array([0.12, -0.07, 0.8, 0.05])
    np.testing.assert_array_equal(np.asarray(render_fn(rp_env, False)(*args, cam)), res.views())


@pytest.mark.slow
def test_pressure_build_up_is_located_named_and_fitted_by_the_cli(tmp_path):
    """Infill-Tiny-v0 (two runs) printed with the flow building up as 1 - exp(-t / 0.8 s) from
    each run's start, logged as a nominal print: the tool names pressure_lag with its time within
    15% (or its interval), says the recording holds less material at run starts, and writes a
    report, its JSON and the fitted task, which builds an env with the effect."""
    import diwbench
    from diwbench.cli import main
    from diwbench.mismatch.known import write_known_log
    from diwbench.mismatch.report import read_task

    path = tmp_path / "lag.mcap"
    write_known_log("Infill-Tiny-v0", {"pressure_lag_s": 0.8}, str(path))
    out_json, report, task = tmp_path / "m.json", tmp_path / "report", tmp_path / "fitted.toml"
    assert main(["mismatch", str(path), "--no-progress", "--json", str(out_json), "--report", str(report),
                 "--write-task", str(task)]) == 0
    s = json.loads(out_json.read_text())
    assert s["verdict"] == "named" and s["named"] == ["pressure_lag"]
    tau, ci = s["model"]["params"]["pressure_lag_s"], s["model"]["ci"]["pressure_lag_s"]
    assert abs(tau - 0.8) <= max(0.15 * 0.8, ci), (tau, ci)
    assert s["model"]["heldout"] < 0.1 * s["nominal"]["residual"]
    sig = {c["class"]: c for c in s["located"]["signature"]}
    assert sig["run_start"]["z"] < -3 and sig["run_start"]["mean_residual"] < sig["run_later"]["mean_residual"]
    assert s["located"]["recordings"][0]["recording_holds"] == "less material"
    text = (report / "report.md").read_text()
    assert "pressure_lag" in text and "held-out" in text
    for fig in ("located.png", "models.png", "views.png"):
        assert (report / fig).stat().st_size > 10_000
    base, overrides = read_task(str(task))
    assert base == "Infill-Tiny-v0" and overrides["effects"]["pressure_lag_s"] == pytest.approx(tau, rel=1e-4)
    assert diwbench.make(base, **overrides).effect_values == overrides["effects"]


@pytest.mark.slow
def test_a_set_of_prints_is_fitted_together(tmp_path):
    """Two prints of one day (Outline-Tiny-v0 slices 0 and 1, the flow 25% over nominal) fitted
    as one set: one flow gain for both, each print's steps held out in its own windows."""
    from diwbench.mismatch import explain_mismatch
    from diwbench.mismatch.known import write_known_log

    logs = []
    for i in (0, 1):
        write_known_log("Outline-Tiny-v0", {"flow_gain": 1.25}, str(tmp_path / f"p{i}.mcap"), slice_index=i)
        logs.append(read_print_log(tmp_path / f"p{i}.mcap"))
    out = explain_mismatch(logs, effects=["flow_gain", "pressure_lag", "camera_gain"])
    assert out["slices"] == [0, 1] and len(out["located"]["recordings"]) == 2
    assert out["verdict"] == "named" and out["named"] == ["flow_gain"]
    assert abs(out["model"]["params"]["flow_gain"] - 1.25) <= max(0.15 * 0.25, out["model"]["ci"]["flow_gain"])
    rows = out["_ctx"]["rows"]
    assert set(rows.rec) == {0, 1} and all(set(rows.fold[rows.rec == i]) == {0, 1} for i in (0, 1))
