"""The mismatch report's figures: where the mismatch is (per step, on the bed, by signature) and
what the named model leaves (residual per step before and after, held out; every model's held-out
residual against the floor)."""

from __future__ import annotations

from typing import Any

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_located(result: dict[str, Any], path: str, title: str = "") -> None:
    """Left: the residual per step of each recording (nominal replay), with the material
    difference; middle: the bed map of the residual over every view; right: the signature's
    z-scores (its class means over their chance spread)."""
    from diwbench.mismatch import locate

    plt = _plt()
    loc = result["located"]
    fig, (ax, axm, axs) = plt.subplots(1, 3, figsize=(17, 4.8), gridspec_kw={"width_ratios": [1.3, 1, 1]})
    for rec in loc["recordings"]:
        steps = np.arange(rec["steps"])
        ax.plot(steps, rec["per_step"], lw=1.4, label=f"slice {rec['slice']}: mean squared residual")
        ax.axvline(rec["worst_step"], color="k", ls=":", lw=0.8)
    ax.set_xlabel("control step")
    ax.set_ylabel("residual (block means, squared)")
    ax.set_title("recording against nominal replay, per step")
    ax2 = ax.twinx()
    for rec in loc["recordings"]:
        ax2.plot(np.arange(rec["steps"]), rec["material"], color="tab:gray", lw=0.9, ls="--")
    ax2.axhline(0.0, color="0.8", lw=0.6)
    ax2.set_ylabel("material: recorded - replayed (dashed)")
    ax.legend(fontsize=8, loc="upper left")
    ctx = result.get("_ctx")
    if ctx is not None:
        mean, count = locate.bed_map(ctx["r0"], ctx["blocks"], ctx["env"].sim.config.bed_size_mm)
        lim = np.nanmax(np.abs(mean)) if np.isfinite(mean).any() else 1.0
        L = ctx["env"].sim.config.bed_size_mm
        im = axm.imshow(mean, origin="lower", cmap="RdBu_r", vmin=-lim, vmax=lim, extent=(0, L, 0, L))
        fig.colorbar(im, ax=axm, fraction=0.046, label="recorded - replayed")
        for reg in loc["where"][:3]:
            axm.plot(reg["x_mm"], reg["y_mm"], "k+", ms=10)
    axm.set_xlabel("x (mm)")
    axm.set_ylabel("y (mm)")
    axm.set_title("on the bed, over every view")
    sig = [s for s in loc["signature"] if s["z"] is not None]
    axs.barh([s["class"] for s in sig], [s["z"] for s in sig], color=["tab:red" if s["z"] > 0 else "tab:blue" for s in sig])
    axs.axvline(0, color="k", lw=0.6)
    for z in (-3, 3):
        axs.axvline(z, color="0.6", ls=":", lw=0.8)
    axs.set_xscale("symlog", linthresh=3.0)
    axs.invert_yaxis()
    axs.tick_params(axis="y", labelsize=7)
    axs.set_xlabel("z (class mean / chance spread)")
    axs.set_title("signature (recording has more: red)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_models(result: dict[str, Any], path: str, title: str = "") -> None:
    """Left: each candidate's held-out residual, the nominal's and the floor threshold (the
    named one bold); right: the residual per step, nominal and the best or named model, the
    held-out steps (fold B for the fit on A and the other way round) as they were scored."""
    plt = _plt()
    cands = result["candidates"]
    nom = result["nominal"]
    fig, (ax, axp) = plt.subplots(1, 2, figsize=(15, 4.8), gridspec_kw={"width_ratios": [1, 1.4]})
    labels = [c["label"] for c in cands]
    vals = [c["heldout"] for c in cands]
    named = result.get("model") or {}
    colors = ["tab:green" if c["label"] == named.get("label") else
              ("tab:orange" if c.get("beats_chance") else "tab:gray") for c in cands]
    ax.barh(labels, vals, color=colors)
    ax.axvline(nom["residual"], color="k", lw=1.2, label=f"nominal {nom['residual']:.2e}")
    ax.axvline(nom["floor_threshold"], color="tab:red", ls="--", lw=1.0, label=f"floor threshold {nom['floor_threshold']:.2e}")
    ax.axvline(nom["floor"], color="tab:red", ls=":", lw=0.8, label=f"chance floor {nom['floor']:.2e}")
    ax.set_xscale("log")
    ax.invert_yaxis()
    ax.tick_params(axis="y", labelsize=8)
    ax.set_xlabel("held-out residual (block means, squared)")
    ax.set_title("models: green named, orange beats chance")
    ax.legend(fontsize=7)
    ctx = result.get("_ctx")
    if ctx is not None and cands:
        best = next((c for c in cands if c["label"] == named.get("label")), cands[0])
        rows = ctx["rows"]
        for i, rec in enumerate(result["located"]["recordings"]):
            sel = rows.rec == i
            for r, lab, col in ((ctx["r0"], "nominal", "k"), (best["_r"], f"{best['label']} (held out)", "tab:green")):
                per = np.bincount(rows.step[sel], weights=r[sel] ** 2, minlength=rec["steps"]) / rows.per_step
                axp.plot(np.arange(rec["steps"]), per, color=col, lw=1.3, label=lab if i == 0 else None)
        axp.set_yscale("log")
        axp.set_xlabel("control step")
        axp.set_ylabel("residual per step")
        axp.set_title("before and after, on held-out steps")
        axp.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_views(result: dict[str, Any], path: str, step: int | None = None) -> None:
    """The deposit channel at the worst printing step of the first recording: recorded,
    replayed nominally, with the named model, and their differences."""
    plt = _plt()
    ctx = result.get("_ctx")
    if ctx is None:
        return
    rec = ctx["recs"][0]
    loc = result["located"]["recordings"][0]
    t = loc["worst_step"] if step is None else int(step)
    base = result["_base"][0].views()
    named = next((c for c in result["candidates"] if c["label"] == (result.get("model") or {}).get("label")), None)
    model_views = None
    if named is not None and named.get("_replay") is not None:
        model_views = named["_replay"][0].views()
    panels = [(rec.views[t], "recorded", "viridis", (0, 1)), (base[t], "nominal replay", "viridis", (0, 1)),
              (rec.views[t] - base[t], "recorded - nominal", "RdBu_r", (-1, 1))]
    if model_views is not None:
        panels += [(model_views[t], f"with {named['label']}", "viridis", (0, 1)),
                   (rec.views[t] - model_views[t], f"recorded - {named['label']}", "RdBu_r", (-1, 1))]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.4 * len(panels), 3.6))
    for axi, (img, name, cmap, lim) in zip(np.atleast_1d(axes), panels):
        axi.imshow(img, origin="lower", cmap=cmap, vmin=lim[0], vmax=lim[1])
        axi.set_title(f"step {t}: {name}", fontsize=9)
        axi.set_xticks([])
        axi.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
