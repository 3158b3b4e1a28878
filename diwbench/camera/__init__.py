"""The camera above the bed: frames from a camera, a stream, a file or the virtual camera
(`source`, `virtual`), calibration boards (`board`), the camera-to-bed mapping and the ink model
(`calibration`), and a frame's observation for a policy, by the env's own function (`observe`).
docs/printer.md says how to mount and calibrate a camera."""

from diwbench.camera.board import Board
from diwbench.camera.calibration import CameraCalibration, fit_camera, load_calibration
from diwbench.camera.source import CameraError, Frame, open_camera

__all__ = ["Board", "CameraCalibration", "CameraError", "Frame", "fit_camera", "load_calibration", "open_camera"]
