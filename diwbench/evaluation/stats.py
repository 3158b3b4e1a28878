"""Statistics of a paired comparison of two controllers over the same slices.

Each slice is printed by the baseline (constant path planner) and by the controller under the
same flow-noise draws, so the per-slice results are paired; the paper (Piovarci et al. 2022)
reports the per-slice improvement of the average offset, baseline minus controller, in mm
(positive: the controller printed closer to the target).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np


def paired_improvement(baseline: Sequence[float], policy: Sequence[float]) -> dict[str, Any]:
    """Statistics of improvement = baseline - policy over paired slices (lower is better).

    baseline, policy: per-slice values (n,), e.g. average offset in mm, same slice order.
    Returns mean/median/std of the improvement, the fraction of slices improved (strictly),
    both means, and the paired t-test (scipy.stats.ttest_rel): t, two-sided p, and the
    one-sided p of "the policy is lower than the baseline". Undefined entries (n < 2, or
    every difference equal) are NaN.
    """
    from scipy import stats

    b = np.asarray(baseline, dtype=np.float64).reshape(-1)
    p = np.asarray(policy, dtype=np.float64).reshape(-1)
    if b.shape != p.shape:
        raise ValueError(f"baseline and policy must have the same number of slices, got {b.size} and {p.size}")
    if b.size == 0:
        raise ValueError("baseline and policy are empty: need at least one slice")
    if not (np.all(np.isfinite(b)) and np.all(np.isfinite(p))):
        raise ValueError("baseline and policy must be finite")
    d = b - p
    n = int(d.size)
    nan = float("nan")
    if n >= 2 and np.ptp(d) > 0:
        two = stats.ttest_rel(b, p)
        one = stats.ttest_rel(b, p, alternative="greater")
        t, p_two, p_one = float(two.statistic), float(two.pvalue), float(one.pvalue)
    else:
        t = p_two = p_one = nan
    return {
        "n": n,
        "mean_baseline": float(b.mean()),
        "mean_policy": float(p.mean()),
        "mean_improvement": float(d.mean()),
        "median_improvement": float(np.median(d)),
        "std_improvement": float(d.std(ddof=1)) if n >= 2 else nan,
        "fraction_improved": float(np.mean(d > 0)),
        "t": t,
        "df": n - 1,
        "p_two_sided": p_two,
        "p_one_sided": p_one,
    }


def summary_title(prefix: str, stats: dict[str, Any]) -> str:
    """A plot title: `prefix`, the mean improvement (mm) and, where defined, the one-sided p."""
    p_one = stats["p_one_sided"]
    return (f"{prefix}, mean {stats['mean_improvement']:+.4f} mm"
            + (f", one-sided p {p_one:.3g}" if math.isfinite(p_one) else ""))


def summary_line(stats: dict[str, Any]) -> str:
    """'mean improvement +x mm, k/n slices improved, one-sided p y' of `paired_improvement`."""
    return (f"mean improvement {stats['mean_improvement']:+.4f} mm, "
            f"{round(stats['fraction_improved'] * stats['n'])}/{stats['n']} slices improved, "
            f"one-sided p {stats['p_one_sided']:.3g}")


def paired_slices(reference: dict[str, Any], policy: dict[str, Any], names: tuple[str, str] = ("reference", "policy"),
                  metrics: Sequence[str] = ("average_offset_mm", "under_mm", "over_mm", "steps")):
    """(paired_improvement stats, improvement per slice (n,), the JSON "slices" table) of two
    controllers' per-slice results (dicts of (n,) arrays, paired by index); the table holds
    slice_index, improvement_mm and, per side, NAME_METRIC lists."""
    ref, pol = np.asarray(reference["average_offset_mm"]), np.asarray(policy["average_offset_mm"])
    improvement = ref - pol
    table = {"slice_index": list(range(len(ref))), "improvement_mm": improvement.tolist(),
             **{f"{name}_{m}": np.asarray(d[m]).tolist() for name, d in zip(names, (reference, policy)) for m in metrics}}
    return paired_improvement(ref, pol), improvement, table
