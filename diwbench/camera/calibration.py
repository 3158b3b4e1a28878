"""A camera's calibration: where its pixels lie on the bed, and how ink looks in them.

    cal = fit_camera(board_frame, board, bed_size_mm=6.0, bed_cells=160)      # the homography
    cal = cal.with_ink(bare_frame, patch_frame, patch_box_mm=(1, 1, 3, 3), patch_height_mm=0.2)
    cal.save("camera.json")                                                     # the profile names it
    bed = cal.rectify(frame)        # (R, R, 3) the bed seen from straight above, [iy, ix] as bed images
    od = cal.ink(bed)               # (R, R) ink density: 0 bare bed, 1 the calibration patch
    cal.coverage(bed), cal.height_mm(bed)

**Camera to bed.** The bed is a plane, so one homography maps image pixels to bed millimetres;
it is fitted (`cv2.findHomography`, least squares over every corner, RANSAC first where there
are enough to drop a false one) to the corners of a board laid on the bed (`diwbench.camera.board`), and
its reprojection error is reported in pixels and in mm. Given the lens's intrinsics (camera
matrix and distortion coefficients, from `cv2.calibrateCamera` or a ChArUco calibration of
the camera, in a JSON or OpenCV YAML file), frames and corners are undistorted first; without
them the lens is taken as distortion-free, and a wide lens shows as a large reprojection error.
The rectified image's pixel (iy, ix) is the bed cell centred at ((ix + 0.5) c, (iy + 0.5) c),
c = bed_size_mm / bed_cells, as the simulator's heightfield and every bed image of the project.

**Ink.** Deposited ink absorbs light (Beer-Lambert: a layer of thickness h passes exp(-a h) of
it), so the ink's optical density -ln(I / I_bare), against a frame of the bare bed taken under
the same light, grows linearly with thickness and is independent of the bed's own shading and
the lighting. Its colour direction and scale come from a frame with a patch of ink of known
place: `ink` is the density projected on the patch's mean density, 0 on the bare bed and 1 on
the patch, of either sign of contrast (dark ink on a light bed or light ink on a dark one).
`coverage` is ink > 0.5. Given the patch's thickness, `height_mm` = ink x that thickness (the
paper's appendix fits thickness to intensity in the same way; more patches of other
thicknesses would fit the curve, not only its slope).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from diwbench.camera.board import Board, BoardDetection

FORMAT = "diwbench.camera_calibration/1"
COVERAGE_LEVEL = 0.5
"""A bed cell counts as covered where its ink density is above this share of the patch's."""
_EPS = 1.0  # grey levels added before the log, so a black pixel has a finite density


def load_intrinsics(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(camera matrix (3, 3), distortion coefficients (k,)) from a JSON file
    {"camera_matrix": [[...]], "dist_coeffs": [...]} or an OpenCV FileStorage YAML/XML file
    (keys camera_matrix and distortion_coefficients, as OpenCV's calibration samples write).
    ValueError naming the file and the key otherwise."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"intrinsics {path}: no such file")
    if path.lower().endswith(".json"):
        try:
            with open(path) as f:
                d = json.load(f)
        except ValueError as err:
            raise ValueError(f"intrinsics {path}: not valid JSON ({err})") from None
        if not isinstance(d, dict):
            raise ValueError(f"intrinsics {path}: expected a JSON object with camera_matrix and dist_coeffs")
        k, dist = d.get("camera_matrix"), d.get("dist_coeffs", d.get("distortion_coefficients"))
    else:
        import cv2

        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
        if not fs.isOpened():
            raise ValueError(f"intrinsics {path}: OpenCV cannot read it as YAML or XML")
        k = fs.getNode("camera_matrix").mat()
        dist = fs.getNode("distortion_coefficients").mat()
        if dist is None:
            dist = fs.getNode("dist_coeffs").mat()
        fs.release()
    return _check_intrinsics(k, dist, f"intrinsics {path}")


def _check_intrinsics(k, dist, where: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        K = np.asarray(k, np.float64).reshape(3, 3)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: camera_matrix must be a 3 x 3 matrix, got {k!r}") from None
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1) > 1e-9:
        raise ValueError(f"{where}: camera_matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    try:
        D = np.asarray([] if dist is None else dist, np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: dist_coeffs must be a list of numbers, got {dist!r}") from None
    if D.size not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(D)):
        raise ValueError(f"{where}: dist_coeffs must be 4, 5, 8, 12 or 14 finite numbers (OpenCV's), got {D.size}")
    return K, D


@dataclass(frozen=True)
class InkModel:
    """How ink looks against the bare bed: bare (R, R, 3) float the bare bed's rectified image,
    direction (3,) the patch's mean optical density per channel (B, G, R), patch_height_mm the
    patch's thickness (None: unknown, so no thickness is measured), noise: the ink density's
    standard deviation on the bare bed (0 to 1 units)."""

    bare: np.ndarray
    direction: np.ndarray
    patch_height_mm: float | None = None
    noise: float = 0.0
    patch_contrast: float = 0.0


@dataclass(frozen=True)
class CameraCalibration:
    """Image pixels -> bed mm (`homography`, 3 x 3, on undistorted pixels), the image size it was
    fitted at, the optional lens intrinsics, the rectified grid (bed_size_mm, bed_cells), the
    fit's errors and the ink model (None until `with_ink`)."""

    homography: np.ndarray
    image_size: tuple[int, int]
    bed_size_mm: float
    bed_cells: int
    camera_matrix: np.ndarray | None = None
    dist_coeffs: np.ndarray | None = None
    reprojection_px: float = float("nan")
    reprojection_max_px: float = float("nan")
    reprojection_mm: float = float("nan")
    corners: int = 0
    board: Board | None = None
    ink_model: InkModel | None = None
    notes: dict[str, Any] = field(default_factory=dict)

    # ---- geometry ---------------------------------------------------------------------------
    @property
    def cell_mm(self) -> float:
        return self.bed_size_mm / self.bed_cells

    def _to_cells(self) -> np.ndarray:
        """bed mm -> rectified pixel coordinates (OpenCV's: pixel centres at integers)."""
        c = self.cell_mm
        return np.array([[1 / c, 0, -0.5], [0, 1 / c, -0.5], [0, 0, 1]], np.float64)

    def undistort(self, image: np.ndarray) -> np.ndarray:
        """The frame with the lens's distortion removed (the frame itself without intrinsics)."""
        if self.camera_matrix is None or self.dist_coeffs is None or not np.any(self.dist_coeffs):
            return image
        maps = self._undistort_maps()
        import cv2

        return cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def _undistort_maps(self):
        key = "_maps"
        maps = self.notes.get(key)
        if maps is None:
            import cv2

            w, h = self.image_size
            maps = cv2.initUndistortRectifyMap(self.camera_matrix, self.dist_coeffs, None, self.camera_matrix,
                                               (w, h), cv2.CV_32FC1)
            self.notes[key] = maps  # a cache in the (mutable) notes dict; never saved
        return maps

    def check_frame(self, image: np.ndarray) -> None:
        """ValueError if `image` is not a uint8 (H, W, 3) frame of the calibrated size."""
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"a camera frame must be (H, W, 3) uint8 (BGR), got {img.dtype} {img.shape}")
        if (img.shape[1], img.shape[0]) != tuple(self.image_size):
            raise ValueError(f"the frame is {img.shape[1]} x {img.shape[0]} px but the camera was calibrated at "
                             f"{self.image_size[0]} x {self.image_size[1]}: calibrate again at this resolution")

    def rectify(self, image: np.ndarray) -> np.ndarray:
        """(R, R, 3) uint8: the bed seen from straight above, row iy = bed y, as bed images are;
        bed cells outside the frame are black."""
        import cv2

        self.check_frame(image)
        m = self._to_cells() @ self.homography
        r = int(self.bed_cells)
        return cv2.warpPerspective(self.undistort(image), m, (r, r), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def image_to_bed(self, image_px) -> np.ndarray:
        """Pixels (N, 2) of a (distorted) frame -> bed points (N, 2) mm."""
        import cv2

        p = np.asarray(image_px, np.float64).reshape(-1, 1, 2)
        if self.camera_matrix is not None and self.dist_coeffs is not None:
            p = cv2.undistortPoints(p, self.camera_matrix, self.dist_coeffs, P=self.camera_matrix)
        return cv2.perspectiveTransform(p, self.homography).reshape(-1, 2)

    def bed_to_image(self, bed_mm) -> np.ndarray:
        """Bed points (N, 2) mm -> pixels (N, 2) of an undistorted frame."""
        import cv2

        p = np.asarray(bed_mm, np.float64).reshape(-1, 1, 2)
        return cv2.perspectiveTransform(p, np.linalg.inv(self.homography)).reshape(-1, 2)

    def px_per_mm(self) -> float:
        """The frame's resolution on the bed at its centre, px per mm."""
        c = 0.5 * self.bed_size_mm
        pts = self.bed_to_image([[c, c], [c + 1.0, c], [c, c + 1.0]])
        return float(0.5 * (np.linalg.norm(pts[1] - pts[0]) + np.linalg.norm(pts[2] - pts[0])))

    # ---- ink --------------------------------------------------------------------------------
    def _density(self, bed_image: np.ndarray) -> np.ndarray:
        """(R, R, 3) per-channel optical density -ln(I / I_bare)."""
        ink = self._need_ink()
        img = np.asarray(bed_image, np.float32)
        return np.log(ink.bare + _EPS) - np.log(img + _EPS)

    def _need_ink(self) -> InkModel:
        if self.ink_model is None:
            raise ValueError("the camera calibration has no ink model: calibrate it with a bare-bed frame and a "
                             "frame with a patch of ink (`diwbench camera calibrate --bare ... --patch ...`)")
        return self.ink_model

    def ink(self, bed_image: np.ndarray) -> np.ndarray:
        """(R, R) float32 ink density of a rectified frame: 0 bare bed, 1 as the patch."""
        d = self._need_ink().direction.astype(np.float32)
        return (self._density(bed_image) @ d) / float(d @ d)

    def coverage(self, bed_image: np.ndarray) -> np.ndarray:
        """(R, R) float32 0/1: covered by ink (ink density above COVERAGE_LEVEL)."""
        return (self.ink(bed_image) > COVERAGE_LEVEL).astype(np.float32)

    def height_mm(self, bed_image: np.ndarray) -> np.ndarray:
        """(R, R) float32 ink thickness, mm (ink density x the patch's thickness, >= 0).
        ValueError if the patch's thickness was not given."""
        ink = self._need_ink()
        if ink.patch_height_mm is None:
            raise ValueError("the camera calibration measures coverage only: give the calibration patch's thickness "
                             "(--patch-height MM) to measure ink thickness")
        return np.maximum(self.ink(bed_image), 0.0) * np.float32(ink.patch_height_mm)

    def with_ink(self, bare_frame: np.ndarray, patch_frame: np.ndarray, patch_box_mm, *,
                 patch_height_mm: float | None = None) -> "CameraCalibration":
        """This calibration with an ink model from a frame of the bare bed and one with a patch
        of ink filling the bed box patch_box_mm = (x0, y0, x1, y1) mm (a printed square, or a
        placed sample), of thickness patch_height_mm if known. ValueError if the box is off the
        bed or the patch does not stand out from the bed."""
        box = _box(patch_box_mm, self.bed_size_mm)
        bare = self.rectify(bare_frame).astype(np.float32)
        patch = self.rectify(patch_frame).astype(np.float32)
        if patch_height_mm is not None and not (math.isfinite(patch_height_mm) and patch_height_mm > 0):
            raise ValueError(f"patch_height_mm must be a positive number (mm), got {patch_height_mm!r}")
        inner = _box_mask(box, self.bed_size_mm, self.bed_cells, shrink_cells=2)
        outside = ~_box_mask(box, self.bed_size_mm, self.bed_cells, shrink_cells=-3) & (bare.sum(axis=2) > 0)
        if inner.sum() < 4:
            raise ValueError(f"the patch box {list(box)} mm covers fewer than 4 whole cells of the "
                             f"{self.bed_cells}-cell bed image: make the patch larger")
        density = np.log(bare + _EPS) - np.log(patch + _EPS)
        direction = np.median(density[inner], axis=0)
        contrast = float(np.linalg.norm(direction))
        bed_noise = density[outside] if outside.any() else density[~inner]
        noise_c = float(np.sqrt(np.mean(np.sum(bed_noise ** 2, axis=1)))) if bed_noise.size else 0.0
        if contrast < max(3.0 * noise_c, 0.05):
            raise ValueError(f"the patch in {list(box)} mm does not stand out from the bare bed (optical density "
                             f"{contrast:.3f} against {noise_c:.3f} of noise): is the patch there, inside the box, "
                             f"and were both frames taken under the same light?")
        model = InkModel(bare=bare, direction=direction.astype(np.float64),
                         patch_height_mm=None if patch_height_mm is None else float(patch_height_mm),
                         noise=noise_c / contrast, patch_contrast=contrast)
        notes = {k: v for k, v in self.notes.items() if not k.startswith("_")}
        notes["patch_box_mm"] = list(box)
        return replace(self, ink_model=model, notes=notes)

    # ---- files ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (the bare bed's image goes into the file as a PNG next to it: `save`)."""
        ink = self.ink_model
        return {
            "format": FORMAT, "image_size": list(self.image_size), "bed_size_mm": self.bed_size_mm,
            "bed_cells": self.bed_cells, "homography": self.homography.tolist(),
            "camera_matrix": None if self.camera_matrix is None else self.camera_matrix.tolist(),
            "dist_coeffs": None if self.dist_coeffs is None else self.dist_coeffs.tolist(),
            "reprojection_px": _finite(self.reprojection_px), "reprojection_max_px": _finite(self.reprojection_max_px),
            "reprojection_mm": _finite(self.reprojection_mm), "corners": self.corners,
            "board": None if self.board is None else self.board.to_dict(),
            "ink": None if ink is None else {"direction": ink.direction.tolist(), "patch_height_mm": ink.patch_height_mm,
                                             "noise": ink.noise, "patch_contrast": ink.patch_contrast},
            "notes": {k: v for k, v in self.notes.items() if not k.startswith("_")},
        }

    def save(self, path: str | os.PathLike) -> list[str]:
        """Write the calibration to `path` (JSON) and, with an ink model, the bare bed's image
        beside it (`<path stem>.bare.png`, lossless). Returns the files written."""
        from PIL import Image

        path = os.fspath(path)
        d = self.to_dict()
        written = [path]
        if self.ink_model is not None:
            bare_path = os.path.splitext(path)[0] + ".bare.png"
            bare = np.clip(np.rint(self.ink_model.bare), 0, 255).astype(np.uint8)
            Image.fromarray(bare[..., ::-1].copy(), mode="RGB").save(bare_path)
            d["ink"]["bare_image"] = os.path.basename(bare_path)
            written.append(bare_path)
        folder = os.path.dirname(os.path.abspath(path))
        os.makedirs(folder, exist_ok=True)
        tmp = f"{path}.tmp{os.getpid()}"
        with open(tmp, "w") as f:
            json.dump(d, f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
        return written


def _finite(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def load_calibration(path: str | os.PathLike) -> CameraCalibration:
    """A calibration `CameraCalibration.save` wrote. ValueError naming the file and the key."""
    from PIL import Image

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"camera calibration {path}: no such file (`diwbench camera calibrate` writes one)")
    try:
        with open(path) as f:
            d = json.load(f)
    except ValueError as err:
        raise ValueError(f"camera calibration {path}: not valid JSON ({err})") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ValueError(f"camera calibration {path}: format must be {FORMAT!r}, got "
                         f"{d.get('format') if isinstance(d, dict) else type(d).__name__!r}")
    where = f"camera calibration {path}"
    try:
        H = np.asarray(d["homography"], np.float64).reshape(3, 3)
        size = tuple(int(v) for v in d["image_size"])
        bed, cells = float(d["bed_size_mm"]), int(d["bed_cells"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{where}: needs homography (3 x 3), image_size [w, h], bed_size_mm and bed_cells ({err})") \
            from None
    if not np.all(np.isfinite(H)) or len(size) != 2 or min(size) < 1 or not bed > 0 or cells < 1:
        raise ValueError(f"{where}: homography, image_size, bed_size_mm or bed_cells out of range")
    K = D = None
    if d.get("camera_matrix") is not None:
        K, D = _check_intrinsics(d["camera_matrix"], d.get("dist_coeffs"), where)
    board = Board.from_dict(d["board"], f"{where}: board") if d.get("board") else None
    ink = None
    if d.get("ink"):
        i = d["ink"]
        bare_path = os.path.join(os.path.dirname(os.path.abspath(path)), str(i.get("bare_image", "")))
        if not i.get("bare_image") or not os.path.isfile(bare_path):
            raise ValueError(f"{where}: its bare-bed image {i.get('bare_image')!r} is missing (it is written beside "
                             f"the calibration file)")
        with Image.open(bare_path) as img:
            bare = np.asarray(img.convert("RGB"), np.float32)[..., ::-1].copy()
        if bare.shape != (cells, cells, 3):
            raise ValueError(f"{where}: its bare-bed image is {bare.shape}, expected ({cells}, {cells}, 3)")
        h = i.get("patch_height_mm")
        ink = InkModel(bare=bare, direction=np.asarray(i["direction"], np.float64).reshape(3),
                       patch_height_mm=None if h is None else float(h), noise=float(i.get("noise") or 0.0),
                       patch_contrast=float(i.get("patch_contrast") or 0.0))
    nan = float("nan")
    return CameraCalibration(
        homography=H, image_size=size, bed_size_mm=bed, bed_cells=cells, camera_matrix=K, dist_coeffs=D,
        reprojection_px=d.get("reprojection_px") or nan, reprojection_max_px=d.get("reprojection_max_px") or nan,
        reprojection_mm=d.get("reprojection_mm") or nan, corners=int(d.get("corners") or 0), board=board,
        ink_model=ink, notes=dict(d.get("notes") or {}))


def _box(box_mm, bed_size_mm: float) -> tuple[float, float, float, float]:
    try:
        x0, y0, x1, y1 = (float(v) for v in box_mm)
    except (TypeError, ValueError):
        raise ValueError(f"the patch box must be 4 numbers x0, y0, x1, y1 (mm), got {box_mm!r}") from None
    if not (0 <= x0 < x1 <= bed_size_mm and 0 <= y0 < y1 <= bed_size_mm):
        raise ValueError(f"the patch box {[x0, y0, x1, y1]} mm must lie on the {bed_size_mm:g} mm bed with x0 < x1, "
                         f"y0 < y1")
    return x0, y0, x1, y1


def _box_mask(box, bed_size_mm: float, cells: int, shrink_cells: int = 0) -> np.ndarray:
    c = bed_size_mm / cells
    centres = (np.arange(cells) + 0.5) * c
    m = shrink_cells * c
    inx = (centres >= box[0] + m) & (centres <= box[2] - m)
    iny = (centres >= box[1] + m) & (centres <= box[3] - m)
    return iny[:, None] & inx[None, :]


def fit_camera(image: np.ndarray, board: Board, *, bed_size_mm: float, bed_cells: int,
               intrinsics: tuple[np.ndarray, np.ndarray] | None = None) -> CameraCalibration:
    """The camera-to-bed homography from one frame of `board` laid on the bed (and the lens's
    intrinsics (K, dist), if given). ValueError if the board is not found or the fit is
    degenerate."""
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"a camera frame must be (H, W, 3) uint8 (BGR), got {img.dtype} {img.shape}")
    found = board.detect(img)
    return fit_homography(found, (img.shape[1], img.shape[0]), bed_size_mm=bed_size_mm, bed_cells=bed_cells,
                          intrinsics=intrinsics, board=board)


def fit_homography(found: BoardDetection, image_size, *, bed_size_mm: float, bed_cells: int,
                   intrinsics=None, board: Board | None = None) -> CameraCalibration:
    """`fit_camera` from corners already found."""
    import cv2

    if found.count < 4:
        raise ValueError(f"a homography needs 4 corners or more, got {found.count}")
    K = D = None
    pts = found.image_px.reshape(-1, 1, 2)
    if intrinsics is not None:
        K, D = _check_intrinsics(*intrinsics, "intrinsics")
        pts = cv2.undistortPoints(pts, K, D, P=K)
    pts = pts.reshape(-1, 2)
    method = cv2.RANSAC if found.count >= 8 else 0
    # a corner more than a quarter square off the board's plane is a false detection
    ransac_mm = 0.25 * (board.square_mm if board is not None else 1.0)
    H, inliers = cv2.findHomography(pts, found.bed_mm, method, ransac_mm)
    if H is None or not np.all(np.isfinite(H)):
        raise ValueError(f"no homography fits the {found.count} corners found (are they all on one line?)")
    keep = inliers.reshape(-1).astype(bool) if inliers is not None else np.ones(found.count, bool)
    if keep.sum() >= 4 and not keep.all():
        H, _ = cv2.findHomography(pts[keep], found.bed_mm[keep], 0)  # a least-squares fit on the inliers
    back = cv2.perspectiveTransform(found.bed_mm.reshape(-1, 1, 2), np.linalg.inv(H)).reshape(-1, 2)
    err_px = np.linalg.norm(back - pts, axis=1)
    fwd = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), H).reshape(-1, 2)
    err_mm = np.linalg.norm(fwd - found.bed_mm, axis=1)
    w, h = (int(v) for v in image_size)
    return CameraCalibration(
        homography=H, image_size=(w, h), bed_size_mm=float(bed_size_mm), bed_cells=int(bed_cells),
        camera_matrix=K, dist_coeffs=D, reprojection_px=float(np.sqrt(np.mean(err_px[keep] ** 2))),
        reprojection_max_px=float(err_px.max()), reprojection_mm=float(np.sqrt(np.mean(err_mm[keep] ** 2))),
        corners=int(found.count), board=board, notes={"outliers": int((~keep).sum())})
