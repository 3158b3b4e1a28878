"""Burg's method for autoregressive (AR) / linear-predictive-coding (LPC) coefficients.

A small, dependency-free (numpy) implementation used offline by :mod:`diwbench.noise.fit`.
It follows the conventions of ``statsmodels.regression.linear_model.burg`` so the two can be
compared directly (``tests/test_noise_burg.py``):

* the model is ``x[t] = sum_k ar[k] * x[t-1-k] + e[t]`` (``ar[0]`` multiplies lag 1);
* ``sigma2`` is the mean forward/backward prediction-error power at the final order,
  ``(sum f_p^2 + sum b_p^2) / (2 (N - p))``;
* ``demean=True`` subtracts the sample mean first.

The LPC polynomial (librosa / MATLAB ``arburg`` convention) is ``[1, -ar[0], ..., -ar[p-1]]``.
Units: the coefficients are dimensionless; ``sigma2`` has the squared units of ``x``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BurgResult", "burg", "lpc_polynomial", "prediction_residual"]


@dataclass(frozen=True)
class BurgResult:
    """Result of :func:`burg`.

    ar: (p,) AR coefficients, ``x[t] = sum_k ar[k] x[t-1-k] + e[t]``.
    sigma2: residual (innovation) variance estimate, units of ``x`` squared.
    reflection: (p,) reflection coefficients (partial autocorrelations) for orders 1..p,
        with the statsmodels sign (positive for positive lag-1 correlation).
    sigma2_path: (p + 1,) error-power estimate for orders 0..p.
    """

    ar: np.ndarray
    sigma2: float
    reflection: np.ndarray
    sigma2_path: np.ndarray


def burg(x, order: int = 1, demean: bool = True) -> BurgResult:
    """Fit an AR(``order``) model to the 1-D series ``x`` with Burg's lattice recursion.

    Raises ValueError (naming ``order`` or ``x``) for an order < 1, an order >= len(x) - 1,
    a series that is not 1-D, not finite, or constant.
    """
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise ValueError(f"order must be an integer >= 1, got {order!r}")
    order = int(order)
    if order < 1:
        raise ValueError(f"order must be an integer >= 1, got {order}")
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"x must be a 1-D series, got shape {x.shape}")
    n = x.shape[0]
    if order >= n - 1:
        raise ValueError(f"order must be < len(x) - 1 = {n - 1}, got {order}")
    if not np.all(np.isfinite(x)):
        raise ValueError("x must be finite")
    if demean:
        x = x - x.mean()
    if not np.any(x):
        raise ValueError("x must not be constant (zero power)")

    f = x.copy()  # forward prediction errors
    b = x.copy()  # backward prediction errors
    a = np.zeros(0)  # AR coefficients of the current order (statsmodels sign)
    refl = np.zeros(order)
    path = np.zeros(order + 1)
    path[0] = x.dot(x) / n
    for m in range(1, order + 1):
        fm = f[m:]  # forward errors e_f[t], t = m .. n-1
        bm = b[m - 1 : -1]  # backward errors e_b[t-1]
        den = fm.dot(fm) + bm.dot(bm)
        k = 2.0 * fm.dot(bm) / den
        refl[m - 1] = k
        # Levinson update of the predictor: a_m[j] = a_{m-1}[j] - k a_{m-1}[m-2-j], a_m[m-1] = k
        a = np.concatenate([a - k * a[::-1], [k]])
        f_new = fm - k * bm
        b_new = bm - k * fm
        f[m:] = f_new
        b[m:] = b_new
        path[m] = (f_new.dot(f_new) + b_new.dot(b_new)) / (2.0 * (n - m))
    return BurgResult(ar=a, sigma2=float(path[-1]), reflection=refl, sigma2_path=path)


def lpc_polynomial(ar) -> np.ndarray:
    """LPC (whitening) polynomial ``A(z) = 1 - sum_k ar[k] z^-(k+1)`` as ``[1, -ar...]``."""
    return np.concatenate([[1.0], -np.asarray(ar, dtype=np.float64)])


def prediction_residual(x, ar) -> np.ndarray:
    """One-step prediction errors ``e[t] = x[t] - sum_k ar[k] x[t-1-k]`` for t = p .. N-1.

    Only the fully-predicted samples are returned (length N - p); no zero start-up state.
    """
    x = np.asarray(x, dtype=np.float64)
    ar = np.asarray(ar, dtype=np.float64)
    p = ar.shape[0]
    n = x.shape[0]
    pred = np.zeros(n - p)
    for k in range(p):
        pred += ar[k] * x[p - 1 - k : n - 1 - k]
    return x[p:] - pred
