"""Our numpy Burg estimator (diwbench.noise.burg) against statsmodels' reference."""

import os
from pathlib import Path

import numpy as np
import pytest
from statsmodels.regression.linear_model import burg as sm_burg

from diwbench.noise.burg import burg, lpc_polynomial, prediction_residual


def _shared_csv() -> Path:
    base = os.environ.get("DIWBENCH_SHARED_DATA")
    root = Path(base) if base else Path(__file__).resolve().parents[1].parent / "shared" / "data"
    return root / "measured_widths.csv"


def _ar_series(coefs, n, seed, mean=0.0):
    rng = np.random.default_rng(seed)
    p = len(coefs)
    x = np.zeros(n + 200)
    e = rng.standard_normal(n + 200)
    for t in range(p, n + 200):
        x[t] = np.dot(coefs, x[t - p : t][::-1]) + e[t]
    return x[200:] + mean


@pytest.mark.parametrize(
    "coefs,order",
    [([0.8], 1), ([0.5, -0.3], 2), ([0.74, 0.01, 0.1], 3), ([1.3, -0.48, -0.2, 0.05], 4), ([0.6, 0.2, -0.1], 6)],
)
@pytest.mark.parametrize("demean", [True, False])
def test_matches_statsmodels_on_random_ar_data(coefs, order, demean):
    x = _ar_series(coefs, 400, seed=order, mean=3.0)
    ours = burg(x, order, demean=demean)
    ref_ar, ref_s2 = sm_burg(x, order, demean=demean)
    np.testing.assert_allclose(ours.ar, ref_ar, rtol=0, atol=1e-6)
    assert abs(ours.sigma2 - ref_s2) <= 1e-6 * max(1.0, abs(ref_s2))
    assert ours.ar.shape == (order,) and ours.reflection.shape == (order,)


def test_recovers_true_coefficients_on_long_series():
    true = np.array([0.74, 0.01, 0.1])
    x = _ar_series(true, 20000, seed=7)
    fit = burg(x, 3)
    np.testing.assert_allclose(fit.ar, true, atol=0.03)
    assert abs(fit.sigma2 - 1.0) < 0.05


@pytest.mark.skipif(not _shared_csv().is_file(), reason="shared measured_widths.csv not present")
def test_matches_statsmodels_on_measured_series():
    data = np.loadtxt(_shared_csv(), delimiter=",", skiprows=1)
    widths = data[:, 2]
    x = (widths - widths.mean()) / 12.0
    for order in (1, 3, 5):
        ours = burg(x, order)
        ref_ar, ref_s2 = sm_burg(x, order)
        np.testing.assert_allclose(ours.ar, ref_ar, rtol=0, atol=1e-6)
        assert abs(ours.sigma2 - ref_s2) <= 1e-6


def test_residual_and_polynomial_conventions():
    x = _ar_series([0.5, -0.3], 300, seed=3)
    fit = burg(x, 2, demean=False)
    e = prediction_residual(x, fit.ar)
    assert e.shape == (298,)
    np.testing.assert_allclose(e, x[2:] - fit.ar[0] * x[1:-1] - fit.ar[1] * x[:-2])
    np.testing.assert_allclose(lpc_polynomial(fit.ar), [1.0, -fit.ar[0], -fit.ar[1]])
    # the whitened series has much less lag-1 correlation than the input
    assert abs(np.corrcoef(e[1:], e[:-1])[0, 1]) < 0.15 < abs(np.corrcoef(x[1:], x[:-1])[0, 1])


@pytest.mark.parametrize("bad", [0, -2, 2.5, True])
def test_bad_order_raises_naming_order(bad):
    with pytest.raises(ValueError, match="order"):
        burg(np.arange(10.0) % 3, bad)


def test_bad_series_raises_naming_x():
    with pytest.raises(ValueError, match="x"):
        burg(np.ones((4, 4)), 1)
    with pytest.raises(ValueError, match="x"):
        burg(np.full(20, 5.0), 2)
    with pytest.raises(ValueError, match="order"):
        burg(np.arange(5.0), 4)
