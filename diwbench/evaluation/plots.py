"""Figures of a paired comparison: the per-slice improvement as bars (the paper's figure) and,
over several flow-noise draws, as a heat map."""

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
