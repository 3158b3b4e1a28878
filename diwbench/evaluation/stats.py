"""Statistics of a paired comparison of two controllers over the same slices, and of a family
of such comparisons (Holm's correction; the ablation table of `compare_configurations`).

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


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50% of `values` (the values between the 25th
    and 75th percentiles, ends weighted by their share as in Agarwal et al. 2021)."""
    from scipy import stats

    v = np.asarray(values, np.float64).reshape(-1)
    if v.size == 0:
        raise ValueError("iqm: expected at least one value")
    return float(stats.trim_mean(v, 0.25))


def bootstrap_ci(values, statistic=np.mean, level: float = 0.95, n_resamples: int = 10_000,
                 seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of `statistic` over `values` (resampled with replacement,
    `n_resamples` times, from a fixed seed: the same numbers give the same interval)."""
    v = np.asarray(values, np.float64).reshape(-1)
    if v.size == 0:
        raise ValueError("bootstrap_ci: expected at least one value")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, v.size, size=(n_resamples, v.size))
    stats_ = np.apply_along_axis(statistic, 1, v[draws])
    lo, hi = np.quantile(stats_, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return float(lo), float(hi)


def suite_score(reference, policy) -> dict[str, Any]:
    """The benchmark's score of a policy against the reference (the path planner) on a suite,
    from per-print values of a metric where lower is better (average offset, mm), each (n_draws,
    n_slices), paired by index (the same flow-noise draw of the same slice).

    The score is the mean improvement (reference - policy) over every print, with a bootstrap
    95% interval that resamples slices (a slice's draws stay together), the interquartile mean
    of the per-slice improvement (mean over draws), the fraction of slices improved on average
    and of prints improved, the paired t-test over slices (per-slice means) and over prints, and
    the per-draw counts of slices improved."""
    ref = np.asarray(reference, np.float64)
    pol = np.asarray(policy, np.float64)
    if ref.ndim == 1:
        ref, pol = ref[None], pol[None]
    if ref.shape != pol.shape or ref.ndim != 2 or ref.size == 0:
        raise ValueError(f"reference and policy must be (n_draws, n_slices) of one shape, got {ref.shape}, {pol.shape}")
    d = ref - pol
    per_slice = d.mean(axis=0)
    rng_ci = bootstrap_ci(per_slice) if per_slice.size >= 2 else (float("nan"), float("nan"))
    by_slice = paired_improvement(ref.mean(axis=0), pol.mean(axis=0))
    by_print = paired_improvement(ref.reshape(-1), pol.reshape(-1))
    return {
        "score": float(d.mean()),
        "score_ci95": list(rng_ci),
        "iqm": iqm(per_slice),
        "n_slices": int(d.shape[1]), "n_draws": int(d.shape[0]),
        "fraction_slices_improved": float(np.mean(per_slice > 0)),
        "fraction_prints_improved": float(np.mean(d > 0)),
        "slices_improved_per_draw": [int(np.sum(row > 0)) for row in d],
        "mean_reference": float(ref.mean()), "mean_policy": float(pol.mean()),
        "t_test_slices": {k: by_slice[k] for k in ("t", "df", "p_two_sided", "p_one_sided")},
        "t_test_prints": {k: by_print[k] for k in ("t", "df", "p_two_sided", "p_one_sided")},
        "per_slice_improvement": per_slice.tolist(),
    }


def holm(p_values: Sequence[float], alpha: float = 0.05) -> dict[str, Any]:
    """Holm-Bonferroni step-down correction of a family of m p-values.

    With the p-values sorted ascending, p_(1) <= ... <= p_(m), the adjusted value of the i-th is
    max over j <= i of min(1, (m - j + 1) p_(j)) (Holm 1979); a hypothesis is rejected where its
    adjusted p is <= alpha, which holds the family-wise error rate at alpha. A NaN p-value (an
    undefined test) counts in m, is never rejected and gets a NaN adjusted value.

    Returns {"alpha", "m", "p_adjusted": [m] in the input order, "reject": [m] bools}.
    """
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not 0.0 < float(alpha) < 1.0:
        raise ValueError(f"alpha must be a number in (0, 1), got {alpha!r}")
    p = np.asarray(p_values, np.float64).reshape(-1)
    finite = ~np.isnan(p)
    if np.any((p[finite] < 0.0) | (p[finite] > 1.0)):
        raise ValueError(f"p_values must lie in [0, 1] (or be NaN), got {p.tolist()}")
    m = int(p.size)
    adjusted = np.full(m, np.nan)
    order = np.argsort(np.where(finite, p, np.inf), kind="stable")[: int(finite.sum())]
    if order.size:
        scaled = np.minimum(1.0, (m - np.arange(order.size)) * p[order])
        adjusted[order] = np.maximum.accumulate(scaled)
    reject = finite & (np.nan_to_num(adjusted, nan=np.inf) <= float(alpha))
    return {"alpha": float(alpha), "m": m, "p_adjusted": adjusted.tolist(), "reject": reject.tolist()}


def compare_configurations(improvements: dict[str, Any], full: str, alpha: float = 0.05,
                           alternative: str = "two-sided") -> dict[str, Any]:
    """The paper's Table 1 form: each configuration's improvement over the planner, and the
    full controller tested against each other one (its ablations), Holm-corrected as a family.

    improvements: {configuration name: its improvement over the planner (mm; planner minus
      policy), one value per unit, e.g. per slice (n,) or per print (n_draws, n_slices)}, every
      array of one shape and paired by index (the same slices and flow-noise draws).
    full: the name of the full controller. alternative: of the paired t-tests, "two-sided" (the
      default) or "greater" (one-sided: the full controller improves more).

    Returns {"full", "alpha", "alternative", "n", "rows": one per configuration in the given
    order: {"name", "mean_mm", "std_mm" (ddof 1, over the units), "n"} and, for each other
    than `full`: "difference_mm" (the full's mean improvement minus this one's), "t", "p",
    "p_holm" and "reject" (at alpha, after Holm's correction over the m ablations)}.
    """
    if full not in improvements:
        raise ValueError(f"full: {full!r} is not one of the configurations {list(improvements)}")
    if alternative not in ("greater", "two-sided"):
        raise ValueError(f"alternative must be 'greater' or 'two-sided', got {alternative!r}")
    arrays = {name: np.asarray(v, np.float64).reshape(-1) for name, v in improvements.items()}
    shapes = {name: np.shape(v) for name, v in improvements.items()}
    if len(set(shapes.values())) != 1:
        raise ValueError(f"every configuration needs one improvement per paired unit, of one shape; got {shapes}")
    for name, a in arrays.items():
        if a.size == 0 or not np.all(np.isfinite(a)):
            raise ValueError(f"configuration {name!r}: its improvements must be finite and not empty")
    rows, tests = [], []
    for name, a in arrays.items():
        row: dict[str, Any] = {"name": name, "n": int(a.size), "mean_mm": float(a.mean()),
                               "std_mm": float(a.std(ddof=1)) if a.size >= 2 else float("nan")}
        if name != full:
            # both are planner minus policy over the same prints, so their difference is the
            # ablation's average offset minus the full controller's (the planner's cancels)
            t, p = _paired_t(arrays[full] - a, alternative)
            row.update(difference_mm=float(arrays[full].mean() - a.mean()), t=t, p=p)
            tests.append(row)
        rows.append(row)
    correction = holm([r["p"] for r in tests], alpha)
    for r, p_adj, rej in zip(tests, correction["p_adjusted"], correction["reject"]):
        r.update(p_holm=p_adj, reject=bool(rej))
    return {"full": full, "alpha": float(alpha), "alternative": alternative, "n": int(arrays[full].size),
            "m": correction["m"], "rows": rows}


def _paired_t(d: np.ndarray, alternative: str) -> tuple[float, float]:
    """(t, p) of the paired t-test of the differences `d` (mean > 0 for "greater"); NaN where
    the test is undefined (n < 2 or every difference equal)."""
    from scipy import stats

    if d.size < 2 or np.ptp(d) == 0:
        return float("nan"), float("nan")
    r = stats.ttest_1samp(d, 0.0, alternative=alternative)
    return float(r.statistic), float(r.pvalue)
