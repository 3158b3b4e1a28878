"""Paired comparison of a controller against the baseline over the same slices.

Each slice is printed by the baseline (constant path planner) and by the controller under the
same flow-noise draws, so the per-slice results are paired; the paper (Piovarci et al. 2022)
reports the per-slice improvement of the average offset, baseline minus controller, in mm
(positive: the controller printed closer to the target).
"""

from __future__ import annotations

import math
import textwrap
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


def json_safe(obj: Any) -> Any:
    """`obj` with non-finite floats replaced by None (strict JSON has no NaN/Infinity)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def summary_title(prefix: str, stats: dict[str, Any]) -> str:
    """A plot title: `prefix`, the mean improvement (mm) and, where defined, the one-sided p."""
    p_one = stats["p_one_sided"]
    return (f"{prefix}, mean {stats['mean_improvement']:+.4f} mm"
            + (f", one-sided p {p_one:.3g}" if math.isfinite(p_one) else ""))


def plot_improvement(improvement_mm: Sequence[float], path: str, title: str = "", labels: Sequence[str] | None = None) -> None:
    """Bar chart of the per-slice improvement (mm), one bar per slice sorted descending, as
    in the paper's figure: bars above zero are slices the controller printed better. PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.asarray(improvement_mm, dtype=np.float64).reshape(-1)
    order = np.argsort(-d)
    width = max(6.0, 0.12 * d.size + 2.0)
    fig, ax = plt.subplots(figsize=(width, 3.6), dpi=120)
    colors = np.where(d[order] > 0, "#2b8cbe", "#e34a33")
    ax.bar(np.arange(d.size), d[order], color=colors, width=0.85)
    ax.axhline(0.0, color="k", lw=0.8)
    if labels is not None and d.size <= 40:
        ax.set_xticks(np.arange(d.size))
        ax.set_xticklabels([str(labels[i]) for i in order], rotation=90, fontsize=6)
    else:
        ax.set_xticks([])
    ax.set_xlabel("slice (sorted)")
    ax.set_ylabel("improvement of average offset (mm)")
    if title:
        ax.set_title("\n".join(textwrap.wrap(title, int(width * 12))), fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)



def plot_improvement_by_seed(improvement_mm, seeds: Sequence, path: str, title: str = "",
                             row_name: str = "seed") -> None:
    """Heat map of the per-slice improvement (mm), (n_rows, n_slices), one row per flow-noise
    seed (or per value of another setting, named by `row_name`: "v (mm/s)"), blue where the
    controller printed better and red where worse, lost slices marked with x; each row's label
    gives its count of improved slices. PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.asarray(improvement_mm, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] != len(seeds):
        raise ValueError(f"improvement_mm must be (n_rows={len(seeds)}, n_slices), one row per {row_name}, "
                         f"got shape {d.shape}")
    lim = float(np.abs(d).max()) or 1.0
    fig, ax = plt.subplots(figsize=(max(6.0, 0.35 * d.shape[1] + 2.5), 0.4 * d.shape[0] + 1.6), dpi=120)
    im = ax.imshow(d, cmap="RdBu", vmin=-lim, vmax=lim, aspect="auto")
    for (i, j), v in np.ndenumerate(d):
        if v <= 0 and d.shape[1] <= 60:
            ax.text(j, i, "x", ha="center", va="center", fontsize=7)
    ax.set_yticks(np.arange(d.shape[0]))
    ax.set_yticklabels([f"{row_name} {s:g}: {int(np.sum(row > 0))}/{row.size}" for s, row in zip(seeds, d)], fontsize=7)
    if d.shape[1] <= 40:
        ax.set_xticks(np.arange(d.shape[1]))
    ax.set_xlabel("slice")
    fig.colorbar(im, ax=ax, fraction=0.03, label="improvement (mm)")
    if title:
        ax.set_title("\n".join(textwrap.wrap(title, 90)), fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

def add_paired_arguments(parser) -> None:
    """The options every paired-comparison command shares: --split, --slices, --seed, --json,
    --png, --no-progress (`baselines.compare`, `baselines.flow_oracle`)."""
    parser.add_argument("--split", default="heldout", help="heldout (default), train or all")
    parser.add_argument("--slices", type=int, default=None, metavar="N", help="only the first N slices of the split")
    parser.add_argument("--seed", type=int, default=0, help="seed of the flow-noise draws (default 0)")
    parser.add_argument("--json", nargs="?", const="-", metavar="FILE",
                        help="write the result as JSON to FILE (no FILE: stdout)")
    parser.add_argument("--png", metavar="OUT", help="bar chart of the improvement per slice")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def summary_line(stats: dict[str, Any]) -> str:
    """'mean improvement +x mm, k/n slices improved, one-sided p y' of `paired_improvement`."""
    return (f"mean improvement {stats['mean_improvement']:+.4f} mm, "
            f"{round(stats['fraction_improved'] * stats['n'])}/{stats['n']} slices improved, "
            f"one-sided p {stats['p_one_sided']:.3g}")


def emit_json(target: str | None, result: dict[str, Any]) -> None:
    """Write `result` (made JSON-safe) to the file `target`, to stdout for "-", nowhere for None."""
    import json

    from diwbench.bench.common import write_json

    if target == "-":
        print(json.dumps(json_safe(result), indent=2))
    elif target:
        write_json(target, json_safe(result))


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
