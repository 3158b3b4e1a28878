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
