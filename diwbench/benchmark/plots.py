"""Figures of submission records: one record's per-slice improvement and deposition histograms,
and a leaderboard's scores with their intervals."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_record(record: dict[str, Any], path: str) -> None:
    """Two panels: the per-slice improvement over the planner (mean over draws, sorted, blue
    where better), and the signed local width error distributions of planner and policy
    (under-deposition < 0 < over-deposition, um)."""
    plt = _pyplot()
    imp = np.array([np.mean(s["improvement_mm"]) for s in record["slices"]]) * 1000.0
    order = np.argsort(-imp)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.6), dpi=110, gridspec_kw={"width_ratios": [1.6, 1]})
    a.bar(np.arange(imp.size), imp[order], color=np.where(imp[order] > 0, "#2b8cbe", "#e34a33"), width=0.85)
    a.axhline(0.0, color="k", lw=0.8)
    a.set_xticks([])
    a.set_xlabel(f"slice (sorted), {imp.size} slices x {len(record['draws'])} draws")
    a.set_ylabel("improvement of average offset (um)")
    s = record["score"]
    a.set_title(f"{record['policy']['spec']} on {record['task']['id']} / {record['suite']['name']}: "
                f"{1000 * s['score']:+.1f} um, {s['fraction_slices_improved']:.0%} of slices improved", fontsize=8)
    dep = record["deposition"]
    edges = np.asarray(dep["reference"]["bin_edges_um"])
    centres = 0.5 * (edges[:-1] + edges[1:])
    for name, color in (("reference", "0.5"), ("policy", "#2b8cbe")):
        d = dep[name]
        counts = np.asarray(d["counts"], np.float64)
        b.step(centres, counts / max(counts.sum(), 1.0), where="mid", color=color,
               label=f"{'planner' if name == 'reference' else 'policy'}: std {d['std_um']:.0f} um, skew {d['skewness']:.2f}")
    b.axvline(0.0, color="k", lw=0.6)
    b.set_xlim(-300, 300)
    b.set_xlabel("local width error (um): under < 0 < over")
    b.set_ylabel("share of path samples")
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_scores(rows: Sequence[dict[str, Any]], path: str, title: str = "") -> None:
    """Horizontal bars of each entry's score (um) with its 95% interval, best on top; privileged
    entries hatched."""
    plt = _pyplot()
    rows = list(rows)
    fig, ax = plt.subplots(figsize=(6.4, 0.42 * len(rows) + 1.3), dpi=110)
    y = np.arange(len(rows))[::-1]
    score = np.array([1000 * r["score"] for r in rows])
    lo = np.array([1000 * r["ci"][0] if r["ci"][0] is not None else np.nan for r in rows])
    hi = np.array([1000 * r["ci"][1] if r["ci"][1] is not None else np.nan for r in rows])
    bars = ax.barh(y, score, color=["#bbbbbb" if r["privileged"] else "#2b8cbe" for r in rows])
    for bar, r in zip(bars, rows):
        if r["privileged"]:
            bar.set_hatch("//")
    ax.errorbar(score, y, xerr=np.maximum([score - lo, hi - score], 0.0), fmt="none", ecolor="k", capsize=3, lw=0.8)
    ax.set_yticks(y)
    ax.set_yticklabels([r["name"] for r in rows], fontsize=8)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("score: mean improvement of average offset over the planner (um)")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
