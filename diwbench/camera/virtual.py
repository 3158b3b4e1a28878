"""The virtual camera: a camera looking at a simulated bed as a real one looks at a printer's,
off-axis with perspective, uneven light, shading, lens blur, distortion and sensor noise.

    cam = VirtualCamera(make_renderer(VirtualCameraSettings(), bed_size_mm=6.0), heights=plant.deposit_mm)
    cam.show(board)          # a calibration board laid on the bed (diwbench.camera.board)
    frame = cam.read()       # Frame: (480, 640, 3) uint8 BGR of the bed as it is now
    cam.hide()
    cam.close()              # frees the renderer's GL context, if it has one

Renderers share one interface (`BedRenderer`: `render(height_mm, pattern) -> (H, W, 3) uint8
BGR`, `intrinsics()`, `pattern(board)`, `name`, `close()`), one pinhole camera, lens and sensor
(`diwbench.camera.virtual_lens`) and one texture of the bed (`diwbench.camera.virtual_bed`: the
plate's albedo with a faint grain, or a board's sheet where one is shown; the ink over it as a
translucent layer that passes exp(-a h) of the light per colour channel, a of
`ink_absorption_per_mm`; a light that falls off across the bed):

- `ProjectionRenderer` (here, needs only OpenCV): the texture with Lambert shading from the
  heightfield's normals under a light from one side, projected by the homography of the
  pinhole camera (`cv2.warpPerspective`, `supersample` times finer, then averaged down). The
  ink is drawn flat on the bed, where a camera sees a bead's top about h tan(tilt) past its
  footprint (0.09 mm for 0.2 mm at the default 25 degrees), so the whole picture, ink and
  all, is a homography of the bed.
- `MujocoRenderer` (`diwbench.camera.render_mujoco`, where an OpenGL backend exists: EGL or
  OSMesa): MuJoCo's renderer draws the deposit as an hfield geom, its elevation the heights
  (shaded by MuJoCo's light, the bead standing up), its texture the bed's, the ink's colour
  exp(-a h) following the heights texel by texel, both uploaded as they change; a MuJoCo camera
  at the pinhole camera's pose and field of view.

Both then blur (the lens's depth of field), distort radially (k1, k2), vignette and add sensor
noise. `make_renderer(kind=...)` picks one: "projection", "mujoco" (GLBackendError, naming the
backends tried and how to get one, where none makes a context) or "auto" (MuJoCo where an
OpenGL backend makes a context: MUJOCO_GL if set, else egl then osmesa, probed once a process;
the projection otherwise). A `virtual://` camera URL's `renderer=` option is that kind; its
default is the projection, whose frames the project's calibrations and timings were made with.

The camera's intrinsics (`intrinsics()`) are known exactly, so a test can calibrate it with or
without them. Faults for tests, as options of a `virtual://` camera URL: `freeze_after=N` (from
frame N on the same old frame comes back, with its old capture time: a stalled camera),
`lost_after=N` (from read N on, CameraError: an unplugged one), `noise`, `blur_px`, `seed`.
"""

from __future__ import annotations

import threading
import time
import urllib.parse
from dataclasses import dataclass, fields, replace
from typing import Callable, Protocol

import numpy as np

from diwbench.camera.source import CameraError, Frame
from diwbench.camera.virtual_bed import BedRendererParts, BedTexture, Pattern
from diwbench.camera.virtual_lens import OUTSIDE_GREY, LensAndSensor, pinhole_camera


@dataclass(frozen=True)
class VirtualCameraSettings:
    """Units mm, degrees, pixels. The camera sits `distance_mm` from the point `look_at_mm`
    (default: the bed's centre), `tilt_deg` from straight above, on the side `azimuth_deg`
    (0: +x), turned `roll_deg` about its axis; `fov_deg` its horizontal field of view (None:
    the bed's side x `view_margin` fills the image's width). k1, k2: radial distortion
    (OpenCV's model). blur_px: the lens blur's Gaussian sigma, noise: the sensor's in grey
    levels. light: azimuth and elevation of the light (deg), `ambient` its share that comes
    from everywhere, `falloff` how much darker the bed's far side is, `vignette` the image
    corners' loss. Colours are B, G, R in [0, 1]."""

    width: int = 640
    height: int = 480
    distance_mm: float = 60.0
    tilt_deg: float = 25.0
    azimuth_deg: float = 210.0
    roll_deg: float = 4.0
    fov_deg: float | None = None
    view_margin: float = 1.35
    look_at_mm: tuple[float, float] | None = None
    k1: float = -0.05
    k2: float = 0.0
    blur_px: float = 0.8
    noise: float = 1.5
    light_azimuth_deg: float = 135.0
    light_elevation_deg: float = 45.0
    ambient: float = 0.35
    falloff: float = 0.15
    vignette: float = 0.25
    bed_bgr: tuple[float, float, float] = (0.80, 0.80, 0.78)
    grain: float = 0.02
    ink_absorption_per_mm: tuple[float, float, float] = (2.0, 7.0, 10.0)
    sheet_white: float = 0.92
    sheet_black: float = 0.06
    exposure: float = 255.0
    supersample: int = 1
    seed: int = 0

    def __post_init__(self):
        for key in ("width", "height", "supersample"):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"virtual camera {key} must be a whole number >= 1, got {v!r}")
        if not 0 <= self.tilt_deg < 80:
            raise ValueError(f"virtual camera tilt_deg must be in [0, 80) (degrees from straight above), got "
                             f"{self.tilt_deg!r}")
        if not self.distance_mm > 0:
            raise ValueError(f"virtual camera distance_mm must be > 0, got {self.distance_mm!r}")
        for key in ("blur_px", "noise", "grain", "falloff", "vignette"):
            if not getattr(self, key) >= 0:
                raise ValueError(f"virtual camera {key} must be >= 0, got {getattr(self, key)!r}")


class BedRenderer(Protocol):
    """What a virtual camera draws with: the frame (H, W, 3) uint8 BGR of a bed with deposit
    heights `height_mm` (R, R) mm (bed image layout), and a sheet laid on it (`pattern`: the
    texture a `VirtualCamera.show` made, or None). `name` says which renderer it is; `close`
    frees what it holds (a GL context)."""

    name: str

    def render(self, height_mm: np.ndarray, pattern: "Pattern | None" = None) -> np.ndarray: ...

    def intrinsics(self) -> tuple[np.ndarray, np.ndarray]: ...

    def pattern(self, board, sheet_margin_mm: float | None = None) -> "Pattern": ...

    def close(self) -> None: ...


class ProjectionRenderer(BedRendererParts):
    """The OpenCV projection of the shaded heightfield (module docstring). `camera` its pinhole
    geometry, `bed` the bed's texture, `lens` the lens and sensor."""

    name = "projection"

    def __init__(self, settings: VirtualCameraSettings, *, bed_size_mm: float):
        self.s = settings
        self.bed_size_mm = float(bed_size_mm)
        self.camera = pinhole_camera(settings, self.bed_size_mm)
        self.bed = BedTexture(settings, self.camera, self.bed_size_mm)
        self.lens = LensAndSensor(settings, self.camera)
        # bed texture px -> the supersampled camera's pixels
        ss = settings.supersample
        S = np.diag([ss, ss, 1.0])
        S[0, 2] = S[1, 2] = 0.5 * (ss - 1)
        self._tex_to_big = S @ self.camera.bed_to_image @ np.linalg.inv(self.bed.bed_to_tex)

    def render(self, height_mm: np.ndarray, pattern: Pattern | None = None) -> np.ndarray:
        import cv2

        s, bed = self.s, self.bed
        hh = bed.heights(height_mm)
        albedo = bed.albedo_under(pattern)
        # all in float32 (python scalars do not widen numpy's float32 arrays)
        lx, ly, lz = (float(v) for v in bed.light)
        gy, gx = np.gradient(hh, np.float32(1.0 / bed.px_per_mm))
        lam = (lz - lx * gx - ly * gy) / np.sqrt(gx * gx + gy * gy + np.float32(1.0))
        shade = s.ambient + ((1 - s.ambient) / lz) * np.maximum(lam, np.float32(0.0))
        tex = albedo * bed.ink_transmission(hh) * (shade * bed.light_field)[..., None]
        big = cv2.warpPerspective(tex.astype(np.float32), self._tex_to_big,
                                  (s.width * s.supersample, s.height * s.supersample),
                                  flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                  borderValue=(OUTSIDE_GREY,) * 3)
        img = cv2.resize(big, (s.width, s.height), interpolation=cv2.INTER_AREA) if s.supersample > 1 else big
        return self.lens.apply(img)



RENDERERS = ("auto", "mujoco", "projection")
"""The renderers `make_renderer` and a virtual:// URL's `renderer=` option name."""


def make_renderer(settings: VirtualCameraSettings, *, bed_size_mm: float, kind: str = "auto") -> BedRenderer:
    """The renderer `kind` names: "projection" (`ProjectionRenderer`, OpenCV only), "mujoco"
    (`diwbench.camera.render_mujoco.MujocoRenderer`; GLBackendError, a CameraError, naming the
    OpenGL backends tried and how to get one, where none can make a context), or "auto": MuJoCo
    where an OpenGL backend can make a context (found once a process: `probe_gl`), else the
    projection. Its `name` says which it is."""
    if kind not in RENDERERS:
        raise ValueError(f"virtual camera renderer must be one of {list(RENDERERS)}, got {kind!r}")
    if kind == "projection":
        return ProjectionRenderer(settings, bed_size_mm=bed_size_mm)
    from diwbench.camera.render_mujoco import MujocoRenderer, probe_gl

    if kind == "auto" and probe_gl().backend is None:
        return ProjectionRenderer(settings, bed_size_mm=bed_size_mm)
    return MujocoRenderer(settings, bed_size_mm=bed_size_mm)


class VirtualCamera:
    """A camera source (`read() -> Frame`) on a renderer, of the bed whose heights
    `heights()` returns ((R, R) mm, now). Thread-safe: a control loop and a viewer may read it
    at once. freeze_after / lost_after: faults (module docstring)."""

    def __init__(self, renderer: BedRenderer, heights: Callable[[], np.ndarray], *,
                 freeze_after: int | None = None, lost_after: int | None = None,
                 clock: Callable[[], float] = time.monotonic, name: str = "virtual camera"):
        self.renderer, self.heights, self.name = renderer, heights, name
        self.freeze_after, self.lost_after = freeze_after, lost_after
        self._clock = clock
        self._pattern: Pattern | None = None
        self._lock = threading.Lock()
        self._count = 0
        self._last: Frame | None = None

    def show(self, board, sheet_margin_mm: float | None = None) -> None:
        """Lay `board` (a `diwbench.camera.board.Board`) on the bed, in view, until `hide`."""
        self._pattern = self.renderer.pattern(board, sheet_margin_mm)

    def hide(self) -> None:
        self._pattern = None

    def intrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        return self.renderer.intrinsics()

    def read(self) -> Frame:
        with self._lock:
            n = self._count
            self._count += 1
            if self.lost_after is not None and n >= self.lost_after:
                raise CameraError(f"{self.name}: lost (the lost_after={self.lost_after} fault)")
            if self.freeze_after is not None and n >= self.freeze_after and self._last is not None:
                return self._last
            heights = np.asarray(self.heights())
            t = self._clock()  # the exposure: the bed as it is now (the render is the sensor's readout)
            image = self.renderer.render(heights, self._pattern)
            self._last = Frame(image, t, n)
            return self._last

    def close(self) -> None:
        """Free what the renderer holds (MuJoCo's GL context; a later read makes a new one)."""
        close = getattr(self.renderer, "close", None)
        if close is not None:
            close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_CAMERA_OPTIONS = {"freeze_after": int, "lost_after": int}
DEFAULT_RENDERER = "projection"
"""A virtual:// camera's renderer unless its URL says (`renderer=`)."""


def virtual_camera_from_url(url: str, scene, **settings) -> VirtualCamera:
    """The virtual camera of a `virtual://?option=value&...` URL looking at `scene` (an object
    with `deposit_mm()` and `bed_size_mm`, as the virtual printer's plant). Options: the faults
    freeze_after, lost_after, any `VirtualCameraSettings` field (numbers) and `renderer`
    (`make_renderer`'s kind: projection, the default, mujoco or auto); CameraError naming an
    unknown or bad one."""
    parts = urllib.parse.urlsplit(url if "://" in url else "virtual://")
    if parts.scheme != "virtual" or parts.netloc or parts.path not in ("", "/"):
        raise CameraError(f"a virtual camera's URL is virtual://[?option=value&...], got {url!r}")
    known = {f.name: f for f in fields(VirtualCameraSettings)}
    faults, cfg, kind = {}, dict(settings), DEFAULT_RENDERER
    for key, value in urllib.parse.parse_qsl(parts.query, keep_blank_values=True):
        try:
            if key == "renderer":
                if value not in RENDERERS:
                    raise CameraError(f"virtual:// option renderer={value!r}: one of {', '.join(RENDERERS)}")
                kind = value
            elif key in _CAMERA_OPTIONS:
                faults[key] = _CAMERA_OPTIONS[key](value)
            elif key in known and key not in ("bed_bgr", "ink_absorption_per_mm", "look_at_mm"):
                default = getattr(VirtualCameraSettings, key, None)
                cfg[key] = int(value) if isinstance(default, int) and not isinstance(default, bool) else float(value)
            else:
                raise CameraError(f"virtual:// option {key!r} is unknown; known: "
                                  f"{sorted(set(_CAMERA_OPTIONS) | {'renderer'} | set(known) - {'bed_bgr', 'ink_absorption_per_mm', 'look_at_mm'})}")
        except ValueError:
            raise CameraError(f"virtual:// option {key}={value!r}: not a number") from None
    try:
        s = replace(VirtualCameraSettings(), **cfg)
    except (TypeError, ValueError) as err:
        raise CameraError(f"virtual camera {url!r}: {err}") from None
    renderer = make_renderer(s, bed_size_mm=scene.bed_size_mm, kind=kind)
    return VirtualCamera(renderer, scene.deposit_mm, name=f"virtual camera {url}", **faults)


class StaticBed:
    """A bed without a simulator behind it, for a virtual camera to look at: heights (R, R) mm
    that stay as they are set (`place_patch`, `clear`); the plant interface of the virtual
    printer's `SimPlant` that calibration needs."""

    def __init__(self, bed_size_mm: float, bed_cells: int):
        self.bed_size_mm, self.bed_cells = float(bed_size_mm), int(bed_cells)
        self.heights = np.zeros((self.bed_cells, self.bed_cells), np.float32)

    def deposit_mm(self) -> np.ndarray:
        return self.heights

    def place_patch(self, box_mm, height_mm: float) -> None:
        x0, y0, x1, y1 = (float(v) for v in box_mm)
        c = (np.arange(self.bed_cells) + 0.5) * self.bed_size_mm / self.bed_cells
        mask = ((c[:, None] >= y0) & (c[:, None] <= y1)) & ((c[None, :] >= x0) & (c[None, :] <= x1))
        self.heights = np.where(mask, np.maximum(self.heights, float(height_mm)), self.heights).astype(np.float32)

    def clear(self) -> None:
        self.heights = np.zeros_like(self.heights)


def default_patch_box(bed_size_mm: float) -> tuple[float, float, float, float]:
    """The calibration patch's box on a bed `bed_size_mm` wide: its middle half, mm."""
    q = 0.25 * float(bed_size_mm)
    return (q, q, 3 * q, 3 * q)


def calibrate_virtual(camera: VirtualCamera, plant, *, board=None, patch_box_mm=None, patch_height_mm: float = 0.2,
                      use_intrinsics: bool = True):
    """Calibrate a virtual camera from its own frames, as on a printer: a board laid on the
    empty bed (the homography), a frame of the bare bed, and one with a patch of ink
    `patch_height_mm` thick placed in `patch_box_mm` (the plant's `place_patch`, wiped off
    after). The plant's deposit must be empty. Returns (calibration, {"board", "bare", "patch"}
    frames)."""
    from diwbench.camera.board import Board
    from diwbench.camera.calibration import fit_camera

    if float(np.max(plant.deposit_mm())) > 0:
        raise ValueError("calibrate the virtual camera on an empty bed (the plant holds ink)")
    board = board or Board.for_bed(plant.bed_size_mm)
    box = patch_box_mm or default_patch_box(plant.bed_size_mm)
    camera.show(board)
    try:
        board_frame = camera.read().image
    finally:
        camera.hide()
    cal = fit_camera(board_frame, board, bed_size_mm=plant.bed_size_mm, bed_cells=plant.bed_cells,
                     intrinsics=camera.intrinsics() if use_intrinsics else None)
    bare = camera.read().image
    plant.place_patch(box, patch_height_mm)
    try:
        patch = camera.read().image
    finally:
        plant.clear()
    cal = cal.with_ink(bare, patch, box, patch_height_mm=patch_height_mm)
    return cal, {"board": board_frame, "bare": bare, "patch": patch}
