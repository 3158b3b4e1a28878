"""The virtual camera's lens and sensor, the same for each of its renderers: where the camera
sits and how it maps the bed to pixels (`PinholeCamera`: its pose, intrinsics and the
bed-to-image homography), and what the lens and the sensor do to the picture a renderer made
(`LensAndSensor`: blur, radial distortion, vignette, exposure and noise).

Frames: the camera's x right, y down, z forward (OpenCV's), bed mm (z = 0 on the bed, up +z).
Pixel (u, v) has its centre at integer coordinates, (0, 0) the top-left pixel's centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

OUTSIDE_GREY = 0.05
"""What the camera sees past the edge of what was drawn, as a share of full scale."""


@dataclass(frozen=True)
class PinholeCamera:
    """The virtual camera's geometry: position_mm (3,) bed frame, R (3, 3) world -> camera
    rows, K (3, 3) the camera matrix (fx = fy: square pixels; the principal point at the image's
    centre), dist (5,) OpenCV's distortion coefficients (k1, k2, 0, 0, 0), width x height px,
    bed_to_image (3, 3) bed mm (z = 0) -> undistorted pixels."""

    position_mm: np.ndarray
    R: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    bed_to_image: np.ndarray

    @property
    def fovy_deg(self) -> float:
        """The vertical field of view, degrees (of the undistorted image)."""
        return math.degrees(2 * math.atan(0.5 * self.height / self.K[1, 1]))

    def project(self, points_mm) -> np.ndarray:
        """Bed-frame points (N, 3) mm -> pixels (N, 2) of the (distorted) frame."""
        import cv2

        p = np.asarray(points_mm, np.float64).reshape(-1, 3)
        rvec, _ = cv2.Rodrigues(self.R)
        out, _ = cv2.projectPoints(p, rvec, -self.R @ self.position_mm, self.K, self.dist)
        return out.reshape(-1, 2)


def pinhole_camera(settings, bed_size_mm: float) -> PinholeCamera:
    """The pinhole camera of `settings` (a `VirtualCameraSettings`) over a bed `bed_size_mm`
    wide: `distance_mm` from its look-at point, `tilt_deg` from straight above on the side
    `azimuth_deg`, turned `roll_deg` about its axis."""
    s = settings
    look = np.asarray(s.look_at_mm if s.look_at_mm is not None else (0.5 * bed_size_mm,) * 2, np.float64)
    tilt, az, roll = (math.radians(v) for v in (s.tilt_deg, s.azimuth_deg, s.roll_deg))
    target = np.array([look[0], look[1], 0.0])
    position = target + s.distance_mm * np.array([math.sin(tilt) * math.cos(az),
                                                  math.sin(tilt) * math.sin(az), math.cos(tilt)])
    z = target - position
    z /= np.linalg.norm(z)
    x = np.cross([0.0, -1.0, 0.0], z)
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, si = math.cos(roll), math.sin(roll)
    x, y = c * x + si * y, -si * x + c * y
    R = np.stack([x, y, z])  # world -> camera rows
    fov = math.radians(s.fov_deg) if s.fov_deg else 2 * math.atan(0.5 * s.view_margin * bed_size_mm / s.distance_mm)
    f = 0.5 * s.width / math.tan(0.5 * fov)
    K = np.array([[f, 0, 0.5 * (s.width - 1)], [0, f, 0.5 * (s.height - 1)], [0, 0, 1]], np.float64)
    dist = np.array([s.k1, s.k2, 0.0, 0.0, 0.0], np.float64)
    bed_to_image = K @ np.column_stack([R[:, 0], R[:, 1], -R @ position])
    bed_to_image /= bed_to_image[2, 2]
    return PinholeCamera(position_mm=position, R=R, K=K, dist=dist, width=s.width, height=s.height,
                         bed_to_image=bed_to_image)


class LensAndSensor:
    """What happens to the light a renderer drew, (H, W, 3) float32 BGR in [0, 1] (1: a white
    bed in full light) of an undistorted pinhole image: the lens's blur (Gaussian, `blur_px`
    sigma), its radial distortion (k1, k2), the vignette, the exposure (`exposure` grey levels
    at full light) and the sensor's noise (`noise` grey levels, from a generator seeded by
    `seed`). `apply` gives the frame, (H, W, 3) uint8."""

    def __init__(self, settings, camera: PinholeCamera):
        import cv2

        s = self.s = settings
        self.K, self.dist = camera.K, camera.dist
        if np.any(self.dist):
            grid = np.stack(np.meshgrid(np.arange(s.width, dtype=np.float64), np.arange(s.height, dtype=np.float64)),
                            axis=-1).reshape(-1, 1, 2)
            und = cv2.undistortPoints(grid, self.K, self.dist, P=self.K).reshape(s.height, s.width, 2)
            self._distort_maps = (und[..., 0].astype(np.float32), und[..., 1].astype(np.float32))
        else:
            self._distort_maps = None
        yy_i, xx_i = np.mgrid[0:s.height, 0:s.width]
        r2 = ((xx_i - self.K[0, 2]) ** 2 + (yy_i - self.K[1, 2]) ** 2) / (self.K[0, 2] ** 2 + self.K[1, 2] ** 2)
        self._vignette = (1.0 - s.vignette * r2).astype(np.float32)[..., None]
        self._rng = np.random.default_rng(s.seed)

    def apply(self, img: np.ndarray) -> np.ndarray:
        import cv2

        s = self.s
        if s.blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), s.blur_px)
        if self._distort_maps is not None:
            img = cv2.remap(img, *self._distort_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=(OUTSIDE_GREY,) * 3)
        img = img * self._vignette * s.exposure
        if s.noise > 0:
            img = img + self._rng.normal(0.0, s.noise, img.shape).astype(np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)
