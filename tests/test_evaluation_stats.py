"""diwbench.evaluation.stats and .plots on synthetic numbers with known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from diwbench.evaluation.plots import plot_improvement, plot_improvement_by_seed
from diwbench.evaluation.stats import paired_improvement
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
