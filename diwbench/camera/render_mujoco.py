"""The virtual camera drawn by MuJoCo's OpenGL renderer (`mjr_render`), where an OpenGL backend
exists (EGL or OSMesa, headless), behind the interface of the OpenCV projection
(`diwbench.camera.virtual.BedRenderer`).

    with MujocoRenderer(VirtualCameraSettings(), bed_size_mm=6.0) as r:
        frame = r.render(heights_mm)        # (480, 640, 3) uint8 BGR

**The scene** (built in code, `mujoco.MjSpec`; units mm): one `hfield` geom over the part of the
plate in view (the region of the bed's texture, `diwbench.camera.virtual_bed`), its elevation the
deposit's heights sampled every HFIELD_TEXELS texels (about 3 px), so that MuJoCo's light shades
the bead (a normal per triangle, as MuJoCo draws hfields). The geom carries the bed's texture:
per texel, the plate's albedo (or the board's sheet where a pattern is shown) x the ink's
transmission exp(-a h) (h the deposit there, a `ink_absorption_per_mm` per channel) x the light's
falloff across the bed. The ink's optical density thus follows its thickness, and the
thickness-from-intensity calibration reads it as on the projection. Texture and elevation are
recomputed and uploaded (`mjr_uploadTexture`, `model.hfield_data` + `mjr_uploadHField`) when
the heights or the sheet change. The texture is the hfield's own, the hfield opaque: MuJoCo
maps a 2-D texture onto an hfield from its local x, y, one copy over the geom's extent (texrepeat
1 1), so an hfield as large as the texture's region lays each texel on its bed point; a plate
seen through a transparent hfield would lose the shading of the bead. One directional light
from `light_azimuth_deg`, `light_elevation_deg`, `ambient` of it from everywhere (no headlight,
shadows or specular), lights the flat bed to 1 / LIGHT_HEADROOM of full scale, so that a slope
facing it may be up to LIGHT_HEADROOM times brighter before OpenGL clips it; the frame read is
scaled back by LIGHT_HEADROOM.

**The camera**: a MuJoCo camera at the pinhole camera's pose (`diwbench.camera.virtual_lens`),
`fovy` its vertical field of view. MuJoCo's perspective has square pixels and its principal
point at the image's centre, so `intrinsics()` (the projection's K and distortion) describe the
frames exactly. The frame is read at `supersample` times the size (the only anti-aliasing, as
on the projection), averaged down, then blurred, distorted (k1, k2), vignetted, exposed and
given sensor noise as on the projection (`LensAndSensor`). Unlike the projection, which draws
the ink flat on the bed, the bead stands up here: its top is seen about h tan(tilt) past its
footprint, away from the camera (0.09 mm, 2.5 cells of a 6 mm 160-cell bed, for 0.2 mm at the
default 25 degrees), and its near side shows. A frame takes about 0.1 s at 640 x 480 and 0.03 s
at 320 x 240 with the heights changing, on Mesa's llvmpipe (EGL on 2 CPU cores).

**The GL context** is made on the first frame, on a thread the renderer owns: all its GL calls
run there, so `render` may be called from any thread, and renderers side by side do not make
each other's contexts current. `close()` (or leaving a `with` block)
frees it; a later frame makes a new one. **The backend**: MUJOCO_GL if set (egl, osmesa, glfw),
else the first of egl, osmesa that makes a context, tried once a process, in a subprocess
(`probe_gl`), since PyOpenGL serves one platform a process. `mujoco.Renderer` is not used: it
takes its backend from MUJOCO_GL as it was when `mujoco` was first imported, which the project
does long before it makes a camera.
"""

from __future__ import annotations

import concurrent.futures
import importlib
import math
import os
import subprocess
import sys
import threading
import weakref
from dataclasses import dataclass

import numpy as np

from diwbench.camera.source import CameraError
from diwbench.camera.virtual_bed import BedRendererParts, BedTexture, Pattern, check_heights
from diwbench.camera.virtual_lens import LensAndSensor, pinhole_camera

BACKENDS = ("egl", "osmesa")
"""The headless OpenGL backends tried, in this order, where MUJOCO_GL is not set."""
LIGHT_HEADROOM = 1.25
"""How much brighter than the flat bed a slope facing the light may be lit before OpenGL clips it."""
HFIELD_TEXELS = 4
"""The hfield's grid spacing, in texels of the bed's texture (about 1.2 texels a pixel)."""
_MODULES = {"egl": "egl", "osmesa": "osmesa", "glfw": "glfw", "glx": "glfw"}
_OFF = ("disable", "disabled", "off", "false", "0")
HOW_TO_GET_ONE = ("for one, install EGL (a GPU's driver, or Mesa's software one: apt-get install libegl1 "
                  "libgl1-mesa-dri) and set MUJOCO_GL=egl, or OSMesa (apt-get install libosmesa6) and set "
                  "MUJOCO_GL=osmesa; both need PyOpenGL (pip install PyOpenGL). Or use renderer=projection, which "
                  "needs only OpenCV")


class GLBackendError(CameraError):
    """MuJoCo's renderer cannot run here: no OpenGL backend can make a context (the message
    names the backends tried, why each failed, and how to get one)."""


@dataclass(frozen=True)
class GLProbe:
    """What `probe_gl` found: `backend` the first that made a context (None: none did), and
    `tried` ((backend, why it failed), ...) those before it."""

    backend: str | None
    tried: tuple[tuple[str, str], ...]

    def problem(self) -> str:
        """Why MuJoCo's renderer cannot run here, and how to make it run."""
        tried = "; ".join(f"{b}: {why}" for b, why in self.tried) or "none to try"
        return f"MuJoCo's renderer has no OpenGL backend here (tried {tried}); {HOW_TO_GET_ONE}"


_PROBE = r"""
import importlib, os, sys
try:
    ctx = importlib.import_module("mujoco." + sys.argv[1]).GLContext(16, 16)
    ctx.make_current()
    import mujoco
    con = mujoco.MjrContext(mujoco.MjModel.from_xml_string("<mujoco/>"), mujoco.mjtFontScale.mjFONTSCALE_100.value)
    con.free()
    ctx.free()
except BaseException as err:
    print(f"{type(err).__name__}: {err}".strip(), flush=True)
    os._exit(1)
print("ok", flush=True)
os._exit(0)
"""
_probes: dict[str, GLProbe] = {}
_probe_lock = threading.Lock()


def _candidates() -> tuple[tuple[str, ...], tuple[tuple[str, str], ...]]:
    """(backends to try, (backend, why not) for what MUJOCO_GL rules out)."""
    want = os.environ.get("MUJOCO_GL", "").strip().lower()
    if not want:
        return BACKENDS, ()
    if want in _OFF:
        return (), (("MUJOCO_GL", f"MUJOCO_GL={want} turns MuJoCo's rendering off"),)
    if want not in _MODULES:
        return (), (("MUJOCO_GL", f"MUJOCO_GL={want} is not a backend MuJoCo knows (egl, osmesa, glfw)"),)
    return (want,), ()


def _in_process_conflict(backend: str) -> str | None:
    """Why this process cannot use `backend`, if PyOpenGL is set to another platform here
    (mujoco.egl sets PYOPENGL_PLATFORM=egl, mujoco.osmesa =osmesa, and each refuses another)."""
    if backend not in ("egl", "osmesa"):
        return None
    env = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if env and env != backend:
        return f"PYOPENGL_PLATFORM={env} in this process, and PyOpenGL serves one platform a process"
    return None


def _probe_one(backend: str) -> str | None:
    """None if `backend` makes a context and a MuJoCo render context in a fresh process, else why not."""
    env = {**os.environ, "MUJOCO_GL": backend}
    if backend in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = backend
    try:
        r = subprocess.run([sys.executable, "-c", _PROBE, _MODULES[backend]], env=env, capture_output=True, text=True,
                           timeout=120)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"the probe did not run ({err})"
    if r.returncode == 0:
        return None
    lines = [ln for ln in (r.stdout + "\n" + r.stderr).splitlines() if ln.strip()]
    return lines[-1].strip() if lines else f"the probe exited with {r.returncode}"


def probe_gl() -> GLProbe:
    """The OpenGL backend MuJoCo's renderer uses in this process (module docstring), found once
    for each value of MUJOCO_GL and kept."""
    key = os.environ.get("MUJOCO_GL", "")
    with _probe_lock:
        if key not in _probes:
            candidates, tried = _candidates()
            found = None
            for backend in candidates:
                why = _in_process_conflict(backend) or _probe_one(backend)
                if why is None:
                    found = backend
                    break
                tried += ((backend, why),)
            _probes[key] = GLProbe(found, tried)
        return _probes[key]


def gl_backend() -> str | None:
    """The OpenGL backend MuJoCo's renderer would use here (`probe_gl`), or None."""
    return probe_gl().backend


def _scene(settings, camera, bed: BedTexture, hfield_shape: tuple[int, int]):
    """The compiled MjModel: the bed's hfield with its texture, the camera, the light."""
    import mujoco

    s = settings
    ss = s.supersample
    rows, cols = bed.shape
    width_mm, height_mm = bed.size_mm
    spec = mujoco.MjSpec()
    spec.modelname = "diwbench_virtual_camera"
    spec.visual.global_.offwidth = s.width * ss
    spec.visual.global_.offheight = s.height * ss
    spec.visual.quality.offsamples = 0  # anti-aliasing is `supersample`'s, as on the projection
    head = spec.visual.headlight
    head.active = 0
    head.ambient = head.diffuse = head.specular = [0.0, 0.0, 0.0]
    spec.stat.extent = 10.0 * s.distance_mm  # near and far planes: 0.01 and 100 x the camera's distance
    spec.visual.map.znear = 0.001
    spec.visual.map.zfar = 10.0
    tex = spec.add_texture(name="bed", type=mujoco.mjtTexture.mjTEXTURE_2D, width=cols, height=rows, nchannel=3)
    tex.colorspace = mujoco.mjtColorSpace.mjCOLORSPACE_LINEAR
    tex.data = bytes(rows * cols * 3)
    mat = spec.add_material(name="bed", specular=0.0, shininess=0.0, reflectance=0.0)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "bed"
    nrow, ncol = hfield_shape
    spec.add_hfield(name="deposit", size=[0.5 * width_mm, 0.5 * height_mm, 1.0, 0.05], nrow=nrow, ncol=ncol,
                    userdata=[0.0] * (nrow * ncol))
    centre = bed.origin_mm + 0.5 * np.array([width_mm, height_mm])
    spec.worldbody.add_geom(name="bed", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="deposit", material="bed",
                            pos=[float(centre[0]), float(centre[1]), 0.0], contype=0, conaffinity=0)
    cam = spec.worldbody.add_camera(name="camera", pos=camera.position_mm.tolist(), fovy=camera.fovy_deg)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = np.concatenate([camera.R[0], -camera.R[1]]).tolist()  # MuJoCo's camera: y up, looking down -z
    toward = bed.light
    light = spec.worldbody.add_light(name="light", pos=(camera.position_mm + 100.0 * toward).tolist(),
                                     dir=(-toward).tolist(), castshadow=False)
    if hasattr(light, "type"):
        light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    else:  # MuJoCo before the light types
        light.directional = True
    light.ambient = [s.ambient / LIGHT_HEADROOM] * 3
    light.diffuse = [(1 - s.ambient) / float(toward[2]) / LIGHT_HEADROOM] * 3
    light.specular = [0.0, 0.0, 0.0]
    return spec.compile()


class _GL:
    """A GL context and MuJoCo's render context for one model (made and used on one thread)."""

    def __init__(self, model, backend: str, width: int, height: int):
        import mujoco

        try:
            cls = importlib.import_module(f"mujoco.{_MODULES[backend]}").GLContext
            self.ctx = cls(width, height)
            self.ctx.make_current()
            self.con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50.value)
        except Exception as err:  # the driver's or MuJoCo's own error, whatever its type
            raise GLBackendError(f"MuJoCo's renderer: {backend} made no GL context in this process "
                                 f"({type(err).__name__}: {err}); {HOW_TO_GET_ONE}") from None
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self.con)
        self.data = mujoco.MjData(model)
        mujoco.mj_forward(model, self.data)
        self.scene = mujoco.MjvScene(model, maxgeom=8)
        self.option = mujoco.MjvOption()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.camera.fixedcamid = 0
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self.pixels = np.empty((height, width, 3), np.uint8)

    def draw(self, model, texture: np.ndarray | None, hfield: np.ndarray | None) -> np.ndarray:
        """The frame (H, W, 3) uint8 RGB, row 0 at the top, after uploading the texture (rows,
        cols, 3) uint8 RGB (row 0 at the bed's +y edge) and the hfield (nrow, ncol) mm, if given."""
        import mujoco

        if texture is not None:
            model.tex_data[:] = texture.reshape(-1)
            mujoco.mjr_uploadTexture(model, self.con, 0)
        if hfield is not None:
            model.hfield_data[:] = hfield.reshape(-1)
            mujoco.mjr_uploadHField(model, self.con, 0)
        flags = self.scene.flags
        mujoco.mjv_updateScene(model, self.data, self.option, None, self.camera, mujoco.mjtCatBit.mjCAT_ALL.value,
                               self.scene)
        for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_FOG", "mjRND_HAZE"):
            if hasattr(mujoco.mjtRndFlag, flag):
                flags[getattr(mujoco.mjtRndFlag, flag)] = 0
        mujoco.mjr_render(self.rect, self.scene, self.con)
        mujoco.mjr_readPixels(self.pixels, None, self.rect, self.con)
        return self.pixels[::-1].copy()  # OpenGL's rows run bottom up

    def free(self) -> None:
        self.con.free()
        self.ctx.free()


def _shut(state: dict) -> None:
    """Free a renderer's GL context on its thread and stop the thread (also when the renderer is
    collected without `close`)."""
    pool, gl = state.pop("pool", None), state.pop("gl", None)
    if pool is None:
        return
    if gl is not None:
        try:
            pool.submit(gl.free).result()
        except Exception:  # a context that cannot be freed is gone with the thread anyway
            pass
    pool.shutdown(wait=True)


class MujocoRenderer(BedRendererParts):
    """The virtual camera rendered by MuJoCo (module docstring); the interface of
    `ProjectionRenderer`. GLBackendError where no OpenGL backend can make a context."""

    name = "mujoco"

    def __init__(self, settings, *, bed_size_mm: float):
        probe = probe_gl()
        if probe.backend is None:
            raise GLBackendError(probe.problem())
        self.backend = probe.backend
        self.s = settings
        self.bed_size_mm = float(bed_size_mm)
        self.camera = pinhole_camera(settings, self.bed_size_mm)
        self.bed = BedTexture(settings, self.camera, self.bed_size_mm)
        self.lens = LensAndSensor(settings, self.camera)
        rows, cols = self.bed.shape
        self.hfield_shape = (int(math.ceil(rows / HFIELD_TEXELS)) + 1, int(math.ceil(cols / HFIELD_TEXELS)) + 1)
        self.model = _scene(settings, self.camera, self.bed, self.hfield_shape)
        self._state: dict = {}
        self._lock = threading.Lock()
        self._shown: tuple | None = None  # the heights and sheet last uploaded
        self._finalizer = weakref.finalize(self, _shut, self._state)

    def _hfield(self, h: np.ndarray) -> np.ndarray:
        """The heights (R, R) mm sampled at the hfield's grid points, (nrow, ncol) float32 mm."""
        import cv2

        nrow, ncol = self.hfield_shape
        width_mm, height_mm = self.bed.size_mm
        cell = self.bed_size_mm / h.shape[0]
        dx, dy = width_mm / (ncol - 1), height_mm / (nrow - 1)
        x0, y0 = self.bed.origin_mm
        # hfield grid point (c, r) -> bed cell (OpenCV pixel centres); row 0 at the bed's -y edge
        m = np.array([[dx / cell, 0, x0 / cell - 0.5], [0, dy / cell, y0 / cell - 0.5]])
        return cv2.warpAffine(np.maximum(h, 0), m, (ncol, nrow), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)

    def _texture(self, h: np.ndarray, pattern: Pattern | None) -> np.ndarray:
        """The bed's texture (rows, cols, 3) uint8 RGB, row 0 at the bed's +y edge (MuJoCo maps
        texture row 0 to the hfield's +y side): albedo x exp(-a h) x the light's falloff."""
        bed = self.bed
        colour = bed.albedo_under(pattern) * bed.ink_transmission(bed.heights(h)) * bed.light_field[..., None]
        return np.rint(np.clip(colour[::-1, :, ::-1], 0.0, 1.0) * 255.0).astype(np.uint8)

    def _gl_call(self, fn, *args):
        """Run fn(gl, *args) on the renderer's GL thread, making the context first if need be."""
        if "pool" not in self._state:
            self._state["pool"] = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="diwbench-mujoco-gl")
        pool = self._state["pool"]
        if "gl" not in self._state:
            s = self.s
            try:
                self._state["gl"] = pool.submit(_GL, self.model, self.backend, s.width * s.supersample,
                                                s.height * s.supersample).result()
            except BaseException:
                _shut(self._state)
                raise
            self._shown = None
        return pool.submit(fn, self._state["gl"], *args).result()

    def render(self, height_mm: np.ndarray, pattern: Pattern | None = None) -> np.ndarray:
        """The frame (H, W, 3) uint8 BGR of the bed with deposit `height_mm` (R, R) mm and `pattern`."""
        import cv2

        s = self.s
        h = check_heights(height_mm)
        with self._lock:
            same = (self._shown is not None and self._shown[1] is pattern and self._shown[0].shape == h.shape
                    and np.array_equal(self._shown[0], h))
            texture = None if same else self._texture(h, pattern)
            hfield = None if same else self._hfield(h)
            rgb = self._gl_call(lambda gl: gl.draw(self.model, texture, hfield))
            self._shown = (h.copy(), pattern)
            img = rgb[..., ::-1].astype(np.float32) * np.float32(LIGHT_HEADROOM / 255.0)
            if s.supersample > 1:
                img = cv2.resize(img, (s.width, s.height), interpolation=cv2.INTER_AREA)
            return self.lens.apply(img)  # under the lock: the noise's draws in the frames' order

    def close(self) -> None:
        """Free the GL context and its thread (a later frame makes new ones)."""
        with self._lock:
            _shut(self._state)
            self._shown = None
