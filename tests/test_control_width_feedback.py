"""The width-feedback reference controller and the paired `diwbench compare` tool."""

import json

import numpy as np
import pytest

from diwbench.cli import main as diwbench_main
from diwbench.control import width_feedback
from diwbench.control.planner import action_for
from diwbench.control.spec import parse_policy

PX = 3.5 / 84


def _view(rows_covered: int, batch: int = 1) -> np.ndarray:
    """Views whose coverage channel holds a straight bead `rows_covered` px wide along +x."""
    v = np.zeros((batch, 84, 84, 3), np.float32)
    lo = 42 - rows_covered // 2
    v[:, lo:lo + rows_covered, :36, 0] = 1.0  # behind the masked centre [36, 48)
    return v


def test_window_lies_behind_the_nozzle_mask_and_around_the_path():
    m = width_feedback.window_mask(0.5, 0.5)
    rows, cols = np.nonzero(m)
    assert m.shape == (84, 84) and m.dtype == np.float32
    assert cols.min() == 24 and cols.max() == 35  # 0.5 mm = 12 px before the mask's first column
    assert rows.min() == 30 and rows.max() == 53  # |v| <= 0.5 mm
    with pytest.raises(ValueError, match="window_mm"):
        width_feedback.window_mask(-1.0, 0.5)


@pytest.mark.parametrize("rows", [0, 6, 14, 20])
def test_observed_width_counts_covered_rows(rows):
    w = width_feedback.observed_width_mm(_view(rows, 3), width_feedback.window_mask())
    assert w.shape == (3,)
    np.testing.assert_allclose(np.asarray(w), rows * PX, rtol=1e-6)


def test_speed_rises_with_a_wider_bead_and_falls_with_a_narrower_one():
    planned = 14 * PX
    pol = width_feedback.feedback_policy(1.2, planned, gain=0.5)
    narrow, right, wide = (np.asarray(pol({"pixels/view": _view(r)}))[0] for r in (10, 14, 20))
    np.testing.assert_allclose(right, np.asarray(action_for(1.2)), atol=1e-6)
    assert narrow[0] < right[0] < wide[0]
    assert narrow[1] == right[1] == wide[1] == 0.0
    # the law: v = 1.2 * (w / planned) ** gain
    v_wide = 0.2 + (wide[0] + 1) / 2 * 1.8
    assert v_wide == pytest.approx(1.2 * (20 / 14) ** 0.5, rel=1e-5)
    # gain 0 is the planner; the output is (batch, 2) float32
    a = np.asarray(width_feedback.feedback_policy(1.2, planned, gain=0.0)({"pixels/view": _view(20, 4)}))
    assert a.shape == (4, 2) and a.dtype == np.float32
    np.testing.assert_allclose(a, np.broadcast_to(np.asarray(action_for(1.2)), (4, 2)), atol=1e-6)


def test_bad_settings_and_tasks_are_refused():
    with pytest.raises(ValueError, match="gain"):
        width_feedback.feedback_policy(1.2, 0.6, gain=-1)
    with pytest.raises(ValueError, match="speed_mm_s"):
        width_feedback.feedback_policy(5.0, 0.6)

    class Infill:
        task = "infill"

    with pytest.raises(ValueError, match="outline task"):
        width_feedback.make_policy(Infill())
    with pytest.raises(ValueError, match="width-feedback:GAIN"):
        parse_policy("width-feedback:fast", Infill())
    pol = width_feedback.feedback_policy(1.2, 0.6)
    with pytest.raises(ValueError, match="must end in"):
        pol({"pixels/view": np.zeros((2, 64, 64, 3), np.float32)})


@pytest.mark.slow
def test_compare_pairs_the_noise_draws(tmp_path):
    """A controller against itself differs by exactly 0 on every slice (same noise per slice);
    gain 0 is the planner."""
    out = tmp_path / "cmp.json"
    rc = diwbench_main(["compare", "--task", "Outline-Tiny-Noisy-v0", "--split", "all", "--slices", "2",
                       "--policy", "width-feedback:0", "--json", str(out), "--png", str(tmp_path / "cmp.png"),
                       "--env", "episode_limit=10", "--no-progress"])
    assert rc == 0
    r = json.loads(out.read_text())
    assert r["n_slices"] == 2 and r["policy"]["gain"] == 0.0 and r["reference"]["policy"] == "baseline"
    assert r["env_overrides"] == {"episode_limit": 10} and r["slices"]["policy_steps"] == [10, 10]  # cut short
    assert r["slices"]["improvement_mm"] == [0.0, 0.0]
    assert all(x > 0 for x in r["slices"]["reference_average_offset_mm"])
    assert (tmp_path / "cmp.png").stat().st_size > 5_000


def test_compare_bad_input_is_one_line_error(capsys):
    assert diwbench_main(["compare", "--task", "Outline-Tiny-v0", "--policy", "nope", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "existing checkpoint directory" in " ".join(err.split()) and "Traceback" not in err


@pytest.mark.slow
def test_compare_over_seeds_pairs_each_draw_and_pools_them(tmp_path, capsys):
    """--seeds: a controller against itself ties on every slice of every seed; the seeds draw
    different noise (the planner's offsets differ); the pooled test covers every pair."""
    out = tmp_path / "seeds.json"
    rc = diwbench_main(["compare", "--task", "Outline-Tiny-Noisy-v0", "--split", "all", "--slices", "2", "--seeds", "0,1",
                       "--policy", "width-feedback:0", "--json", str(out), "--png", str(tmp_path / "seeds.png"),
                       "--env", "episode_limit=10", "--no-progress"])
    assert rc == 0
    r = json.loads(out.read_text())
    assert r["seeds"] == [0, 1] and r["n_slices"] == 2 and r["slices_improved"] == [0, 0]
    assert r["pooled"]["n"] == 4 and r["pooled"]["mean_improvement"] == 0.0
    s0, s1 = r["per_seed"]
    assert s0["seed"] == 0 and s1["seed"] == 1 and s0["improvement_mm"] == [0.0, 0.0] == s1["improvement_mm"]
    assert s0["reference_average_offset_mm"] != s1["reference_average_offset_mm"]
    assert (tmp_path / "seeds.png").stat().st_size > 5_000
    assert "2 seeds pooled" in " ".join(capsys.readouterr().err.split())


def test_compare_bad_seeds_are_one_line_errors(capsys):
    with pytest.raises(SystemExit) as exit_info:  # argparse: usage and the option named
        diwbench_main(["compare", "--task", "Outline-Tiny-v0", "--policy", "baseline", "--seeds", "0,x", "--no-progress"])
    assert exit_info.value.code == 2
    assert "--seeds: expected comma-separated integers" in capsys.readouterr().err
    assert diwbench_main(["compare", "--task", "Outline-Tiny-v0", "--policy", "baseline", "--seeds", "1,1", "--no-progress"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "seeds must be one or more distinct integers" in err and "Traceback" not in err


def test_a_height_view_thresholded_at_the_coverage_level_gives_the_coverage_width():
    coverage = _view(14, 2)
    height = coverage * 0.55 + 0.01  # bead 0.28 mm high, a 5 um film elsewhere (scale 0.5 mm)
    mask = width_feedback.window_mask()
    level = 0.02 / 0.5  # coverage threshold / height scale
    np.testing.assert_allclose(np.asarray(width_feedback.observed_width_mm(height, mask, level)),
                               np.asarray(width_feedback.observed_width_mm(coverage, mask)), rtol=1e-6)
    # unthresholded, the grey levels would not count as rows
    assert float(width_feedback.observed_width_mm(height, mask)[0]) != pytest.approx(14 * PX)


def test_compare_takes_the_env_overrides_a_checkpoint_was_trained_with(tmp_path):
    from diwbench.control.spec import checkpoint_overrides

    def run_dir(name, overrides):
        d = tmp_path / name
        (d / "checkpoints").mkdir(parents=True)
        (d / "config.json").write_text(json.dumps({"hyperparameters": {"env_overrides": overrides}}))
        return str(d)

    a = run_dir("a", {"deposit_view": "height", "split": "train"})
    b = run_dir("b", {"deposit_view": "coverage"})
    assert checkpoint_overrides(["baseline", a]) == {"deposit_view": "height"}  # the split is the caller's
    assert checkpoint_overrides([a, str(tmp_path / "a" / "checkpoints")]) == {"deposit_view": "height"}
    assert checkpoint_overrides(["baseline", "width-feedback:0.5"]) == {}
    with pytest.raises(ValueError, match="different env overrides"):
        checkpoint_overrides([a, b])


def _last(speed_mm_s: float, batch: int = 1) -> np.ndarray:
    return np.broadcast_to(np.asarray(action_for(speed_mm_s)), (batch, 2)).astype(np.float32)


def _speed(action) -> float:
    return 0.2 + (float(action[0]) + 1.0) / 2.0 * 1.8


def test_integral_law_moves_the_last_speed_by_the_width_error_and_holds_it_without_a_bead():
    planned = 14 * PX
    pol = width_feedback.integral_policy(planned, gain=0.5)
    # the ratio is clipped to [0.8, 1.25]; below half the planned width (no bead yet) the speed is held
    for rows, factor in ((14, 1.0), (16, (16 / 14) ** 0.5), (12, (12 / 14) ** 0.5), (20, 1.25 ** 0.5),
                         (8, 0.8 ** 0.5), (6, 1.0), (0, 1.0)):
        a = np.asarray(pol({"pixels/view": _view(rows), "state": _last(0.9)}))[0]
        assert _speed(a) == pytest.approx(0.9 * factor, rel=1e-5), rows
        assert a[1] == 0.0
    a = np.asarray(pol({"pixels/view": _view(14, 3), "state": _last(0.9, 3)}))
    assert a.shape == (3, 2) and a.dtype == np.float32
    with pytest.raises(ValueError, match="observe_action"):
        pol({"pixels/view": _view(14)})
    with pytest.raises(ValueError, match="max_ratio"):
        width_feedback.integral_policy(planned, max_ratio=0.5)
    with pytest.raises(ValueError, match="observe_action"):
        width_feedback.make_integral_policy(type("Env", (), {"task": "outline", "deposit_view": "coverage",
                                                             "observe_action": False})())


def test_integral_law_cancels_a_flow_offset_that_the_proportional_law_only_reduces():
    """On a bead-width plant w = w0 (f v0 / v)^0.48 (the simulator's fit) with a flow factor f =
    0.7, the integral law reaches the planned width; the proportional law stays narrow."""
    planned, v0, f = 14 * PX, 1.2, 0.7
    rows = lambda v: int(round(14 * (f * v0 / v) ** 0.48))  # noqa: E731
    integral = width_feedback.integral_policy(planned, gain=0.5)
    proportional = width_feedback.feedback_policy(v0, planned, gain=0.5)
    v_i = v_p = v0
    for _ in range(40):
        v_i = _speed(np.asarray(integral({"pixels/view": _view(rows(v_i)), "state": _last(v_i)}))[0])
        v_p = _speed(np.asarray(proportional({"pixels/view": _view(rows(v_p))}))[0])
    assert rows(v_i) == 14 and v_i == pytest.approx(f * v0, rel=0.08)
    assert rows(v_p) < 14


def test_path_integral_law_reads_the_near_bead_profile_and_names_a_missing_state():
    import types

    law = width_feedback.path_integral_policy(0.25)
    far = np.full(12 - width_feedback.PATH_NEAR_POINTS, 5.0)  # the law reads the near points only

    def speed(v_last, near_ratio):
        near = np.full(width_feedback.PATH_NEAR_POINTS, near_ratio)
        state = np.concatenate([_last(v_last)[0], near, far])[None].astype(np.float32)
        a = np.asarray(law({"pixels/view": np.zeros((1, 84, 84, 3), np.float32), "state": state}))
        assert a.shape == (1, 2) and a[0, 1] == 0.0
        return _speed(a[0])

    assert speed(1.2, 1.0) == pytest.approx(1.2, rel=1e-5)
    assert speed(1.2, 1.1) == pytest.approx(1.2 * 1.1**0.25, rel=1e-4)  # wider than planned: faster
    assert speed(1.2, 0.9) == pytest.approx(1.2 * 0.9**0.25, rel=1e-4)
    assert speed(1.2, 3.0) == pytest.approx(1.2 * 1.25**0.25, rel=1e-4)  # clipped
    assert speed(1.2, 0.2) == pytest.approx(1.2, rel=1e-5)  # no bead yet: held
    with pytest.raises(ValueError, match="observe_bead"):
        law({"pixels/view": np.zeros((1, 84, 84, 3), np.float32), "state": _last(1.0)})
    env = types.SimpleNamespace(task="outline", deposit_view="coverage", observe_action=True, observe_bead=False,
                                action_history=1)
    with pytest.raises(ValueError, match="observe_action and observe_bead"):
        width_feedback.make_path_integral_policy(env)
    with pytest.raises(ValueError, match="coverage view"):
        width_feedback.make_path_integral_policy(types.SimpleNamespace(
            task="outline", deposit_view="height", coverage_threshold_mm=0.02, height_scale_mm=0.5))
    with pytest.raises(ValueError, match="near must be"):
        width_feedback.path_integral_policy(near=0)
    # by name, on the env the tools make for it: after a reset (no bead) it holds the planned speed
    import jax

    import diwbench
    from diwbench.control.spec import needed_overrides

    env = diwbench.make("Outline-Tiny-Noisy-v0", **needed_overrides(["width-integral-path"]))
    fn, info = parse_policy("width-integral-path:0.3", env)
    assert info == {"policy": "width-integral-path", "gain": 0.3}
    obs = jax.tree_util.tree_map(lambda x: x[None], jax.jit(env.reset_to)(jax.random.PRNGKey(0), 0).obs)
    assert _speed(np.asarray(fn(obs, None))[0]) == pytest.approx(env.planned_speed_mm_s, rel=1e-5)


def test_tools_make_the_env_that_a_controller_needs():
    from diwbench.control.spec import env_overrides_for, needed_overrides

    assert needed_overrides(["baseline", "width-integral-path"]) == {"observe_action": True, "observe_bead": True}
    assert needed_overrides(["baseline", "width-integral:0.3"]) == {"observe_action": True}
    assert needed_overrides(["baseline", "width-feedback"]) == {}
    assert env_overrides_for(["baseline", "width-integral"], {"deposit_view": "height"}) == {
        "observe_action": True, "deposit_view": "height"}
    assert env_overrides_for(["baseline", "constant:1.0,0"]) == {}
    with pytest.raises(ValueError, match="width-integral:GAIN"):
        parse_policy("width-integral:x", None)


def test_the_builtin_table_is_what_the_tools_read():
    from diwbench.control.spec import BUILTINS, POLICY_HELP, is_factory

    assert all(b.form in POLICY_HELP for b in BUILTINS)
    assert is_factory("mypkg.ctrl:make") and not any(is_factory(f"{n}:x") for b in BUILTINS for n in b.names)
    with pytest.raises(ValueError, match="takes no arguments"):
        parse_policy("baseline:1", None)
