"""Where a print deposited too little or too much: the signed local width error along the path,
and its distribution (the paper's under- and over-deposition histograms).

The planned print path is sampled every 0.315 mm (one control step) along its print segments.
Every bed pixel that is target or covered, and lies within `reach_mm` of the path, belongs to
its nearest sample. A sample's error is (covered pixels - target pixels) x pixel area /
spacing: how much wider (> 0, over-deposition) or narrower (< 0, under-deposition) than the
target the deposit is there, in um. Summed over the samples it is the print's over - under
area; its spread is how unevenly the controller laid the bead, which the average offset (a sum
of absolute errors) does not tell apart from a uniform bias.

Host-side numpy and scipy (a k-d tree for the nearest sample), on final deposits.
"""

from __future__ import annotations

from typing import Any

import numpy as np

SPACING_MM = 0.315


def path_samples(seg_start, seg_end, seg_kind, n_segments: int, spacing_mm: float = SPACING_MM) -> np.ndarray:
    """(M, 2) points every `spacing_mm` along the print segments (kind 0) of one slice's path,
    mm, each segment's midpoints of its pieces."""
    from diwbench.geometry.paths import SEG_PRINT

    start = np.asarray(seg_start, np.float64)[:n_segments]
    end = np.asarray(seg_end, np.float64)[:n_segments]
    keep = np.asarray(seg_kind)[:n_segments] == SEG_PRINT
    points = []
    for a, b in zip(start[keep], end[keep]):
        length = float(np.hypot(*(b - a)))
        if length <= 0:
            continue
        k = max(1, int(round(length / spacing_mm)))
        t = (np.arange(k) + 0.5) / k
        points.append(a + t[:, None] * (b - a))
    return np.concatenate(points) if points else np.zeros((0, 2))


def local_width_error_um(covered, target, samples, bed_size_mm: float, reach_mm: float = 0.9,
                         spacing_mm: float = SPACING_MM) -> np.ndarray:
    """(M,) signed width error (um) at each path sample (module doc). covered, target: (R, R)
    bool images indexed [iy, ix] of one print; samples: (M, 2) mm (`path_samples`)."""
    from scipy.spatial import cKDTree

    covered, target = np.asarray(covered, bool), np.asarray(target, bool)
    if covered.shape != target.shape or covered.ndim != 2:
        raise ValueError(f"covered and target must be (R, R) images of one shape, got {covered.shape}, {target.shape}")
    samples = np.asarray(samples, np.float64).reshape(-1, 2)
    if len(samples) == 0:
        return np.zeros(0)
    cell = bed_size_mm / covered.shape[0]
    iy, ix = np.nonzero(covered | target)
    xy = np.stack([(ix + 0.5) * cell, (iy + 0.5) * cell], axis=1)
    dist, owner = cKDTree(samples).query(xy, distance_upper_bound=reach_mm)
    inside = np.isfinite(dist)
    sign = covered[iy, ix].astype(np.float64) - target[iy, ix].astype(np.float64)
    net = np.bincount(owner[inside], weights=sign[inside], minlength=len(samples))
    return 1000.0 * net * cell * cell / spacing_mm


def distribution(errors_um) -> dict[str, Any]:
    """Summary of signed width errors (um): n, mean, std, skewness (Fisher-Pearson, bias
    corrected where n >= 3), the under- and over-deposited shares, and a histogram on fixed
    10 um bins from -500 to 500 um (values beyond go to the end bins)."""
    from scipy import stats

    e = np.asarray(errors_um, np.float64).reshape(-1)
    e = e[np.isfinite(e)]
    edges = np.arange(-500.0, 501.0, 10.0)
    counts, _ = np.histogram(np.clip(e, edges[0], edges[-1]), bins=edges)
    n = int(e.size)
    return {
        "n": n,
        "mean_um": float(e.mean()) if n else float("nan"),
        "std_um": float(e.std(ddof=1)) if n >= 2 else float("nan"),
        "skewness": float(stats.skew(e, bias=False)) if n >= 3 and np.ptp(e) > 0 else float("nan"),
        "under_share": float(np.mean(e < 0)) if n else float("nan"),
        "over_share": float(np.mean(e > 0)) if n else float("nan"),
        "bin_edges_um": edges.tolist(),
        "counts": counts.tolist(),
    }


def print_errors_um(results: dict[str, np.ndarray], env, rows=None) -> list[np.ndarray]:
    """The local width errors (um) of each print of `print_slices(..., keep_deposit=True)`
    results (rows: which of them; default all), on the env's slices and coverage threshold."""
    slices = env.slices
    covered_all = np.asarray(results["deposit"]) > env.coverage_threshold_mm
    targets = np.asarray(results["target"])
    out = []
    for i in range(len(covered_all)) if rows is None else rows:
        s = int(results["slice_index"][i])
        samples = path_samples(slices.seg_start[s], slices.seg_end[s], slices.seg_kind[s], int(slices.n_segments[s]))
        out.append(local_width_error_um(covered_all[i], targets[i], samples, slices.bed_size_mm))
    return out
