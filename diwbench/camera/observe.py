"""From a camera frame to the policy's observation, by the function the simulator's view uses.

    observer = CameraObserver(env, calibration)
    seen = observer.see(frame.image)                  # Seen: bed image, ink density, deposit (R, R) mm
    obs = observer.observation(seen.deposit_mm, slice_index, s, nozzle_xy, recent_actions)

The frame is rectified onto the bed grid of the env's simulator (`CameraCalibration.rectify`),
its ink measured (`ink`), and the deposit it shows is handed to `PrintEnv.observe`, the
function the env's own step builds its observation with, so the policy sees on the printer
what it saw in training. The deposit handed over is what the env's view reads:

- a height view (the infill tasks): the ink's thickness, which needs the calibration patch's
  thickness; the view scales it by its own `height_scale_mm`;
- a coverage view (the outline tasks): a covered cell (ink density above one half of the
  patch's, `COVERAGE_LEVEL`) is given a height of twice the env's coverage threshold and an
  uncovered one 0, so the view's threshold on the bilinearly sampled height falls where the
  sampled coverage is one half. The thickness is not used there: the view's own threshold
  (0.02 mm) lies in the bead's thin, sloped rim, where shading and blur bias a camera's
  thickness; on the virtual camera the coverage read this way gives views closer to the
  env's own (mean difference 0.007 and 0.010 against 0.008 and 0.014 from the thickness on
  two prints of Outline-Tiny-v0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diwbench.camera.calibration import COVERAGE_LEVEL, CameraCalibration


@dataclass(frozen=True)
class Seen:
    """What one frame shows: bed (R, R, 3) uint8 the rectified frame; ink (R, R) float32 the ink
    density (0 bare, 1 as the calibration patch); deposit_mm (R, R) float32 the deposit as the
    env's view reads it."""

    bed: np.ndarray
    ink: np.ndarray
    deposit_mm: np.ndarray


class CameraObserver:
    """Frames -> observations for `env` (a PrintEnv) through `calibration`. ValueError at once if
    the calibration's bed grid is not the env's, it has no ink model, or the env's view shows
    height and the calibration measures no thickness."""

    def __init__(self, env, calibration: CameraCalibration):
        import jax

        cfg = env.sim.config
        if abs(calibration.bed_size_mm - cfg.bed_size_mm) > 1e-6 or calibration.bed_cells != cfg.bed_cells:
            raise ValueError(f"the camera calibration's bed is {calibration.bed_size_mm:g} mm at {calibration.bed_cells} "
                             f"cells but the task's simulator has {cfg.bed_size_mm:g} mm at {cfg.bed_cells}: calibrate "
                             f"for this task (`diwbench camera calibrate --task ...`)")
        if calibration.ink_model is None:
            calibration._need_ink()  # raises, saying how to add it
        if env.deposit_view == "height" and calibration.ink_model.patch_height_mm is None:
            raise ValueError(f"the task's view shows the deposit's height ({getattr(env, 'task_id', '') or env.task}), "
                             f"so the camera calibration must measure thickness: give the patch's thickness "
                             f"(--patch-height MM)")
        self.env, self.calibration = env, calibration
        self.covered_mm = 2.0 * float(env.coverage_threshold_mm)
        self._observe = jax.jit(env.observe)

    def see(self, image: np.ndarray) -> Seen:
        """The frame (H, W, 3) uint8 BGR, rectified and measured."""
        return self.see_bed(self.calibration.rectify(image))

    def see_bed(self, bed: np.ndarray) -> Seen:
        """A rectified frame (R, R, 3) uint8, measured."""
        ink = self.calibration.ink(bed)
        if self.env.deposit_view == "height":
            deposit = np.maximum(ink, 0.0) * np.float32(self.calibration.ink_model.patch_height_mm)
        else:
            deposit = np.where(ink > COVERAGE_LEVEL, np.float32(self.covered_mm), np.float32(0.0))
        return Seen(bed=bed, ink=ink, deposit_mm=deposit.astype(np.float32))

    def observation(self, deposit_mm, slice_index: int, s_mm: float, nozzle_xy, recent_actions) -> dict:
        """The env's observation (`PrintEnv.observe`) of the deposit, unbatched, as numpy."""
        obs = self._observe(deposit_mm, np.int32(slice_index), np.float32(s_mm), np.asarray(nozzle_xy, np.float32),
                            np.asarray(recent_actions, np.float32))
        return {k: np.asarray(v) for k, v in obs.items()}
