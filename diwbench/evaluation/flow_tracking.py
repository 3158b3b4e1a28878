"""How much of the flow noise a controller's speed follows: the slope of log speed on log flow
factor over a print (1 for the flow oracle, 0 for a constant speed)."""

from __future__ import annotations

import numpy as np


def flow_tracking(speed_mm_s, flow_factor, steps) -> dict[str, np.ndarray | float]:
    """How much of the flow noise a controller's speed follows. A bead's volume per mm is
    flow / speed, so a speed of c * (flow factor) cancels the noise: log speed rises one for
    one with log factor. Per print i, over its first steps[i] steps (those with flow), the
    least-squares slope of log speed on log factor ("gain" (N,): 1 for the flow oracle, 0 for
    a constant speed) and
    their correlation ("correlation" (N,)); "pooled_gain" and "pooled_correlation" fit all
    prints at once with each print's means removed (so a slice's own speed level does not
    count). speed_mm_s, flow_factor: (N, T) per step (`print_slices`); steps: (N,) ints."""
    v, f = np.asarray(speed_mm_s, np.float64), np.asarray(flow_factor, np.float64)
    n = np.asarray(steps).reshape(-1)
    if v.shape != f.shape or v.ndim != 2 or n.shape != (v.shape[0],):
        raise ValueError(f"speed_mm_s and flow_factor must be (N, T) and steps (N,), got {v.shape}, {f.shape}, {n.shape}")
    # steps without flow (a factor at the noise model's floor of 0) lay no bead: left out of the fit
    mask = (np.arange(v.shape[1])[None, :] < n[:, None]) & (f > 0) & (v > 0)
    count = np.maximum(mask.sum(axis=1, keepdims=True), 1)
    x, y = np.log(np.where(mask, f, 1.0)), np.log(np.where(mask, v, 1.0))
    x = np.where(mask, x - (x * mask).sum(axis=1, keepdims=True) / count, 0.0)
    y = np.where(mask, y - (y * mask).sum(axis=1, keepdims=True) / count, 0.0)
    sxx, syy, sxy = (x * x).sum(axis=1), (y * y).sum(axis=1), (x * y).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        gain = np.where(sxx > 0, sxy / sxx, np.nan)
        corr = np.where((sxx > 0) & (syy > 0), sxy / np.sqrt(sxx * syy), 0.0)
        pooled_gain = float(sxy.sum() / sxx.sum()) if sxx.sum() > 0 else float("nan")
        pooled_corr = float(sxy.sum() / np.sqrt(sxx.sum() * syy.sum())) if sxx.sum() * syy.sum() > 0 else 0.0
    return {"gain": gain, "correlation": corr, "pooled_gain": pooled_gain, "pooled_correlation": pooled_corr}


def flow_tracking_summary(results: dict[str, np.ndarray]) -> dict[str, float | list]:
    """`flow_tracking` of one controller's `print_slices` results, JSON-ready: the pooled gain
    and correlation, and the per-print gain as a list (None where the factor never varied)."""
    t = flow_tracking(results["speed_mm_s"], results["flow_factor"], results["steps"])
    return {"pooled_gain": t["pooled_gain"], "pooled_correlation": t["pooled_correlation"],
            "gain": [None if not np.isfinite(g) else float(g) for g in t["gain"]]}
