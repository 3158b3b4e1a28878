"""Calibration boards: a ChArUco board (default) or a plain checkerboard laid on the bed, where
it lies in the bed frame, its picture, and finding its corners in a camera frame (OpenCV).

    board = Board(kind="charuco", squares=(5, 5), square_mm=0.9, marker_mm=0.65, origin_mm=(0.75, 5.25))
    found = board.detect(frame_bgr)        # BoardDetection: image points (N, 2) px, bed points (N, 2) mm

Where the board lies: the printed sheet face up, its top-left corner (as printed) at
`origin_mm` in the bed frame, its top edge along the bed's +x, so that it extends toward -y
from there; `rotation_deg` turns it about that corner, counter-clockwise seen from above.
Board units are mm: a board point (x right, y down on the printed sheet) lies at

    bed = origin + (cos r * x + sin r * y,  sin r * x - cos r * y).

A ChArUco board's corners are identified by their markers, so a board partly hidden (by the
nozzle, a clip) still gives its corners their right bed positions; a checkerboard needs all its
inner corners in view, and is read the same way up only if one side has an odd number of
squares and the other an even one (OpenCV orders its corners from a corner it chooses).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

KINDS = ("charuco", "checkerboard")
DEFAULT_DICTIONARY = "DICT_4X4_50"


@dataclass(frozen=True)
class BoardDetection:
    """Corners found in one frame: image_px (N, 2) pixel positions (x right, y down), bed_mm
    (N, 2) their bed-frame positions, ids (N,) the corners' indices on the board."""

    image_px: np.ndarray
    bed_mm: np.ndarray
    ids: np.ndarray

    @property
    def count(self) -> int:
        return int(self.ids.shape[0])


@dataclass(frozen=True)
class Board:
    """A calibration board. squares: (columns, rows) of chessboard squares; square_mm their side;
    marker_mm the ArUco markers' side (ChArUco only, < square_mm); dictionary: an OpenCV ArUco
    dictionary name; origin_mm (2,), rotation_deg: where it lies on the bed (module docstring)."""

    kind: str = "charuco"
    squares: tuple[int, int] = (5, 5)
    square_mm: float = 0.9
    marker_mm: float = 0.65
    dictionary: str = DEFAULT_DICTIONARY
    origin_mm: tuple[float, float] = (0.75, 5.25)
    rotation_deg: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"board kind must be one of {list(KINDS)}, got {self.kind!r}")
        sq = tuple(self.squares)
        if len(sq) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 2 for v in sq):
            raise ValueError(f"board squares must be two whole numbers >= 2 (columns, rows), got {self.squares!r}")
        object.__setattr__(self, "squares", sq)
        for key in ("square_mm", "marker_mm"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise ValueError(f"board {key} must be a positive number (mm), got {v!r}")
        if self.kind == "charuco" and not self.marker_mm < self.square_mm:
            raise ValueError(f"board marker_mm ({self.marker_mm}) must be smaller than square_mm ({self.square_mm})")
        origin = tuple(self.origin_mm)
        if len(origin) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in origin):
            raise ValueError(f"board origin_mm must be two finite numbers (mm), got {self.origin_mm!r}")
        object.__setattr__(self, "origin_mm", tuple(float(v) for v in origin))
        if not (isinstance(self.rotation_deg, (int, float)) and math.isfinite(self.rotation_deg)):
            raise ValueError(f"board rotation_deg must be a finite number, got {self.rotation_deg!r}")
        if self.kind == "charuco":
            self._aruco_dictionary()  # a bad name fails here, naming it

    @classmethod
    def for_bed(cls, bed_size_mm: float, kind: str = "charuco", squares: int = 5) -> "Board":
        """A square board of `squares` x `squares` squares spanning 3/4 of a bed `bed_size_mm`
        wide, centred on it (the default board of `diwbench camera calibrate`)."""
        sq = round(0.75 * float(bed_size_mm) / squares, 3)
        side = sq * squares
        lo = 0.5 * (float(bed_size_mm) - side)
        return cls(kind=kind, squares=(squares, squares), square_mm=sq, marker_mm=round(0.72 * sq, 3),
                   origin_mm=(lo, lo + side))

    # ---- geometry ---------------------------------------------------------------------------
    @property
    def size_mm(self) -> tuple[float, float]:
        """(width, height) of the board, mm."""
        return self.squares[0] * self.square_mm, self.squares[1] * self.square_mm

    def board_points_mm(self) -> np.ndarray:
        """(N, 2) the inner corners in board mm (x right, y down), in OpenCV's order (row by row)."""
        cols, rows = self.squares
        ys, xs = np.mgrid[1:rows, 1:cols]
        return np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64) * self.square_mm

    def to_bed(self, board_mm) -> np.ndarray:
        """Board points (..., 2) mm -> bed-frame points (..., 2) mm."""
        p = np.asarray(board_mm, np.float64)
        r = math.radians(self.rotation_deg)
        c, s = math.cos(r), math.sin(r)
        x, y = p[..., 0], p[..., 1]
        return np.stack([self.origin_mm[0] + c * x + s * y, self.origin_mm[1] + s * x - c * y], axis=-1)

    def bed_bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo (2,), hi (2,)) the bed-frame box the board covers."""
        w, h = self.size_mm
        corners = self.to_bed(np.array([[0, 0], [w, 0], [0, h], [w, h]], np.float64))
        return corners.min(axis=0), corners.max(axis=0)

    # ---- OpenCV objects ---------------------------------------------------------------------
    def _aruco_dictionary(self):
        import cv2

        code = getattr(cv2.aruco, self.dictionary, None) if self.dictionary.startswith("DICT_") else None
        if not isinstance(code, int):
            raise ValueError(f"board dictionary {self.dictionary!r} is not an OpenCV ArUco dictionary "
                             f"(e.g. DICT_4X4_50, DICT_5X5_100, DICT_6X6_250)")
        return cv2.aruco.getPredefinedDictionary(code)

    def _charuco(self):
        import cv2

        return cv2.aruco.CharucoBoard(self.squares, float(self.square_mm), float(self.marker_mm),
                                      self._aruco_dictionary())

    def image(self, px_per_mm: float, margin_mm: float = 0.0) -> np.ndarray:
        """The board as printed, uint8 grey (H, W) at `px_per_mm`, with a white margin; row 0
        is the sheet's top edge. Print it at that scale (or show it to a virtual camera)."""
        import cv2

        w_mm, h_mm = self.size_mm
        m = int(round(margin_mm * px_per_mm))
        w, h = int(round(w_mm * px_per_mm)), int(round(h_mm * px_per_mm))
        if self.kind == "charuco":
            img = self._charuco().generateImage((w, h), marginSize=0, borderBits=1)
        else:
            ys, xs = np.mgrid[0:h, 0:w]
            cell = ((xs / px_per_mm // self.square_mm) + (ys / px_per_mm // self.square_mm)) % 2
            img = np.where(cell == 0, 0, 255).astype(np.uint8)
        return cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255)

    # ---- detection --------------------------------------------------------------------------
    def detect(self, image: np.ndarray) -> BoardDetection:
        """The board's inner corners in `image` (BGR or grey uint8), to sub-pixel precision.
        ValueError saying what was found if fewer than 4 corners (or, for a checkerboard, not
        all of them) are found."""
        import cv2

        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim not in (2, 3):
            raise ValueError(f"board detection needs a uint8 image (H, W) or (H, W, 3), got {img.dtype} {img.shape}")
        grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        pts = self.board_points_mm()
        if self.kind == "charuco":
            detector = cv2.aruco.CharucoDetector(self._charuco())
            corners, ids, markers, marker_ids = detector.detectBoard(grey)
            n_markers = 0 if marker_ids is None else len(marker_ids)
            if ids is None or len(ids) < 4:
                raise ValueError(f"ChArUco board {self.squares[0]}x{self.squares[1]} ({self.dictionary}): found "
                                 f"{0 if ids is None else len(ids)} corners and {n_markers} markers, need 4 corners "
                                 f"or more; is the board in view, lit evenly and in focus?")
            ids = ids.reshape(-1).astype(np.int64)
            image_px = corners.reshape(-1, 2).astype(np.float64)
        else:
            pattern = (self.squares[0] - 1, self.squares[1] - 1)
            ok, corners = cv2.findChessboardCorners(grey, pattern, cv2.CALIB_CB_ADAPTIVE_THRESH
                                                    | cv2.CALIB_CB_NORMALIZE_IMAGE)
            if not ok:
                raise ValueError(f"checkerboard with {pattern[0]}x{pattern[1]} inner corners: not all found; is the "
                                 f"whole board in view, lit evenly and in focus?")
            corners = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1),
                                       (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-3))
            image_px = corners.reshape(-1, 2).astype(np.float64)
            ids = np.arange(len(image_px), dtype=np.int64)
        return BoardDetection(image_px=image_px, bed_mm=self.to_bed(pts[ids]), ids=ids)

    # ---- files ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("extra")
        d["squares"], d["origin_mm"] = list(self.squares), list(self.origin_mm)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "board") -> "Board":
        known = {"kind", "squares", "square_mm", "marker_mm", "dictionary", "origin_mm", "rotation_deg"}
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected a table of board settings, got {type(d).__name__}")
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{where}: unknown keys {unknown}; known: {sorted(known)}")
        try:
            return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})
        except ValueError as err:
            raise ValueError(f"{where}: {err}") from None
