"""The replay's figure: where a recorded print and its simulation differ, step by step (the mismatch
tool's figures: `diwbench.mismatch.plots`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from diwbench.recording.reader import PrintLog


def plot_replay(log: PrintLog, rep: dict[str, Any], path: str, title: str = "") -> None:
    """Top: per step, the deposit channel's mean difference (view) and the nozzle distance (mm),
    the first divergence marked; the recorded and replayed flow factor. Bottom: the deposit
    channel of the recording, of the replay and their difference at the worst step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.arange(log.steps)
    fig = plt.figure(figsize=(13, 7.5))
    grid = fig.add_gridspec(2, 3, height_ratios=[1, 1.2])
    ax = fig.add_subplot(grid[0, :2])
    ax.plot(steps, rep["view_diff"], color="tab:red", lw=1.2, label="view: deposit channel, mean |difference|")
    ax.set_xlabel("control step")
    ax.set_ylabel("mean |difference| (channel units, 0 to 1)")
    ax2 = ax.twinx()
    ax2.plot(steps, rep["nozzle_err_mm"], color="tab:blue", lw=1.0, label="nozzle distance (mm)")
    ax2.set_ylabel("nozzle distance (mm)")
    if rep["first_divergence_step"] is not None:
        ax.axvline(rep["first_divergence_step"], color="k", ls="--", lw=0.8, label="first divergence")
    lines = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
    ax.legend(lines, [h.get_label() for h in lines], loc="upper left", fontsize=8)
    ax.set_title("recording against replay")
    axf = fig.add_subplot(grid[0, 2])
    if np.isfinite(log.flow_factor).any():
        axf.plot(steps, log.flow_factor, color="tab:gray", lw=1.2, label="recorded")
    axf.plot(steps, log.flow_factor + rep["flow_diff"] if np.isfinite(log.flow_factor).any()
             else np.full(log.steps, np.nan), color="tab:orange", lw=0.8, ls="--", label="replayed")
    axf.set_xlabel("control step")
    axf.set_ylabel("flow factor")
    axf.set_title(f"flow (replay noise: {rep['noise']})")
    axf.legend(fontsize=8)
    worst = rep["worst_step"] if rep["worst_step"] is not None else log.steps - 1
    if log.views is not None:
        a, b = log.views[worst, ..., 0] / 255.0, rep["views"][worst, ..., 0] / 255.0
        for k, (img, name, cmap, lim) in enumerate([(a, "recorded", "viridis", (0, 1)), (b, "replayed", "viridis", (0, 1)),
                                                   (b - a, "replayed - recorded", "RdBu_r", (-1, 1))]):
            axi = fig.add_subplot(grid[1, k])
            im = axi.imshow(img, origin="lower", cmap=cmap, vmin=lim[0], vmax=lim[1])
            axi.set_title(f"deposit channel, step {worst}: {name}", fontsize=10)
            axi.set_xticks([])
            axi.set_yticks([])
            fig.colorbar(im, ax=axi, fraction=0.046)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
