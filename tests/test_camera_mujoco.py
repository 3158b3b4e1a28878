"""The virtual camera on MuJoCo's renderer (diwbench.camera.render_mujoco): calibrated from its
own frames, what it reads of the ink (where it is, how thick), its intrinsics, the bead's
shading, the renderer's choice and its errors, its GL context across threads, and its frames'
determinism. Skipped where no OpenGL backend can make a context."""

import ctypes.util
import json
import threading

import cv2
import numpy as np
import pytest

from diwbench.camera import render_mujoco
from diwbench.camera.board import Board
from diwbench.camera.source import CameraError
from diwbench.camera.virtual import (
    StaticBed,
    VirtualCamera,
    VirtualCameraSettings,
    calibrate_virtual,
    make_renderer,
    virtual_camera_from_url,
)

PROBE = render_mujoco.probe_gl()
if PROBE.backend is None:
    pytest.skip(PROBE.problem(), allow_module_level=True)

BED, CELLS = 6.0, 160
SMALL = {"width": 320, "height": 240}


def _camera(bed=None, **settings):
    bed = bed or StaticBed(BED, CELLS)
    renderer = make_renderer(VirtualCameraSettings(**settings), bed_size_mm=BED, kind="mujoco")
    return VirtualCamera(renderer, bed.deposit_mm), bed


@pytest.fixture(scope="module")
def calibrated():
    cam, bed = _camera()
    cal, frames = calibrate_virtual(cam, bed, patch_height_mm=0.2)
    yield cam, bed, cal, frames
    cam.close()


def _bed_points():
    g = np.linspace(0.5, BED - 0.5, 7)
    return np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)


def _project(renderer, bed_mm):
    """Where a pinhole camera with the renderer's pose and `intrinsics()` puts bed points (N, 2)
    mm (z = 0, or (N, 3)): pixels (N, 2) of the distorted frame."""
    p = np.asarray(bed_mm, np.float64)
    p = np.c_[p, np.zeros(len(p))] if p.shape[1] == 2 else p
    K, D = renderer.intrinsics()
    R, pos = renderer.camera.R, renderer.camera.position_mm
    out, _ = cv2.projectPoints(p, cv2.Rodrigues(R)[0], -R @ pos, K, D)
    return out.reshape(-1, 2)


def test_the_board_in_its_own_frames_calibrates_the_mujoco_camera(calibrated):
    """Bed points map back to themselves within 10 um (0.75 px at 75 px/mm) across the bed, as
    on the projection."""
    cam, _, cal, _ = calibrated
    assert cam.renderer.name == "mujoco" and cam.renderer.backend == PROBE.backend
    assert cal.corners == 16 and cal.reprojection_px < 0.5
    pts = _bed_points()
    np.testing.assert_allclose(cal.image_to_bed(_project(cam.renderer, pts)), pts, atol=0.01)


def test_the_intrinsics_put_the_board_s_corners_where_they_appear():
    """A wide lens (k1 = -0.3): the board's corners found in MuJoCo's frame lie where the
    renderer's pose and `intrinsics()` project them: 0.1 px on average (a camera matrix off by
    half a pixel is off by more), each within 0.5 px (the board's picture, about 1.2 texels a
    pixel on the bed's texture, scatters the corners found by up to 0.4 px, on the projection
    as here)."""
    cam, _ = _camera(k1=-0.3, **SMALL)
    board = Board.for_bed(BED)
    with cam:
        cam.show(board)
        found = board.detect(cam.read().image)
    assert found.count == 16
    off = found.image_px - _project(cam.renderer, found.bed_mm)
    assert np.abs(off.mean(axis=0)).max() < 0.1 and np.linalg.norm(off, axis=1).max() < 0.5, off


def test_coverage_lands_where_the_patch_is(calibrated):
    """A 0.2 mm patch: covered exactly on the patch's cells, bare elsewhere, away from a band of
    3 cells (0.11 mm) along its edges: the bead's blurred edge, and its top seen 0.47 h
    (0.09 mm) beyond its far edge by a camera 25 degrees off vertical."""
    cam, bed, cal, _ = calibrated
    box = (1.0, 3.5, 2.6, 5.0)
    bed.place_patch(box, 0.2)
    try:
        cover = cal.coverage(cal.rectify(cam.read().image))
    finally:
        bed.clear()
    c = (np.arange(CELLS) + 0.5) * BED / CELLS
    truth = ((c[:, None] >= box[1]) & (c[:, None] <= box[3])) & ((c[None, :] >= box[0]) & (c[None, :] <= box[2]))
    k = np.ones((7, 7), np.uint8)
    band = cv2.dilate(truth.astype(np.uint8), k) > cv2.erode(truth.astype(np.uint8), k)
    away = ~band
    away[:4], away[-4:], away[:, :4], away[:, -4:] = False, False, False, False
    assert (cover[away] == truth[away]).all()
    assert abs(cover.sum() / truth.sum() - 1) < 0.15


def test_thicker_ink_reads_darker_and_thicker(calibrated):
    """Patches 0.05 to 0.4 mm thick, the camera calibrated on a 0.2 mm one: the frame darkens
    and the thickness read grows with the height, within 5 % of it (the ink's optical density
    follows the heightfield through the bed's texture)."""
    cam, bed, cal, _ = calibrated
    heights = (0.05, 0.1, 0.2, 0.3, 0.4)
    grey, read = [], []
    for h in heights:
        bed.place_patch((1.5, 1.5, 4.5, 4.5), h)
        try:
            seen = cal.rectify(cam.read().image)
        finally:
            bed.clear()
        grey.append(float(seen[50:110, 50:110].mean()))
        read.append(float(np.median(cal.height_mm(seen)[50:110, 50:110])))
    assert all(a > b for a, b in zip(grey, grey[1:])), grey
    assert all(a < b for a, b in zip(read, read[1:])), read
    np.testing.assert_allclose(read, heights, rtol=0.05)


def test_mujoco_s_light_shades_the_bead():
    """A ridge along y under the light from azimuth 135 degrees (-x, +y): its flank facing -x
    is brighter than the one facing +x, by the slopes' Lambert shading of the hfield."""
    cam, bed = _camera(noise=0.0, ink_absorption_per_mm=(0.0, 0.0, 0.0), **SMALL)
    ridge_at = lambda x: 0.4 * np.exp(-((np.asarray(x) - 3.0) ** 2) / (2 * 0.25 ** 2))
    ridge = ridge_at((np.arange(CELLS) + 0.5) * BED / CELLS).astype(np.float32)
    bed.heights = np.tile(ridge, (CELLS, 1))
    with cam:
        frame = cam.read().image.astype(np.float64)
        bed.clear()
        flat = cam.read().image.astype(np.float64)
    y = np.full(2, 3.0)
    lit, away = _project(cam.renderer, np.c_[[2.75, 3.25], y, ridge_at([2.75, 3.25])])  # the flanks' points
    sample = lambda img, p: img[int(round(p[1])), int(round(p[0]))].mean()
    assert sample(frame, lit) > sample(flat, lit) + 10 and sample(frame, away) < sample(flat, away) - 10


def test_frames_are_deterministic_under_a_seed():
    bed = StaticBed(BED, CELLS)
    bed.place_patch((2, 2, 4, 4), 0.2)
    frames = []
    for seed in (3, 3, 4):
        cam, _ = _camera(bed=bed, seed=seed, **SMALL)
        with cam:
            frames.append(cam.read().image)
    assert (frames[0] == frames[1]).all() and not (frames[0] == frames[2]).all()


def test_the_renderer_renders_from_any_thread_and_after_close():
    """The GL context lives on the renderer's own thread: frames asked for from another thread,
    and after `close` (a new context), are the same frame."""
    r = make_renderer(VirtualCameraSettings(noise=0.0, **SMALL), bed_size_mm=BED, kind="mujoco")
    h = np.zeros((CELLS, CELLS), np.float32)
    h[40:80, 40:120] = 0.2
    with r:
        bare = r.render(np.zeros_like(h))  # the context is made here
        there = {}
        t = threading.Thread(target=lambda: there.update(frame=r.render(h)))
        t.start()
        t.join()
        here = r.render(h)
    again = r.render(h)  # after close: a new context
    r.close()
    assert np.abs(here.astype(int) - bare.astype(int)).mean() > 5  # the patch shows
    assert (there["frame"] == here).all() and (again == here).all()


def test_the_renderer_is_chosen_by_name_and_by_url():
    bed = StaticBed(BED, CELLS)
    s = VirtualCameraSettings(**SMALL)
    assert make_renderer(s, bed_size_mm=BED, kind="projection").name == "projection"
    with make_renderer(s, bed_size_mm=BED, kind="auto") as auto:
        assert auto.name == "mujoco"  # a backend exists here
    assert virtual_camera_from_url("virtual://?width=320&height=240", bed).renderer.name == "projection"  # default
    with virtual_camera_from_url("virtual://?renderer=mujoco&width=320&height=240", bed) as cam:
        assert cam.renderer.name == "mujoco" and cam.read().image.shape == (240, 320, 3)
    with pytest.raises(CameraError, match="renderer='vulkan': one of auto, mujoco, projection"):
        virtual_camera_from_url("virtual://?renderer=vulkan", bed)
    with pytest.raises(ValueError, match=r"must be one of \['auto', 'mujoco', 'projection'\]"):
        make_renderer(s, bed_size_mm=BED, kind="opengl")


@pytest.fixture
def no_backend(monkeypatch):
    """This process as one without an OpenGL backend: every backend's probe fails."""
    monkeypatch.setattr(render_mujoco, "_probes", {})
    monkeypatch.setattr(render_mujoco, "_probe_one", lambda backend: f"EGLError: no {backend} display")
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)  # mujoco.egl set it to egl here


def test_without_a_backend_mujoco_is_refused_clearly_and_auto_falls_back(no_backend):
    s = VirtualCameraSettings(**SMALL)
    with pytest.raises(render_mujoco.GLBackendError) as err:
        make_renderer(s, bed_size_mm=BED, kind="mujoco")
    message = str(err.value)
    assert "tried egl: EGLError: no egl display; osmesa: EGLError: no osmesa display" in message
    assert "MUJOCO_GL=egl" in message and "MUJOCO_GL=osmesa" in message and "renderer=projection" in message
    assert make_renderer(s, bed_size_mm=BED, kind="auto").name == "projection"
    with pytest.raises(CameraError, match="has no OpenGL backend here"):  # as a URL's option, a CameraError
        virtual_camera_from_url("virtual://?renderer=mujoco", StaticBed(BED, CELLS))


@pytest.mark.parametrize("mujoco_gl, message", [
    ("off", "MUJOCO_GL=off turns MuJoCo's rendering off"),
    pytest.param("osmesa", "tried osmesa: ", marks=pytest.mark.skipif(
        ctypes.util.find_library("OSMesa") is not None, reason="OSMesa is installed here")),
])
def test_the_backend_mujoco_gl_names_is_the_one_tried(monkeypatch, mujoco_gl, message):
    monkeypatch.setattr(render_mujoco, "_probes", {})
    monkeypatch.setenv("MUJOCO_GL", mujoco_gl)
    with pytest.raises(render_mujoco.GLBackendError, match=message) as err:
        make_renderer(VirtualCameraSettings(**SMALL), bed_size_mm=BED, kind="mujoco")
    assert "tried egl" not in str(err.value)  # MUJOCO_GL's backend only


def test_camera_calibrate_takes_the_renderer_from_the_url(tmp_path, capsys):
    from diwbench.cli import main

    out = tmp_path / "cam.json"
    assert main(["camera", "calibrate", "--bed-mm", "6", "--bed-cells", "160", "--virtual",
                 "virtual://?renderer=mujoco&width=320&height=240", "--out", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["virtual_renderer"] == "mujoco" and d["corners"] == 16 and d["reprojection_px"] < 0.5
