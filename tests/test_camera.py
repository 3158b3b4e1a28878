"""diwbench.camera: boards, the camera-to-bed calibration and the ink model, camera sources, the
virtual camera, and a frame's observation by the env's own function."""

import json

import cv2
import numpy as np
import pytest

from diwbench.camera.board import Board
from diwbench.camera.calibration import load_calibration, load_intrinsics
from diwbench.camera.source import CameraError, ImageFolder, LiveCamera, VideoFile, open_camera
from diwbench.camera.virtual import (
    ProjectionRenderer,
    StaticBed,
    VirtualCamera,
    VirtualCameraSettings,
    calibrate_virtual,
    virtual_camera_from_url,
)

BED, CELLS = 6.0, 160


def _camera(bed=None, **settings):
    bed = bed or StaticBed(BED, CELLS)
    return VirtualCamera(ProjectionRenderer(VirtualCameraSettings(**settings), bed_size_mm=BED), bed.deposit_mm), bed


@pytest.fixture(scope="module")
def calibrated():
    cam, bed = _camera()
    cal, frames = calibrate_virtual(cam, bed, patch_height_mm=0.2)
    return cam, bed, cal, frames


# boards ---------------------------------------------------------------------------------------

def test_a_charuco_board_is_found_with_its_corners_bed_positions():
    board = Board()
    img = cv2.cvtColor(board.image(100, margin_mm=0.5), cv2.COLOR_GRAY2BGR)
    found = board.detect(img)
    assert found.count == 16
    # the picture's pixel (OpenCV centre) of a board point is (x + margin) * 100 - 0.5
    expect = (board.board_points_mm()[found.ids] + 0.5) * 100 - 0.5
    np.testing.assert_allclose(found.image_px, expect, atol=0.3)
    # the top-left corner lies at origin_mm, the board extends toward -y
    np.testing.assert_allclose(board.to_bed([[0.0, 0.0], [0.9, 0.9]]), [[0.75, 5.25], [1.65, 4.35]])


def test_a_partly_hidden_charuco_board_keeps_its_corner_ids():
    board = Board()
    img = cv2.cvtColor(board.image(100, margin_mm=0.5), cv2.COLOR_GRAY2BGR)
    img[:, 300:] = 255  # the right part hidden (a clip, the nozzle)
    found = board.detect(img)
    assert 4 <= found.count < 16
    expect = (board.board_points_mm()[found.ids] + 0.5) * 100 - 0.5
    np.testing.assert_allclose(found.image_px, expect, atol=0.3)


def test_a_checkerboard_is_found():
    board = Board(kind="checkerboard", squares=(5, 4))
    img = cv2.cvtColor(board.image(100, margin_mm=0.5), cv2.COLOR_GRAY2BGR)
    found = board.detect(img)
    assert found.count == 12


@pytest.mark.parametrize("kwargs, message", [
    ({"kind": "circles"}, "board kind must be one of"),
    ({"squares": (1, 5)}, "two whole numbers >= 2"),
    ({"marker_mm": 1.0}, "must be smaller than square_mm"),
    ({"dictionary": "DICT_9X9_1"}, "is not an OpenCV ArUco dictionary"),
    ({"square_mm": -1}, "square_mm must be a positive number"),
])
def test_bad_board_settings_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Board(**kwargs)


def test_no_board_in_view_says_what_was_found():
    with pytest.raises(ValueError, match="found 0 corners and 0 markers, need 4"):
        Board().detect(np.full((120, 160, 3), 200, np.uint8))


# the camera-to-bed mapping ------------------------------------------------------------------------

def _bed_points():
    g = np.linspace(0.5, BED - 0.5, 7)
    return np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)


def _image_of(renderer, bed_pts):
    """Where the virtual lens puts bed points in its (distorted) frame."""
    pix = cv2.perspectiveTransform(bed_pts.reshape(-1, 1, 2), renderer.bed_to_image).reshape(-1, 2)
    K, D = renderer.intrinsics()
    norm = cv2.undistortPoints(pix.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    out, _ = cv2.projectPoints(np.c_[norm, np.ones(len(norm))], np.zeros(3), np.zeros(3), K, D)
    return out.reshape(-1, 2)


def test_the_calibration_maps_frame_pixels_to_the_bed(calibrated):
    cam, _, cal, _ = calibrated
    assert cal.reprojection_px < 0.5 and cal.corners == 16
    pts = _bed_points()
    np.testing.assert_allclose(cal.image_to_bed(_image_of(cam.renderer, pts)), pts, atol=0.01)  # 10 um over the bed


def test_lens_distortion_is_removed_when_the_intrinsics_are_given():
    """A wide lens close to the bed (12 mm, k1 = -0.6): with its intrinsics the mapping holds
    across the bed; without, it is off by 0.1 mm at the bed's edge, and its reprojection error
    on the board says something is wrong."""
    cam, bed = _camera(k1=-0.6, distance_mm=12.0)
    with_k, _ = calibrate_virtual(cam, bed)
    without, _ = calibrate_virtual(cam, bed, use_intrinsics=False)
    pts = _bed_points()
    err = lambda cal: np.abs(cal.image_to_bed(_image_of(cam.renderer, pts)) - pts).max()
    assert err(with_k) < 0.015 < 0.05 < err(without)
    assert with_k.reprojection_px < 0.3 < without.reprojection_px


def test_a_calibration_file_round_trips(calibrated, tmp_path):
    cam, _, cal, frames = calibrated
    written = cal.save(tmp_path / "cam.json")
    assert [p.rsplit("/", 1)[-1] for p in written] == ["cam.json", "cam.bare.png"]
    back = load_calibration(tmp_path / "cam.json")
    np.testing.assert_allclose(back.homography, cal.homography)
    np.testing.assert_allclose(back.ink_model.bare, np.rint(cal.ink_model.bare), atol=0.5)
    np.testing.assert_allclose(back.ink(back.rectify(frames["patch"])), cal.ink(cal.rectify(frames["patch"])), atol=0.02)
    assert back.board == cal.board and back.ink_model.patch_height_mm == 0.2


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(format="other/1"), "format must be"),
    (lambda d: d.pop("homography"), "needs homography"),
    (lambda d: d["ink"].update(bare_image="gone.png"), "its bare-bed image 'gone.png' is missing"),
    (lambda d: d.update(camera_matrix=[[1, 0], [0, 1]]), "camera_matrix must be a 3 x 3 matrix"),
    (lambda d: d["board"].update(squares=[1, 1]), "two whole numbers >= 2"),
])
def test_a_bad_calibration_file_is_named(calibrated, tmp_path, edit, message):
    _, _, cal, _ = calibrated
    cal.save(tmp_path / "cam.json")
    d = json.loads((tmp_path / "cam.json").read_text())
    edit(d)
    (tmp_path / "cam.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match=message) as err:
        load_calibration(tmp_path / "cam.json")
    assert "cam.json" in str(err.value)


def test_intrinsics_are_read_from_json_and_opencv_yaml(tmp_path):
    K = [[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]
    (tmp_path / "k.json").write_text(json.dumps({"camera_matrix": K, "dist_coeffs": [-0.1, 0.01, 0, 0, 0]}))
    k, d = load_intrinsics(tmp_path / "k.json")
    assert k[0, 0] == 500 and d.shape == (5,)
    fs = cv2.FileStorage(str(tmp_path / "k.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.asarray(K))
    fs.write("distortion_coefficients", np.asarray([[-0.1, 0.01, 0, 0, 0]]))
    fs.release()
    k2, d2 = load_intrinsics(tmp_path / "k.yaml")
    np.testing.assert_allclose(k2, k) and np.testing.assert_allclose(d2, d)
    (tmp_path / "bad.json").write_text(json.dumps({"camera_matrix": K, "dist_coeffs": [1, 2, 3]}))
    with pytest.raises(ValueError, match="bad.json: dist_coeffs must be 4, 5, 8"):
        load_intrinsics(tmp_path / "bad.json")


def test_a_frame_of_another_size_is_refused(calibrated):
    _, _, cal, _ = calibrated
    with pytest.raises(ValueError, match="calibrated at 640 x 480"):
        cal.rectify(np.zeros((240, 320, 3), np.uint8))


# the ink ----------------------------------------------------------------------------------------

def test_ink_thickness_and_coverage_are_measured(calibrated):
    """Calibrated on a 0.2 mm patch, the camera measures a 0.15 mm bead and a 0.3 mm one (the
    ink passes exp(-a h) of the light) and their coverage, cell for cell away from the edges."""
    cam, bed, cal, _ = calibrated
    h = np.zeros((CELLS, CELLS), np.float32)
    h[30:50, 20:140] = 0.15
    h[90:110, 20:140] = 0.3
    bed.heights = h
    try:
        seen = cal.rectify(cam.read().image)
    finally:
        bed.clear()
    est = cal.height_mm(seen)
    assert abs(np.median(est[35:45, 30:130]) - 0.15) < 0.015
    assert abs(np.median(est[95:105, 30:130]) - 0.3) < 0.03
    inner = np.zeros_like(h, bool)
    inner[4:-4, 4:-4] = True
    edge = cv2.dilate((h > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) - cv2.erode((h > 0).astype(np.uint8),
                                                                                     np.ones((5, 5), np.uint8))
    away = inner & (edge == 0)
    assert (cal.coverage(seen)[away] == (h > 0)[away]).all()


def test_light_ink_on_a_dark_bed_is_measured_too():
    cam, bed = _camera(bed_bgr=(0.15, 0.15, 0.15), ink_absorption_per_mm=(-2.0, -2.5, -2.5))
    cal, _ = calibrate_virtual(cam, bed)
    assert cal.ink_model.direction.sum() < 0  # negative contrast
    bed.place_patch((1, 1, 2, 2), 0.2)
    try:
        ink = cal.ink(cal.rectify(cam.read().image))
    finally:
        bed.clear()
    assert np.median(ink[30:50, 30:50]) == pytest.approx(1.0, abs=0.05) and abs(np.median(ink[100:140, 100:140])) < 0.05


def test_a_patch_that_is_not_there_is_refused(calibrated):
    cam, bed, cal, _ = calibrated
    frame = cam.read().image
    with pytest.raises(ValueError, match="does not stand out from the bare bed"):
        cal.with_ink(frame, frame, (1.5, 1.5, 4.5, 4.5))
    with pytest.raises(ValueError, match="must lie on the 6 mm bed"):
        cal.with_ink(frame, frame, (1.5, 1.5, 7.5, 4.5))
    no_thickness = cal.with_ink(*_frames_with_patch(cam, bed), (1.5, 1.5, 4.5, 4.5))
    with pytest.raises(ValueError, match="--patch-height"):
        no_thickness.height_mm(cal.rectify(frame))


def _frames_with_patch(cam, bed):
    bare = cam.read().image
    bed.place_patch((1.5, 1.5, 4.5, 4.5), 0.2)
    patch = cam.read().image
    bed.clear()
    return bare, patch


# sources ----------------------------------------------------------------------------------------

def test_a_folder_of_images_plays_in_name_order(tmp_path):
    for i in (2, 0, 1):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), np.full((8, 10, 3), 10 * i, np.uint8))
    (tmp_path / "notes.txt").write_text("not an image")
    src = open_camera(str(tmp_path), fps=4.0)
    assert isinstance(src, ImageFolder)
    frames = [src.read() for _ in range(3)]
    assert [int(f.image[0, 0, 0]) for f in frames] == [0, 10, 20] and [f.media_time_s for f in frames] == [0, 0.25, 0.5]
    assert frames[0].time_s <= frames[1].time_s <= frames[2].time_s
    with pytest.raises(CameraError, match="no more images"):
        src.read()


def _video(tmp_path, n=6):
    path = str(tmp_path / "clip.avi")
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 24))
    if not w.isOpened():
        pytest.skip("this OpenCV build writes no MJPG video")
    for i in range(n):
        w.write(np.full((24, 32, 3), 30 * i, np.uint8))
    w.release()
    return path


def test_a_video_file_plays_frame_by_frame(tmp_path):
    src = open_camera(_video(tmp_path))
    assert isinstance(src, VideoFile)
    frames = [src.read() for _ in range(6)]
    assert [f.index for f in frames] == list(range(6)) and frames[0].image.shape == (24, 32, 3)
    assert abs(int(frames[3].image.mean()) - 90) < 6
    with pytest.raises(CameraError, match="no more frames"):
        src.read()
    src.close()


def test_a_live_source_keeps_the_newest_frame_and_reports_its_loss(tmp_path):
    """A stream read by the grab thread (a video file standing in for a camera): `read` gives
    the newest frame, and the stream's end is a lost camera, not a frozen picture."""
    import time

    cam = LiveCamera(_video(tmp_path), timeout_s=5.0)
    try:
        first = cam.read()
        assert first.image.shape == (24, 32, 3)
        deadline = time.monotonic() + 10
        with pytest.raises(CameraError, match="no frame in"):
            while time.monotonic() < deadline:
                f = cam.read()
                assert f.index >= first.index
                time.sleep(0.02)
    finally:
        cam.close()


@pytest.mark.parametrize("spec, message", [
    ("", "the source is empty"),
    ("/no/such/clip.mp4", "not a device index, a URL, an existing folder or an existing file"),
    ("virtual", "use it with a virtual printer"),
])
def test_a_bad_source_is_named(spec, message):
    with pytest.raises(CameraError, match=message):
        open_camera(spec)


# the virtual camera -------------------------------------------------------------------------------

def test_the_virtual_camera_is_deterministic_under_its_seed_and_sees_ink():
    a, bed = _camera(seed=3)
    b, _ = _camera(bed=bed, seed=3)
    c, _ = _camera(bed=bed, seed=4)
    fa, fb, fc = a.read().image, b.read().image, c.read().image
    assert (fa == fb).all() and not (fa == fc).all()
    bed.place_patch((2, 2, 4, 4), 0.2)
    ink = a.read().image
    assert np.abs(ink.astype(int) - fa.astype(int)).mean() > 5  # the patch shows


def test_virtual_camera_faults_and_options_from_its_url():
    bed = StaticBed(BED, CELLS)
    cam = virtual_camera_from_url("virtual://?freeze_after=2&lost_after=4&width=320&height=240", bed)
    f0, f1, f2, f3 = (cam.read() for _ in range(4))
    assert f0.image.shape == (240, 320, 3) and f2 is f1 and f3 is f1  # frozen: the old frame and its old time
    with pytest.raises(CameraError, match="lost"):
        cam.read()
    for url, message in [("virtual://?fps=3", "option 'fps' is unknown"), ("virtual://?tilt_deg=x", "not a number"),
                         ("virtual://?tilt_deg=85", "tilt_deg must be in")]:
        with pytest.raises(CameraError, match=message):
            virtual_camera_from_url(url, bed)


# from a frame to the observation -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_env():
    import diwbench

    return diwbench.make("Outline-Tiny-v0")


@pytest.mark.slow  # compiles the tiny env's step
def test_the_env_observes_a_given_deposit_by_its_own_function(tiny_env):
    """`PrintEnv.observe` of the state's deposit, arc length, nozzle and actions is the
    observation the env's step returned."""
    import jax
    import jax.numpy as jnp

    env = tiny_env
    state = env.reset_to(jax.random.PRNGKey(0), 1)
    step = jax.jit(env.step)
    for a in ([0.2, 0.3], [-0.5, -0.2], [0.0, 0.0]):
        state = step(state, jnp.asarray(a))
    ps = state.pipeline_state
    obs = jax.jit(env.observe)(env.sim.deposit(ps.sim), ps.slice_index, ps.s, ps.sim.nozzle_pos[:2], ps.recent_actions)
    for k in state.obs:
        np.testing.assert_array_equal(np.asarray(obs[k]), np.asarray(state.obs[k]))


@pytest.mark.slow
def test_a_frame_of_a_simulated_print_gives_the_env_s_view(tiny_env, calibrated):
    """The virtual camera looking at a deposit the simulator laid: the observation built from
    its frame is the env's own view of that deposit, up to the camera's blur and noise."""
    import jax
    import jax.numpy as jnp

    from diwbench.camera.observe import CameraObserver
    from diwbench.envs.observation import PIXELS_KEY

    cam, bed, cal, _ = calibrated
    env = tiny_env
    state = env.reset_to(jax.random.PRNGKey(1), 0)
    step = jax.jit(env.step)
    for _ in range(6):
        state = step(state, jnp.asarray([0.0, 0.0]))
    ps = state.pipeline_state
    bed.heights = np.asarray(env.sim.deposit(ps.sim), np.float32)
    try:
        observer = CameraObserver(env, cal)
        seen = observer.see(cam.read().image)
    finally:
        bed.clear()
    obs = observer.observation(seen.deposit_mm, 0, float(ps.s), np.asarray(ps.sim.nozzle_pos[:2]), np.asarray(ps.recent_actions))
    mine, theirs = obs[PIXELS_KEY][..., 0], np.asarray(state.obs[PIXELS_KEY])[..., 0]
    assert theirs.sum() > 100  # there is a bead in view
    assert np.abs(mine - theirs).mean() < 0.03
    np.testing.assert_array_equal(obs[PIXELS_KEY][..., 1:], np.asarray(state.obs[PIXELS_KEY])[..., 1:])


def test_an_observer_for_another_bed_or_without_ink_is_refused(tiny_env, calibrated):
    from dataclasses import replace

    from diwbench.camera.observe import CameraObserver

    _, _, cal, _ = calibrated
    with pytest.raises(ValueError, match="bed is 6 mm at 100 cells but the task's simulator has 6 mm at 160"):
        CameraObserver(tiny_env, replace(cal, bed_cells=100))
    with pytest.raises(ValueError, match="has no ink model"):
        CameraObserver(tiny_env, replace(cal, ink_model=None))


def test_camera_calibrate_and_show_commands(tmp_path, capsys):
    from diwbench.cli import main

    out = tmp_path / "cam.json"
    assert main(["camera", "calibrate", "--task", "Outline-Tiny-v0", "--virtual", "virtual://?width=320&height=240",
                 "--out", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["corners"] >= 12 and d["reprojection_px"] < 0.5 and (tmp_path / "cam.png").exists()
    assert main(["camera", "calibrate", "--task", "Outline-Tiny-v0", "--virtual", "virtual://", "--out", str(out)]) == 2
    assert "a file exists there already" in capsys.readouterr().err
    frame = tmp_path / "bare.png"
    cv2.imwrite(str(frame), virtual_camera_from_url("virtual://?width=320&height=240", StaticBed(BED, CELLS)).read().image)
    assert main(["camera", "show", str(out), "--frame", str(frame), "--png", str(tmp_path / "show.png"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["covered_mm2"] < 0.05
    assert main(["camera", "check", str(out), "--frame", str(frame)]) == 2  # the bare bed shows no board
    assert "found 0 corners" in capsys.readouterr().err


def test_a_height_view_gets_the_ink_s_thickness(calibrated):
    """For a height view (Infill-Tiny-v0), the deposit handed to the env's view is the ink's
    measured thickness: the observation from the camera's frame of a bead is the env's own view
    of that bead's heights (a coverage read, 0 or twice the threshold, would show a flat 0.08)."""
    from diwbench.camera.observe import CameraObserver
    from diwbench.envs import route as route_lib
    from diwbench.envs.observation import PIXELS_KEY

    env = diwbench_make("Infill-Tiny-v0")
    assert env.deposit_view == "height"
    cam, bed, cal, _ = calibrated
    route = route_lib.take(env.routes, 0)
    s = float(route.first_s) + 1.0
    xy = np.asarray(route_lib.point_at(route, s)[0])
    heights = np.zeros((CELLS, CELLS), np.float32)
    heights[np.asarray(route.path) > 0] = 0.25  # a 0.25 mm bead along the planned path
    heights = cv2.GaussianBlur(heights, (0, 0), 1.5)
    bed.heights = heights
    try:
        observer = CameraObserver(env, cal)
        seen = observer.see(cam.read().image)
    finally:
        bed.clear()
    recent = np.zeros((env.action_history, 2), np.float32)
    mine = observer.observation(seen.deposit_mm, 0, s, xy, recent)[PIXELS_KEY][..., 0]
    theirs = np.asarray(observer.observation(heights, 0, s, xy, recent)[PIXELS_KEY][..., 0])
    bead = theirs > 0.3
    assert bead.sum() > 100
    # on the bead the same heights (the rims' slopes, shaded, are off by more: a mean over the view)
    assert abs(np.median(mine[bead]) - np.median(theirs[bead])) < 0.03 and np.abs(mine - theirs).mean() < 0.04


def diwbench_make(task):
    import diwbench

    return diwbench.make(task)
