"""Figures of a paired comparison: the per-slice improvement as bars (the paper's figure) and,
over several flow-noise draws, as a heat map; the under- and over-deposition histograms of
exemplar slices."""

from __future__ import annotations

import textwrap
from typing import Sequence

import numpy as np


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


def plot_deposition_histograms(panels: Sequence[dict], path: str, title: str = "",
                               names: tuple[str, str] = ("planner", "policy")) -> None:
    """The paper's under- and over-deposition histograms on exemplar slices: one panel per
    slice, the signed local width error (um; < 0 under-, > 0 over-deposited,
    `diwbench.evaluation.deposition`) of the planner's print and the policy's on the same flow-
    noise draw, as shares of the path samples on 10 um bins, each labelled with its std and
    skewness. panels: [{"name": slice label, "planner": errors (M,), "policy": errors (M,)}],
    the keys being `names`. PNG."""
    from diwbench.evaluation.deposition import distribution

    panels = list(panels)
    if not panels:
        raise ValueError("panels: expected at least one exemplar slice")
    for p in panels:
        missing = [k for k in ("name", *names) if k not in p]
        if missing:
            raise ValueError(f"panel {p.get('name', '?')!r} lacks {missing}: each needs 'name' and the errors of "
                             f"{list(names)}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(len(panels), 4)
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows + 0.4), dpi=120, squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    for ax, p in zip(axes.flat, panels):
        for key, color in zip(names, ("0.45", "#2b8cbe")):
            d = distribution(p[key])
            edges = np.asarray(d["bin_edges_um"])
            counts = np.asarray(d["counts"], np.float64)
            ax.stairs(counts / max(counts.sum(), 1.0), edges, color=color, lw=1.2,
                      label=f"{key}: std {d['std_um']:.0f} um, skew {d['skewness']:.2f}")
        ax.axvline(0.0, color="k", lw=0.6)
        ax.set_xlim(-300, 300)
        ax.set_title(str(p["name"]), fontsize=8)
        ax.set_xlabel("width error (um): under < 0 < over", fontsize=7)
        ax.set_ylabel("share of path samples", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.legend(fontsize=6)
    if title:
        fig.suptitle("\n".join(textwrap.wrap(title, 40 * cols)), fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
