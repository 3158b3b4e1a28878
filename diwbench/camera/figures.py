"""Figures of a camera calibration: what was found, and how well it fits (`diwbench camera`)."""

from __future__ import annotations

import numpy as np

from diwbench.camera.board import BoardDetection
from diwbench.camera.calibration import CameraCalibration


def _rgb(bgr: np.ndarray) -> np.ndarray:
    return np.asarray(bgr)[..., ::-1]


def plot_calibration(cal: CameraCalibration, board_frame: np.ndarray, found: BoardDetection | None, path: str,
                     bare_frame: np.ndarray | None = None, patch_frame: np.ndarray | None = None,
                     title: str = "") -> None:
    """The board frame with the corners found (+) and the fitted homography's reprojection of
    their bed positions (o), the bed's outline on it; the rectified board; and with an ink
    model the rectified patch frame and its ink density."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = 2 + (2 if cal.ink_model is not None and patch_frame is not None else 0)
    fig, axes = plt.subplots(1, panels, figsize=(4.6 * panels, 4.4))
    ax = axes[0]
    ax.imshow(_rgb(board_frame))
    if found is not None:
        ax.plot(found.image_px[:, 0], found.image_px[:, 1], "+", color="lime", ms=9, label="corners found")
        back = _distort(cal, cal.bed_to_image(found.bed_mm))
        ax.plot(back[:, 0], back[:, 1], "o", mfc="none", color="red", ms=6, label="bed positions, reprojected")
    L = cal.bed_size_mm
    edge = _distort(cal, cal.bed_to_image(np.array([[0, 0], [L, 0], [L, L], [0, L], [0, 0]], np.float64)))
    ax.plot(edge[:, 0], edge[:, 1], "-", color="orange", lw=1.2, label=f"the bed ({L:g} mm)")
    ax.set_title(f"board: {cal.corners} corners, reprojection {cal.reprojection_px:.3f} px rms\n"
                 f"({1000 * cal.reprojection_mm:.1f} um on the bed, {cal.px_per_mm():.0f} px/mm)", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_axis_off()
    ext = (0, L, 0, L)
    ax = axes[1]
    ax.imshow(_rgb(cal.rectify(board_frame)), origin="lower", extent=ext)
    ax.set_title("rectified onto the bed (x right, y up, mm)", fontsize=9)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    if panels == 4:
        bed = cal.rectify(patch_frame)
        ax = axes[2]
        ax.imshow(_rgb(bed), origin="lower", extent=ext)
        box = cal.notes.get("patch_box_mm")
        if box:
            x0, y0, x1, y1 = box
            ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "--", color="orange", lw=1.0, label="patch box")
            ax.legend(fontsize=7)
        ax.set_title("the calibration patch, rectified", fontsize=9)
        ax = axes[3]
        im = ax.imshow(cal.ink(bed), origin="lower", extent=ext, cmap="magma", vmin=-0.2, vmax=1.2)
        h = cal.ink_model.patch_height_mm
        ax.set_title(f"ink density (1 = the patch{f', {h:g} mm thick' if h else ''});\n"
                     f"bare-bed noise {cal.ink_model.noise:.3f}", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_frame(cal: CameraCalibration, frame: np.ndarray, path: str, title: str = "",
               target: np.ndarray | None = None) -> dict:
    """A frame, rectified, its ink density and its coverage (with the target's outline if
    given); returns the coverage's numbers (covered area in mm^2, the ink's range)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bed = cal.rectify(frame)
    has_ink = cal.ink_model is not None
    panels = 4 if has_ink else 2
    fig, axes = plt.subplots(1, panels, figsize=(4.4 * panels, 4.2))
    L = cal.bed_size_mm
    ext = (0, L, 0, L)
    axes[0].imshow(_rgb(frame))
    axes[0].set_title("the frame", fontsize=9)
    axes[0].set_axis_off()
    axes[1].imshow(_rgb(bed), origin="lower", extent=ext)
    axes[1].set_title("rectified onto the bed (mm)", fontsize=9)
    info = {}
    if has_ink:
        ink = cal.ink(bed)
        cov = cal.coverage(bed)
        im = axes[2].imshow(ink, origin="lower", extent=ext, cmap="magma", vmin=-0.2, vmax=1.2)
        fig.colorbar(im, ax=axes[2], fraction=0.046)
        axes[2].set_title("ink density (1 = the calibration patch)", fontsize=9)
        axes[3].imshow(cov, origin="lower", extent=ext, cmap="Greys", vmin=0, vmax=1)
        if target is not None:
            axes[3].contour(np.asarray(target, float), levels=[0.5], colors="tab:blue", linewidths=0.8,
                            extent=ext, origin="lower")
        area = float(cov.sum() * cal.cell_mm ** 2)
        axes[3].set_title(f"coverage: {area:.2f} mm^2" + (" (target outlined)" if target is not None else ""),
                          fontsize=9)
        info = {"covered_mm2": area, "ink_min": float(ink.min()), "ink_max": float(ink.max()),
                "ink_median": float(np.median(ink))}
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return info


def _distort(cal: CameraCalibration, pts: np.ndarray) -> np.ndarray:
    """Undistorted pixels -> the distorted frame's pixels (where the lens puts them)."""
    if cal.camera_matrix is None or cal.dist_coeffs is None or not np.any(cal.dist_coeffs):
        return pts
    import cv2

    K = cal.camera_matrix
    norm = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    obj = np.concatenate([norm, np.ones((len(norm), 1))], axis=1)
    out, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), K, cal.dist_coeffs)
    return out.reshape(-1, 2)


def ring_of_beads(bed_size_mm: float = 6.0, bed_cells: int = 160, height_mm: float = 0.25,
                  width_mm: float = 0.35) -> np.ndarray:
    """(R, R) mm: a square ring of beads `height_mm` high (a Gaussian profile `width_mm` wide
    at half height) around the bed's middle half, for figures of the virtual camera."""
    c = (np.arange(bed_cells) + 0.5) * bed_size_mm / bed_cells
    x, y = np.meshgrid(c, c)
    lo, hi = 0.25 * bed_size_mm, 0.75 * bed_size_mm
    # distance to the square's outline
    dx = np.maximum(np.maximum(lo - x, x - hi), 0.0)
    dy = np.maximum(np.maximum(lo - y, y - hi), 0.0)
    inside = np.minimum(np.minimum(x - lo, hi - x), np.minimum(y - lo, hi - y))
    d = np.where((dx > 0) | (dy > 0), np.hypot(dx, dy), np.maximum(inside, 0.0))
    sigma = width_mm / 2.355
    return (height_mm * np.exp(-0.5 * (d / sigma) ** 2)).astype(np.float32)


def plot_virtual_renderers(path: str, bed_size_mm: float = 6.0, bed_cells: int = 160) -> None:
    """The virtual camera's two renderers side by side (default settings, 640 x 480, the sensor's
    noise off): the board shown on the bed, a ring of 0.25 mm beads, and a close-up of its
    near corner."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from diwbench.camera.board import Board
    from diwbench.camera.virtual import VirtualCameraSettings, make_renderer

    heights = ring_of_beads(bed_size_mm, bed_cells)
    board = Board.for_bed(bed_size_mm)
    fig, axes = plt.subplots(2, 3, figsize=(11.0, 5.6))
    for row, kind in enumerate(("projection", "mujoco")):
        with make_renderer(VirtualCameraSettings(noise=0.0), bed_size_mm=bed_size_mm, kind=kind) as r:
            frames = (r.render(np.zeros_like(heights), r.pattern(board)), r.render(heights))
            corner = r.camera.project([[0.25 * bed_size_mm, 0.25 * bed_size_mm, 0.0]])[0]
            label = kind if kind == "projection" else f"mujoco ({r.backend})"
        u, v = (int(round(p)) for p in corner)
        crop = frames[1][max(v - 60, 0):v + 60, max(u - 80, 0):u + 80]
        for ax, img, what in zip(axes[row], (*frames, crop), ("board", "beads 0.25 mm", "their near corner")):
            ax.imshow(_rgb(img), interpolation="nearest")
            ax.set_title(f"{label}: {what}", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=75)
    plt.close(fig)


if __name__ == "__main__":
    import sys

    plot_virtual_renderers(sys.argv[1] if len(sys.argv) > 1 else "docs/figures/virtual_camera_mujoco.png")
