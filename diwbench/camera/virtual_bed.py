"""The bed as the virtual camera's renderers draw it: a texture of the part of the plate in view
(`BedTexture`), with the plate's albedo (a faint grain), a board's sheet where one is laid on it
(`Pattern`), the deposit's heights sampled on it, and the colour of the ink over it: a layer h
mm thick passes exp(-a h) of the light per colour channel (Beer-Lambert, a of
`ink_absorption_per_mm`), which the camera's thickness-from-intensity calibration reads back.

The texture's pixel (row, col) is the bed point (origin + ((col + 0.5), (row + 0.5)) / px_per_mm)
mm: rows along bed y, as the project's bed images.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from diwbench.camera.virtual_lens import PinholeCamera


@dataclass(frozen=True)
class Pattern:
    """A sheet laid on the bed, as the renderer's texture: grey (T, T) in [0, 1] and where the
    sheet is, mask (T, T) bool."""

    grey: np.ndarray
    mask: np.ndarray


def check_heights(height_mm) -> np.ndarray:
    """The deposit's heights as float32 (R, R) mm; ValueError if not a square bed image."""
    h = np.asarray(height_mm, np.float32)
    if h.ndim != 2 or h.shape[0] != h.shape[1]:
        raise ValueError(f"virtual camera: height_mm must be a square (R, R) bed image, got shape {h.shape}")
    return h


class BedTexture:
    """The plate in view as a texture: the image's corners on the bed and the bed itself, 0.2 mm
    more on each side, at `px_per_mm` (fine enough for the camera's `supersample`d image);
    `shape` (rows, cols), `origin_mm` (2,) its corner, `bed_to_tex` (3, 3) bed mm -> texture
    pixels (OpenCV pixel centres). `albedo` (rows, cols, 3) BGR, `light_field` (rows, cols) how
    much light falls where (1 - falloff (0.5 - the bed's share toward the light)), `light` (3,)
    the unit vector toward the light."""

    def __init__(self, settings, camera: PinholeCamera, bed_size_mm: float):
        import cv2

        s = self.s = settings
        self.bed_size_mm = float(bed_size_mm)
        ss = s.supersample
        corners = cv2.perspectiveTransform(
            np.array([[[-0.5, -0.5]], [[s.width - 0.5, -0.5]], [[-0.5, s.height - 0.5]], [[s.width - 0.5, s.height - 0.5]]]),
            np.linalg.inv(camera.bed_to_image)).reshape(-1, 2)
        lo = np.minimum(corners.min(axis=0), 0.0) - 0.2
        hi = np.maximum(corners.max(axis=0), bed_size_mm) + 0.2
        f = camera.K[0, 0]
        self.px_per_mm = max(8.0, 1.2 * ss * f / s.distance_mm)
        self.origin_mm = lo
        self.shape = (int(math.ceil((hi[1] - lo[1]) * self.px_per_mm)), int(math.ceil((hi[0] - lo[0]) * self.px_per_mm)))
        rng = np.random.default_rng(s.seed + 1)
        grain = cv2.GaussianBlur(rng.standard_normal(self.shape).astype(np.float32), (0, 0), 2.0)
        grain *= s.grain / max(float(grain.std()), 1e-6)
        self.albedo = np.clip(np.asarray(s.bed_bgr, np.float32)[None, None, :] * (1 + grain[..., None]), 0, 1)
        xx = (np.arange(self.shape[1]) + 0.5) / self.px_per_mm + lo[0]
        yy = (np.arange(self.shape[0]) + 0.5) / self.px_per_mm + lo[1]
        xx, yy = np.meshgrid(xx, yy)  # bed mm of the texture pixels, [row = y, col = x]
        la, le = math.radians(s.light_azimuth_deg), math.radians(s.light_elevation_deg)
        self.light = np.array([math.cos(le) * math.cos(la), math.cos(le) * math.sin(la), math.sin(le)])
        far = (xx * math.cos(la) + yy * math.sin(la)) / bed_size_mm
        self.light_field = (1.0 - s.falloff * (0.5 - far)).astype(np.float32)
        self.bed_to_tex = np.array([[self.px_per_mm, 0, -lo[0] * self.px_per_mm - 0.5],
                                    [0, self.px_per_mm, -lo[1] * self.px_per_mm - 0.5], [0, 0, 1]])

    @property
    def size_mm(self) -> tuple[float, float]:
        """(width along x, height along y) of the texture, mm."""
        return self.shape[1] / self.px_per_mm, self.shape[0] / self.px_per_mm

    def pattern(self, board, sheet_margin_mm: float | None = None) -> Pattern:
        """The texture of `board` laid on the bed where it says, on a white sheet
        `sheet_margin_mm` wide around it (default: half a square)."""
        import cv2

        margin = 0.5 * board.square_mm if sheet_margin_mm is None else float(sheet_margin_mm)
        ppm = max(20.0, 2.0 * self.px_per_mm)
        img = board.image(ppm, margin_mm=margin).astype(np.float32) / 255.0
        # the picture's own scale and margin: whole pixels, as `Board.image` rounds them
        (w_mm, h_mm), m = board.size_mm, round(margin * ppm)
        sx, sy = round(w_mm * ppm) / w_mm, round(h_mm * ppm) / h_mm
        # texture px -> bed mm -> board mm -> board image px (OpenCV pixel centres)
        r = math.radians(board.rotation_deg)
        c, s = math.cos(r), math.sin(r)
        bed_to_board = np.array([[c, s, 0], [s, -c, 0], [0, 0, 1]]) @ np.array(
            [[1, 0, -board.origin_mm[0]], [0, 1, -board.origin_mm[1]], [0, 0, 1]])
        board_to_px = np.array([[sx, 0, m - 0.5], [0, sy, m - 0.5], [0, 0, 1]])
        m = board_to_px @ bed_to_board @ np.linalg.inv(self.bed_to_tex)
        grey = cv2.warpAffine(img, m[:2], self.shape[::-1], flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
        mask = grey >= 0
        return Pattern(grey=np.clip(grey, 0, 1), mask=mask)

    def heights(self, height_mm: np.ndarray) -> np.ndarray:
        """The deposit's heights (R, R) mm (bed image layout, >= 0 taken) on the texture,
        (rows, cols) float32 mm, 0 off the bed."""
        import cv2

        h = check_heights(height_mm)
        cell = self.bed_size_mm / h.shape[0]
        # texture px -> bed mm -> bed cell (OpenCV pixel centres)
        m = (np.array([[1 / cell, 0, -0.5], [0, 1 / cell, -0.5], [0, 0, 1]]) @ np.linalg.inv(self.bed_to_tex))[:2]
        return cv2.warpAffine(np.maximum(h, 0), m, self.shape[::-1], flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)

    def albedo_under(self, pattern: Pattern | None) -> np.ndarray:
        """(rows, cols, 3) the plate's albedo, with the sheet of `pattern` where it lies."""
        if pattern is None:
            return self.albedo
        s = self.s
        sheet = (s.sheet_black + (s.sheet_white - s.sheet_black) * pattern.grey)[..., None]
        return np.where(pattern.mask[..., None], sheet, self.albedo)

    def ink_transmission(self, heights_tex: np.ndarray) -> np.ndarray:
        """(rows, cols, 3) exp(-a h): the share of the light a layer of ink `heights_tex`
        (rows, cols) mm thick passes, per colour channel."""
        import cv2

        return cv2.exp(heights_tex[..., None] * (-np.asarray(self.s.ink_absorption_per_mm, np.float32))[None, None, :])


class BedRendererParts:
    """What every renderer of the virtual camera shares: its pinhole camera (`camera`), the bed's
    texture (`bed`) and the lens and sensor (`lens`), set by the renderer; the camera-to-bed
    mapping, the intrinsics and the board's pattern come from them, the same for every renderer."""

    camera: PinholeCamera
    bed: BedTexture

    @property
    def bed_to_image(self) -> np.ndarray:
        """(3, 3) bed mm (z = 0) -> undistorted pixels."""
        return self.camera.bed_to_image

    def intrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        """(camera matrix (3, 3), distortion coefficients (5,)), exactly."""
        return self.camera.K.copy(), self.camera.dist.copy()

    def pattern(self, board, sheet_margin_mm: float | None = None) -> Pattern:
        """The texture of `board` laid on the bed where it says, on a white sheet
        `sheet_margin_mm` wide around it (default: half a square)."""
        return self.bed.pattern(board, sheet_margin_mm)

    def close(self) -> None:
        """Free what the renderer holds (nothing, unless it says otherwise)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
