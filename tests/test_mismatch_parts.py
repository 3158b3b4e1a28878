"""The mismatch tool's parts on synthetic inputs (no replay): held-out folds, the fit's linear
algebra and intervals, the choice rule, signatures and maps, the task file it writes."""

import numpy as np
import pytest

from diwbench.mismatch import choose
from diwbench.mismatch.fit import Model, Rows, _broyden, _ls_step, interval
from diwbench.mismatch.library import LIBRARY, effect_names, values_of


class _Rec:
    def __init__(self, T):
        self.T = T


def test_every_step_is_held_out_exactly_once():
    rows = Rows.of([_Rec(25), _Rec(9)], per_step=3, window=4)
    assert rows.M == (25 + 9) * 3
    for i, T in enumerate((25, 9)):
        sel = rows.rec == i
        for t in range(T):
            folds = set(rows.fold[sel & (rows.step == t)])
            assert len(folds) == 1  # a step's blocks are in one fold
        # windows of 4 steps alternate
        assert [int(rows.fold[sel & (rows.step == t)][0]) for t in range(0, T, 4)] == [k % 2 for k in range((T + 3) // 4)]
    assert rows.train(0).sum() + rows.train(1).sum() == rows.M
    assert len(set(rows.window[rows.rec == 0]) & set(rows.window[rows.rec == 1])) == 0  # windows per recording


def test_model_coordinates_bounds_and_values():
    m = Model(("spreading", "bed_tilt"))
    assert m.params == ["spreading_factor", "bed_tilt_x", "bed_tilt_y"] and m.n_params == 3
    assert list(m.log) == [True, False, False]
    theta = np.array([5.0, 0.01, -0.02])
    np.testing.assert_allclose(m.to_theta(m.to_u(theta)), theta)
    lo, hi = m.u_bounds()
    assert lo[0] == pytest.approx(np.log(0.1)) and hi[1] == 0.05
    assert m.values(theta) == values_of(m.names, theta) == {"spreading_factor": 5.0, "bed_tilt_x": 0.01, "bed_tilt_y": -0.02}
    with pytest.raises(ValueError, match="unknown effects \\['flow_gian'\\]"):
        effect_names(["flow_gian"])
    assert all(e.kind in ("flow", "ink", "machine", "measurement") for e in LIBRARY.values())
    assert {e.name for e in LIBRARY.values() if e.kind == "measurement"} == {"camera_offset", "camera_gain"}


def test_the_gauss_newton_step_solves_the_linear_problem_within_bounds():
    rng = np.random.default_rng(0)
    J = rng.standard_normal((200, 2))
    true = np.array([0.3, -0.2])
    r = -J @ true  # r(u) = r0 + J u vanishes at u = true
    du = _ls_step(J, r, np.zeros(2), np.array([-1.0, -1.0]), np.array([1.0, 1.0]), np.ones(200, bool))
    np.testing.assert_allclose(du, true, atol=1e-8)
    du = _ls_step(J, r, np.zeros(2), np.array([-1.0, -0.1]), np.array([1.0, 1.0]), np.ones(200, bool))
    assert du[1] == pytest.approx(-0.1, abs=1e-9)  # held at its bound
    mask = np.zeros(200, bool)
    mask[:100] = True
    du = _ls_step(J, r + np.r_[np.zeros(100), 5 * np.ones(100)], np.zeros(2), -np.ones(2), np.ones(2), mask)
    np.testing.assert_allclose(du, true, atol=1e-8)  # only the training rows count


def test_the_secant_update_reproduces_the_step_it_saw():
    rng = np.random.default_rng(1)
    J = rng.standard_normal((50, 2))
    s = np.array([0.2, -0.1])
    dr = rng.standard_normal(50)
    J2 = _broyden(J, s, dr)
    np.testing.assert_allclose(J2 @ s, dr, atol=1e-12)
    v = np.array([0.1, 0.2])  # orthogonal to s: unchanged there
    np.testing.assert_allclose(J2 @ v, J @ v, atol=1e-12)


def test_the_interval_covers_the_truth_of_a_noisy_linear_fit():
    """A linear model with noise: the 95% interval holds the true parameter about 95% of the time."""
    rng = np.random.default_rng(2)
    m = Model(("flow_gain",))
    rows = Rows.of([_Rec(40)], per_step=10, window=4)
    x = rng.standard_normal(rows.M)
    J = x[:, None]
    hits = 0
    for _ in range(200):
        noise = 0.5 * rng.standard_normal(rows.M)
        err = (x @ noise) / (x @ x)  # the least-squares fit's error
        half = interval(m, np.array([1.0 + err]), J, noise - x * err, rows, [])
        hits += abs(err) <= half[0]
    assert 0.85 <= hits / 200 <= 1.0


def _cand(label, heldout, sim, n_params=1, floor=None):
    return {"label": label, "names": label.split(" + "), "n_params": n_params, "heldout": heldout,
            "signature_similarity": sim, "floor": floor}


def test_the_choice_rule():
    r0, sd, floor = 1.0, 0.01, 0.05
    cands = [choose.qualify(c, r0, sd, floor) for c in (
        _cand("a", 0.08, 0.6), _cand("b", 0.085, 0.95, n_params=2), _cand("c", 0.5, 0.99), _cand("d", 0.2, 0.99))]
    assert [c["beats_chance"] for c in cands] == [True, True, True, True]
    assert [c["reaches_floor"] for c in cands] == [True, True, False, False]
    # a and b fit equally well (within TIE_Z sd): the signature decides, over parsimony
    assert choose.pick(cands, sd)["label"] == "b"
    cands[1]["signature_similarity"] = 0.62  # signatures alike: the simpler one
    assert choose.pick(cands, sd)["label"] == "a"
    # nothing reaches the floor: none named
    assert choose.pick([choose.qualify(_cand("c", 0.5, 0.99), r0, sd, floor)], sd) is None
    # a model's own floor counts where measured
    assert choose.qualify(_cand("e", 0.15, 0.9, floor=0.08), r0, sd, floor)["reaches_floor"]
    assert choose.qualify(_cand("f", 0.095, 0.9, floor=0.01), r0, sd, floor)["reaches_floor"]  # never below the nominal's
    # a pair must beat the best single model too
    assert not choose.qualify(_cand("a + b", 0.079, 0.9, 2), r0, sd, floor, best_single=0.08)["beats_chance"]
    assert not choose.qualify(_cand("a + b", 0.3, 0.9, 2), r0, sd, floor, best_single=0.35)["beats_chance"]  # < 20%
    assert choose.qualify(_cand("a + b", 0.25, 0.9, 2), r0, sd, floor, best_single=0.35)["beats_chance"]
    assert choose.nothing_to_explain(0.09, 0.05, 2.0) and not choose.nothing_to_explain(0.11, 0.05, 2.0)
    assert choose.floor_factor_for(["simulation"]) == 2.0 and choose.floor_factor_for(["simulation", "printer"]) == choose.FLOOR_FACTOR["printer"] > 2.0


def test_signatures_and_the_bed_map():
    from diwbench.mismatch import locate

    n = 400
    rng = np.random.default_rng(3)
    x, y = rng.uniform(0, 6, n), rng.uniform(0, 6, n)
    classes = {k: np.zeros(n, bool) for k in locate.CLASSES}
    classes["low_x"], classes["high_x"] = x < 3, x >= 3
    blocks = locate.BlockFeatures(x=x, y=y, u=np.zeros(n), v=np.zeros(n), age=np.zeros(n), path_dist=np.zeros(n),
                                  masked=np.zeros(n, bool), classes=classes)
    r = np.where(x >= 3, 1.0, -1.0)
    sig = locate.signature(r, blocks)
    k = list(locate.CLASSES)
    assert sig[k.index("high_x")] == 1.0 and sig[k.index("low_x")] == -1.0 and np.isnan(sig[k.index("early")])
    sd = np.ones(len(sig))
    assert locate.signature_similarity(sig, sig, sd) == pytest.approx(1.0)
    assert locate.signature_similarity(-sig, sig, sd) == pytest.approx(-1.0)
    mean, count = locate.bed_map(r, blocks, 6.0, cell_mm=1.0)
    assert mean.shape == (6, 6) and count.sum() == n
    assert np.all(mean[:, 3:] == 1.0) and np.all(mean[:, :3] == -1.0)
    top = locate.regions(mean, count, cell_mm=1.0, top=3, min_views=1)
    assert len(top) == 3 and all(abs(t["residual"]) == 1.0 for t in top)


def test_a_written_task_builds_the_env_with_the_fitted_physics(tmp_path):
    import diwbench
    from diwbench.mismatch.report import read_task, write_task

    result = {"task": "Outline-Tiny-v0", "recordings": ["a.mcap"], "verdict": "named",
              "nominal": {"residual": 0.01, "floor": 1e-4, "floor_threshold": 2e-4},
              "model": {"label": "pressure_lag + camera_gain", "names": ["pressure_lag", "camera_gain"],
                        "params": {"pressure_lag_s": 0.8, "camera_gain": 0.9, "camera_bias": 0.01},
                        "ci": {"pressure_lag_s": 0.1, "camera_gain": 0.02, "camera_bias": 0.01}, "heldout": 3e-4,
                        "floor": 1e-4}}
    spec = write_task(result, str(tmp_path / "fitted.toml"))
    assert spec["effects"] == {"pressure_lag_s": 0.8, "camera_gain": 0.9, "camera_bias": 0.01}
    base, overrides = read_task(str(tmp_path / "fitted.toml"))
    assert base == "Outline-Tiny-v0" and overrides == {"effects": spec["effects"]}
    env = diwbench.make(base, **overrides)
    assert env.effect_values == spec["effects"] and env.describe()["effects"] == spec["effects"]
    (tmp_path / "bad.toml").write_text("[A]\nx = 1\n[B]\ny = 2\n")
    with pytest.raises(ValueError, match="bad.toml: a task file holds one task table"):
        read_task(str(tmp_path / "bad.toml"))
