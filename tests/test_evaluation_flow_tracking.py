"""flow_tracking (diwbench/evaluation/flow_tracking.py): how much of the flow noise a controller's speed follows."""

import numpy as np
import pytest

from diwbench.evaluation.flow_tracking import flow_tracking


def test_gain_is_the_exponent_of_speed_on_flow_factor_and_ignores_steps_after_the_print():
    rng = np.random.default_rng(0)
    f = np.exp(0.1 * rng.standard_normal((3, 50)))
    level = np.array([[1.0], [1.4], [0.7]])  # each print's own speed level does not count
    v = level * f ** np.array([[1.0], [0.5], [0.0]])
    steps = np.array([50, 30, 40])
    v[1, 30:] = 9.0 * f[1, 30:] ** 3  # after the print finished: must not enter the fit
    t = flow_tracking(v, f, steps)
    np.testing.assert_allclose(t["gain"], [1.0, 0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(t["correlation"], [1.0, 1.0, 0.0], atol=1e-12)
    x = [np.log(f[i, :n]) - np.log(f[i, :n]).mean() for i, n in enumerate(steps)]
    y = [np.log(v[i, :n]) - np.log(v[i, :n]).mean() for i, n in enumerate(steps)]
    pooled = sum(a @ b for a, b in zip(x, y)) / sum(a @ a for a in x)
    assert t["pooled_gain"] == pytest.approx(pooled)
    assert 0.0 < t["pooled_correlation"] < 1.0


def test_noisy_speed_gives_a_gain_below_one_and_a_constant_flow_no_gain():
    rng = np.random.default_rng(1)
    f = np.exp(0.1 * rng.standard_normal((1, 4000)))
    v = 1.3 * f ** 0.7 * np.exp(0.05 * rng.standard_normal((1, 4000)))
    t = flow_tracking(v, f, [4000])
    assert t["gain"][0] == pytest.approx(0.7, abs=0.03) and 0.7 < t["correlation"][0] < 0.95
    flat = flow_tracking(v, np.ones_like(v), [4000])
    assert np.isnan(flat["gain"][0]) and np.isnan(flat["pooled_gain"]) and flat["correlation"][0] == 0.0


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="must be \\(N, T\\) and steps \\(N,\\)"):
        flow_tracking(np.ones((2, 5)), np.ones((2, 4)), [5, 5])



def test_steps_without_flow_are_left_out():
    rng = np.random.default_rng(2)
    f = np.exp(0.1 * rng.standard_normal((1, 40)))
    v = 1.2 * f ** 0.6
    f0 = f.copy()
    f0[0, ::7] = 0.0  # the noise model's floor (min_factor 0): no bead, no log
    t = flow_tracking(v, f0, [40])
    assert t["gain"][0] == pytest.approx(0.6) and np.isfinite(t["pooled_gain"])
