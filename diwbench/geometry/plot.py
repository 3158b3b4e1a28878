"""Drawing of a slice (matplotlib Figure on an Agg canvas, no pyplot state): target, outline, infill, travel moves, thin features."""

from __future__ import annotations

import os

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from diwbench.geometry.paths import ROLE_INFILL, ROLE_OUTLINE, SEG_TRAVEL
from diwbench.geometry.pipeline import Slice


def draw_slice(sl: Slice, out_png: str | os.PathLike, dpi: int = 150) -> str:
    """Write a PNG of the slice: target image (grey), outline (blue), infill (green), travel
    moves (dashed red), thin features (orange boxes). Axes in mm, bed frame. Returns the path."""
    L = sl.config.bed_size_mm
    fig = Figure(figsize=(6.4, 6.4))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.imshow(sl.target_image, origin="lower", extent=(0, L, 0, L), cmap="Greys", vmin=0, vmax=2.5, interpolation="nearest")
    p = sl.path
    for role, colour, label in ((ROLE_OUTLINE, "tab:blue", "outline"), (ROLE_INFILL, "tab:green", "infill")):
        sel = (p.role == role) & (p.kind != SEG_TRAVEL)
        if np.any(sel):
            ax.add_collection(LineCollection(np.stack([p.start[sel], p.end[sel]], 1), colors=colour, linewidths=0.8, label=label))
    sel = p.kind == SEG_TRAVEL
    if np.any(sel):
        ax.add_collection(LineCollection(np.stack([p.start[sel], p.end[sel]], 1), colors="tab:red", linewidths=0.6, linestyles="--", label="travel"))
    if len(p):
        ax.plot(*p.start[0], "o", color="k", ms=3, label="start")
    for k, f in enumerate(sl.thin_features):
        x0, y0, x1, y1 = f.bbox
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="tab:orange", lw=1.0, label="thin feature" if k == 0 else None))
    x0, y0, x1, y1 = sl.region.bounds
    pad = 0.5
    ax.set_xlim(max(0, x0 - pad), min(L, x1 + pad))
    ax.set_ylim(max(0, y0 - pad), min(L, y1 + pad))
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"{sl.name}: l = {sl.outline_length_mm:.2f} mm, area {sl.target_area_mm2:.2f} mm$^2$", fontsize=9)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    os.makedirs(os.path.dirname(os.path.abspath(out_png)), exist_ok=True)
    fig.savefig(out_png, dpi=dpi, bbox_inches="tight")
    return str(out_png)
