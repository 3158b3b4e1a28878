"""diwbench.evaluation.stats and .plots on synthetic numbers with known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from diwbench.evaluation.plots import plot_deposition_histograms, plot_improvement, plot_improvement_by_seed
from diwbench.evaluation.stats import compare_configurations, holm, paired_improvement
from diwbench.jsonio import json_safe


def test_known_paired_t():
    # differences d = [0.5, 0.5, 1.0, 0.5]: mean 0.625, sd 0.25, n 4 -> t = 0.625 / (0.25 / 2) = 5
    baseline = [1.0, 2.0, 3.0, 4.0]
    policy = [0.5, 1.5, 2.0, 3.5]
    s = paired_improvement(baseline, policy)
    assert s["n"] == 4 and s["df"] == 3
    assert s["mean_improvement"] == pytest.approx(0.625)
    assert s["median_improvement"] == pytest.approx(0.5)
    assert s["std_improvement"] == pytest.approx(0.25)
    assert s["t"] == pytest.approx(5.0)
    # Student t with 3 dof: P(T > 5) = 0.0076962..., two-sided 0.0153924...
    assert s["p_one_sided"] == pytest.approx(0.007696219, rel=1e-6)
    assert s["p_two_sided"] == pytest.approx(0.015392438, rel=1e-6)
    assert s["fraction_improved"] == 1.0
    assert s["mean_baseline"] == pytest.approx(2.5) and s["mean_policy"] == pytest.approx(1.875)


def test_worse_policy_has_negative_t_and_large_one_sided_p():
    s = paired_improvement([0.5, 1.5, 2.0, 3.5], [1.0, 2.0, 3.0, 4.0])
    assert s["t"] == pytest.approx(-5.0)
    assert s["mean_improvement"] == pytest.approx(-0.625)
    assert s["p_one_sided"] == pytest.approx(1 - 0.007696219, rel=1e-6)
    assert s["fraction_improved"] == 0.0


def test_mixed_and_fraction():
    s = paired_improvement([1, 1, 1, 1, 1], [0.9, 1.1, 0.8, 1.0, 0.7])
    assert s["fraction_improved"] == pytest.approx(3 / 5)  # a tie is not an improvement
    assert s["mean_improvement"] == pytest.approx(0.1)


def test_degenerate_cases_are_nan_and_json_safe():
    one = paired_improvement([1.0], [0.5])
    assert one["n"] == 1 and one["mean_improvement"] == 0.5
    assert math.isnan(one["t"]) and math.isnan(one["std_improvement"])
    same = paired_improvement([1.0, 2.0], [0.5, 1.5])  # every difference 0.5: no variance
    assert math.isnan(same["t"]) and same["fraction_improved"] == 1.0
    text = json.dumps(json_safe({"a": same, "b": np.float32(2.0), "c": np.arange(2)}), allow_nan=False)
    assert '"t": null' in text


def test_bad_inputs():
    with pytest.raises(ValueError, match="same number"):
        paired_improvement([1, 2, 3], [1, 2])
    with pytest.raises(ValueError, match="empty"):
        paired_improvement([], [])
    with pytest.raises(ValueError, match="finite"):
        paired_improvement([1.0, float("nan")], [1.0, 2.0])


def test_plot_improvement(tmp_path):
    path = tmp_path / "bars.png"
    plot_improvement([0.1, -0.05, 0.02], str(path), title="t", labels=["a", "b", "c"])
    assert path.stat().st_size > 1000


def test_plot_improvement_by_seed(tmp_path):
    d = np.array([[0.01, -0.02, 0.0], [0.03, 0.01, -0.01]])
    plot_improvement_by_seed(d, [0, 7], str(tmp_path / "seeds.png"), title="t")
    assert (tmp_path / "seeds.png").stat().st_size > 3_000
    with pytest.raises(ValueError, match=r"n_rows=3, n_slices\), one row per seed"):
        plot_improvement_by_seed(d, [0, 1, 2], str(tmp_path / "bad.png"))
    plot_improvement_by_seed(d, [1.1, 1.27], str(tmp_path / "speeds.png"), row_name="v (mm/s)")
    assert (tmp_path / "speeds.png").stat().st_size > 3_000


# a family of comparisons: Holm's correction and the ablation table ------------------------------

def test_holm_on_a_known_example():
    # p = [0.01, 0.04, 0.03, 0.005], m = 4. Sorted: 0.005, 0.01, 0.03, 0.04, times 4, 3, 2, 1:
    # 0.02, 0.03, 0.06, 0.04; the running maximum 0.02, 0.03, 0.06, 0.06. In the input order:
    p = [0.01, 0.04, 0.03, 0.005]
    h = holm(p, alpha=0.05)
    assert h["m"] == 4 and h["alpha"] == 0.05
    np.testing.assert_allclose(h["p_adjusted"], [0.03, 0.06, 0.06, 0.02], rtol=1e-12)
    # Bonferroni (p < 0.05 / 4) would reject only 0.005; Holm steps down to 0.01 (< 0.05 / 3), stops at 0.03
    assert h["reject"] == [True, False, False, True]
    assert holm(p, alpha=0.01)["reject"] == [False, False, False, False]  # 4 x 0.005 > 0.01
    multitest = pytest.importorskip("statsmodels.stats.multitest")
    reject, adjusted, _, _ = multitest.multipletests(p, alpha=0.05, method="holm")
    np.testing.assert_allclose(h["p_adjusted"], adjusted, rtol=1e-12)
    assert h["reject"] == reject.tolist()


def test_holm_caps_at_one_keeps_nan_in_the_family_and_checks_its_inputs():
    h = holm([0.6, 0.5, float("nan")])
    np.testing.assert_allclose(h["p_adjusted"][:2], [1.0, 1.0])  # min(1, 3 x 0.5), then the running max
    assert math.isnan(h["p_adjusted"][2]) and h["reject"] == [False, False, False]
    assert holm([0.01, float("nan")])["p_adjusted"][0] == pytest.approx(0.02)  # m counts the NaN
    assert holm([])["p_adjusted"] == []
    with pytest.raises(ValueError, match=r"p_values must lie in \[0, 1\]"):
        holm([0.5, 1.5])
    with pytest.raises(ValueError, match=r"alpha must be a number in \(0, 1\)"):
        holm([0.5], alpha=0)


def test_compare_configurations_tests_the_full_controller_against_each_ablation():
    rng = np.random.default_rng(0)
    planner_noise = rng.normal(0.0, 0.02, 40)  # shared by every configuration (the same prints)
    full = 0.010 + planner_noise + rng.normal(0.0, 0.002, 40)
    close = full - 0.0001 + rng.normal(0.0, 0.002, 40)  # about as good as the full controller
    worse = full - 0.005 + rng.normal(0.0, 0.002, 40)
    t = compare_configurations({"full": full, "close": close, "worse": worse}, "full")
    rows = {r["name"]: r for r in t["rows"]}
    assert [r["name"] for r in t["rows"]] == ["full", "close", "worse"] and t["m"] == 2 and t["n"] == 40
    assert rows["full"]["mean_mm"] == pytest.approx(full.mean()) and rows["full"]["std_mm"] == pytest.approx(full.std(ddof=1))
    assert "p" not in rows["full"]
    from scipy import stats

    for name, a in (("close", close), ("worse", worse)):
        ref = stats.ttest_rel(full, a)  # the same test, by scipy's paired t
        assert rows[name]["t"] == pytest.approx(ref.statistic) and rows[name]["p"] == pytest.approx(ref.pvalue)
        assert rows[name]["difference_mm"] == pytest.approx(full.mean() - a.mean())
    assert rows["worse"]["reject"] and not rows["close"]["reject"]
    adjusted = holm([rows["close"]["p"], rows["worse"]["p"]])["p_adjusted"]
    assert [rows["close"]["p_holm"], rows["worse"]["p_holm"]] == adjusted
    one = compare_configurations({"full": full, "worse": worse}, "full", alternative="greater")
    assert one["rows"][1]["p"] == pytest.approx(stats.ttest_rel(full, worse, alternative="greater").pvalue)
    # per print: (draws, slices) arrays pair by index as well
    grid = compare_configurations({"full": full.reshape(4, 10), "worse": worse.reshape(4, 10)}, "full")
    assert grid["rows"][1]["p"] == pytest.approx(t["rows"][2]["p"])


def test_compare_configurations_names_what_is_wrong():
    with pytest.raises(ValueError, match="full: 'all' is not one of the configurations"):
        compare_configurations({"full": [0.1, 0.2]}, "all")
    with pytest.raises(ValueError, match="of one shape"):
        compare_configurations({"full": [0.1, 0.2], "no-bed": [0.1]}, "full")
    with pytest.raises(ValueError, match="'no-bed': its improvements must be finite"):
        compare_configurations({"full": [0.1, 0.2], "no-bed": [0.1, float("nan")]}, "full")
    with pytest.raises(ValueError, match="alternative must be"):
        compare_configurations({"full": [0.1, 0.2]}, "full", alternative="less")


def test_plot_deposition_histograms(tmp_path):
    rng = np.random.default_rng(0)
    panels = [{"name": f"slice {i}", "planner": rng.normal(-40, 80, 300), "policy": rng.normal(0, 40, 300)}
              for i in range(3)]
    plot_deposition_histograms(panels, str(tmp_path / "hist.png"), title="t")
    assert (tmp_path / "hist.png").stat().st_size > 5_000
    with pytest.raises(ValueError, match=r"lacks \['policy'\]"):
        plot_deposition_histograms([{"name": "a", "planner": [1.0]}], str(tmp_path / "bad.png"))
    with pytest.raises(ValueError, match="at least one exemplar slice"):
        plot_deposition_histograms([], str(tmp_path / "bad.png"))
