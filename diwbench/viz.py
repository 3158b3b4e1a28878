"""Pictures of a print: the paper-style error map (PNG) and a video of the print.

Error map colours: target not covered (under-deposition) blue, deposit outside the target
(over-deposition) red, covered target grey, bed white.
"""

from __future__ import annotations

import numpy as np

UNDER_RGB = (0.16, 0.35, 0.85)
OVER_RGB = (0.85, 0.15, 0.15)
GOOD_RGB = (0.55, 0.55, 0.55)


def error_map(target: np.ndarray, deposit: np.ndarray, threshold_mm: float) -> np.ndarray:
    """(R, R, 3) float RGB: under blue, over red, covered target grey, rest white."""
    T = np.asarray(target) > 0
    C = np.asarray(deposit) > threshold_mm
    img = np.ones(T.shape + (3,))
    img[T & C] = GOOD_RGB
    img[T & ~C] = UNDER_RGB
    img[~T & C] = OVER_RGB
    return img


def _bounds(target, bed_mm, margin_mm=1.0):
    ys, xs = np.nonzero(np.asarray(target) > 0)
    px = bed_mm / target.shape[0]
    if len(xs) == 0:
        return 0.0, bed_mm, 0.0, bed_mm
    return (max(0.0, xs.min() * px - margin_mm), min(bed_mm, (xs.max() + 1) * px + margin_mm),
            max(0.0, ys.min() * px - margin_mm), min(bed_mm, (ys.max() + 1) * px + margin_mm))


def plot_print(target, deposit, env, nozzle_xyz, path: str, title: str = "") -> None:
    """Three panels: target with the planned path, deposit heights, and the error map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    bed = env.sim.config.bed_size_mm
    ext = [0, bed, 0, bed]
    x0, x1, y0, y1 = _bounds(target, bed)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.8))
    axes[0].imshow(np.asarray(target) > 0, origin="lower", extent=ext, cmap="Greys", vmin=0, vmax=2.5)
    pts = np.asarray(nozzle_xyz)
    low = pts[:, 2] < env.sim.config.print_height_mm + 0.05
    axes[0].plot(np.where(low, pts[:, 0], np.nan), np.where(low, pts[:, 1], np.nan), "-", color="tab:orange", lw=0.8,
                 label="nozzle (printing)")
    axes[0].set_title("target and nozzle path")
    axes[0].legend(loc="upper right", fontsize=7)
    im = axes[1].imshow(deposit, origin="lower", extent=ext, cmap="viridis")
    fig.colorbar(im, ax=axes[1], label="height (mm)", fraction=0.046)
    axes[1].set_title("deposit")
    axes[2].imshow(error_map(target, deposit, env.coverage_threshold_mm), origin="lower", extent=ext)
    axes[2].legend(handles=[Patch(color=UNDER_RGB, label="under"), Patch(color=OVER_RGB, label="over"),
                            Patch(color=GOOD_RGB, label="covered target")], loc="upper right", fontsize=7)
    axes[2].set_title("under (blue) and over (red) deposition")
    for ax in axes:
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _to_rgb8(img: np.ndarray, size: int) -> np.ndarray:
    """Nearest-neighbour resize of an (H, W, 3) float image in [0, 1] to (size, size, 3) uint8,
    flipped so that +y is up."""
    h, w = img.shape[:2]
    rows = (np.arange(size) * h // size)[::-1]
    cols = np.arange(size) * w // size
    return (np.clip(img[rows][:, cols], 0, 1) * 255).astype(np.uint8)


def write_video(env, result: dict, index: int, path: str, fps: int = 12, size: int = 336) -> None:
    """Write a video of one print recorded by `print_slices(..., record=True)` (`index` into
    its batch): the error map of the bed so far (left) and the policy's 84 x 84 observation
    (right), one frame per control step until the print finished. `.mp4` needs
    imageio-ffmpeg (a dependency of diwbench), `.gif` only Pillow."""
    import imageio.v2 as imageio

    if not path.endswith((".mp4", ".gif")):
        raise ValueError(f"{path}: expected a .mp4 or .gif file name")
    target = np.asarray(result["target"][index]) > 0
    bed = env.sim.config.bed_size_mm
    x0, x1, y0, y1 = _bounds(target, bed)
    res = target.shape[0]
    i0, i1 = int(x0 / bed * res), int(np.ceil(x1 / bed * res))
    j0, j1 = int(y0 / bed * res), int(np.ceil(y1 / bed * res))
    n = int(result["steps"][index])
    frames = []
    for cover, view in zip(result["coverage_frames"][index][:n], result["view_frames"][index][:n]):
        emap = error_map(target, cover, 0.5)[j0:j1, i0:i1]
        frames.append(np.concatenate([_to_rgb8(emap, size), _to_rgb8(np.asarray(view, np.float32), size)], axis=1))
    try:
        if path.endswith(".mp4"):
            imageio.mimsave(path, frames, fps=fps, macro_block_size=8)
        else:
            imageio.mimsave(path, frames, duration=1.0 / fps)
    except (ImportError, ValueError) as exc:  # no ffmpeg backend
        raise RuntimeError(f"could not write {path} ({exc}); install imageio-ffmpeg or write a .gif") from None
