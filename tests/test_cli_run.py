"""`diwbench run`, `diwbench tasks` and `diwbench calibrate` on the CPU-sized task."""

import json

import pytest

from diwbench.cli import main


@pytest.mark.slow
def test_run_writes_metrics_png_and_video(tmp_path):
    out = tmp_path / "run.json"
    rc = main(["run", "--task", "Outline-Tiny-v0", "--policy", "constant:1.0,0.05", "--slice", "1",
               "--max-steps", "6", "--png", str(tmp_path / "run.png"), "--video", str(tmp_path / "run.gif"),
               "--json", str(out)])
    assert rc == 0
    s = json.loads(out.read_text())
    assert s["policy"] == "constant" and s["speed_mm_s"] == 1.0 and s["offset_mm"] == 0.05
    assert s["steps"] == 6 and s["finished"] is False
    for key in ("average_offset_mm", "under_mm", "over_mm"):
        assert s[key] >= 0.0
    # 6 of ~25 steps: most of the outline is still missing
    assert s["under_mm"] > 0.2 and s["average_offset_mm"] == pytest.approx(s["under_mm"] + s["over_mm"], rel=1e-5)
    assert (tmp_path / "run.png").stat().st_size > 10_000
    assert (tmp_path / "run.gif").stat().st_size > 1_000


@pytest.mark.slow
def test_run_makes_the_env_that_the_integral_controller_needs(tmp_path):
    """width-integral reads the last action: `run` builds the env with observe_action itself."""
    out = tmp_path / "run.json"
    rc = main(["run", "--task", "Outline-Tiny-Noisy-v0", "--policy", "width-integral:0.25", "--slice", "0",
               "--max-steps", "8", "--json", str(out)])
    assert rc == 0
    s = json.loads(out.read_text())
    assert s["policy"] == "width-integral" and s["gain"] == 0.25 and s["steps"] == 8
    assert s["average_offset_mm"] > 0.0


@pytest.mark.parametrize("argv, message", [
    (["--task", "Outline-Nope-v0"], "unknown task id 'Outline-Nope-v0'"),
    (["--task", "Outline-Tiny-v0", "--policy", "constant:fast"], "expected constant:SPEED_MM_S,OFFSET_MM"),
    (["--task", "Outline-Tiny-v0", "--policy", "constant:3.0,0"], "speed must be in [0.2, 2.0] mm/s"),
    (["--task", "Outline-Tiny-v0", "--slice", "9"], "--slice must be in [0, 4)"),
    (["--task", "Outline-Tiny-v0", "--policy", "no/such/dir"], "an existing checkpoint directory"),
])
def test_run_bad_input_is_one_line_error(argv, message, capsys):
    assert main(["run", *argv]) == 2
    err = capsys.readouterr().err
    assert message in " ".join(err.split()) and "Traceback" not in err


def test_tasks_lists_the_registry_as_json(capsys):
    assert main(["tasks", "--json"]) == 0
    specs = json.loads(capsys.readouterr().out)
    ids = {s["id"]: s for s in specs}
    assert ids["Outline-Noisy-v0"]["noise"] == 1.0 and ids["Outline-Noisy-v0"]["task"] == "outline"
    assert ids["Infill-Noisy-High-v0"]["material"] == "high"


def test_calibration_is_refused_for_other_settings(tmp_path):
    import diwbench
    from diwbench.control import calibration
    from diwbench.control import planner as path_planner

    env = diwbench.make("Outline-Tiny-v0")
    assert 0.2 <= calibration.speed_for(env) <= 2.0  # the shipped record
    other = diwbench.make("Outline-Tiny-v0", material="high", pool_size=96)
    with pytest.raises(ValueError, match="diwbench calibrate --task Outline-Tiny-v0"):
        path_planner.make_policy(other, calibration_file=tmp_path / "none.json")
    # a record made for other settings is refused, not used
    rec = json.loads(calibration.SHIPPED_PATH.read_text())["Outline-Tiny-v0"]
    (tmp_path / "c.json").write_text(json.dumps({"Outline-Tiny-v0": rec}))
    with pytest.raises(ValueError, match="was made for"):
        calibration.speed_for(other, tmp_path / "c.json")


def test_fit_power_law_recovers_a_known_law():
    from diwbench.control.calibration import fit_power_law

    speeds = [0.5, 1.0, 2.0]
    widths = [0.8 * v ** -0.5 for v in speeds]
    v, a, b = fit_power_law(speeds, widths, 0.6)
    assert b == pytest.approx(-0.5) and v == pytest.approx((0.8 / 0.6) ** 2)
    with pytest.raises(ValueError, match="do not fall"):
        fit_power_law(speeds, [0.5, 0.6, 0.7], 0.6)


def test_calibration_plot_is_written(tmp_path):
    from diwbench.cli.calibrate import _plot

    rec = {"task_id": "X", "speeds_mm_s": [0.6, 1.0, 1.6], "widths_mm": [0.84, 0.63, 0.54],
           "fitted_speed_mm_s": 1.2, "planned_width_mm": 0.6}
    _plot([rec, dict(rec, task_id="Y")], str(tmp_path / "c.png"), flow=False)
    assert (tmp_path / "c.png").stat().st_size > 5_000
