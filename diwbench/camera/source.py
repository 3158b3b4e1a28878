"""Camera sources: frames with their capture times, from a camera, a stream, a video file, a
folder of images, or the virtual camera (`diwbench.camera.virtual`).

    with open_camera("0") as cam:                  # device index 0; also "/dev/video2", "rtsp://...",
        frame = cam.read()                         # "clip.mp4", "frames/" (a folder of images)
        frame.image, frame.time_s, frame.index     # (H, W, 3) uint8 BGR, host clock s, 0, 1, 2, ...

Every source has `read() -> Frame` (the newest frame; CameraError if the camera is lost) and
`close()`. A live camera (a device or a stream) is read by a thread of its own that keeps only
the newest frame, stamped with the host's clock (`time.monotonic`) when it was grabbed: a
control loop that reads it gets the frame of now, never one that waited in a driver's queue,
and a frame's age tells whether the camera has stalled. A video file or a folder of images is
played in order, one frame a read, stamped when it is read (its own time in the file,
`media_time_s`, beside it). We use OpenCV's `cv2.VideoCapture`, which reads every camera
(V4L2, GStreamer, FFmpeg backends), stream and video format it was built with.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class CameraError(RuntimeError):
    """The camera could not be opened, or was lost: the message names the source."""


@dataclass(frozen=True)
class Frame:
    """One camera frame: image (H, W, 3) uint8 BGR (OpenCV's order), time_s its capture time on
    the host's clock (`time.monotonic`, s), index its number from the source's start (frames a
    live source dropped leave gaps), media_time_s its time within a file (None for a live one)."""

    image: np.ndarray
    time_s: float
    index: int
    media_time_s: float | None = None


class CameraSource(Protocol):
    name: str

    def read(self) -> Frame: ...

    def close(self) -> None: ...


def _bgr(image: np.ndarray, where: str) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise CameraError(f"{where}: frames must be 8- or 16-bit images, got {img.dtype}")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    if img.ndim == 3 and img.shape[2] == 3:
        return img
    raise CameraError(f"{where}: frames must be grey, BGR or BGRA images, got shape {img.shape}")


class LiveCamera:
    """A camera or a stream through `cv2.VideoCapture` (a device index, a device path, or any
    URL its backends take), grabbed continuously by a thread; `read` returns the newest frame,
    waiting up to `timeout_s` for the first. width / height / fps: asked of the camera (it may
    choose others; `read` says what came)."""

    def __init__(self, device: int | str, *, width: int | None = None, height: int | None = None,
                 fps: float | None = None, timeout_s: float = 5.0, clock: Callable[[], float] = time.monotonic):
        import cv2

        self.name = f"camera {device!r}"
        self._clock = clock
        self.timeout_s = float(timeout_s)
        self._cap = cv2.VideoCapture(device)
        if not self._cap.isOpened():
            raise CameraError(f"{self.name}: cannot open it (no such device, no permission, or a URL its backends "
                              f"cannot read)")
        for prop, value in ((cv2.CAP_PROP_FRAME_WIDTH, width), (cv2.CAP_PROP_FRAME_HEIGHT, height),
                            (cv2.CAP_PROP_FPS, fps)):
            if value:
                self._cap.set(prop, float(value))
        self._lock = threading.Condition()
        self._frame: Frame | None = None
        self._error: str | None = None
        self._count = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._grab, name="camera-grab", daemon=True)
        self._thread.start()

    def _grab(self) -> None:
        failures = 0
        while not self._stop.is_set():
            ok, image = self._cap.read()
            t = self._clock()
            if not ok or image is None:
                failures += 1
                if failures >= 50:  # about a second or more of nothing: the camera is gone
                    with self._lock:
                        self._error = f"{self.name}: no frame in {failures} tries (unplugged, or the stream ended)"
                        self._lock.notify_all()
                    return
                time.sleep(0.02)
                continue
            failures = 0
            try:
                frame = Frame(_bgr(image, self.name), t, self._count)
            except CameraError as err:
                with self._lock:
                    self._error = str(err)
                    self._lock.notify_all()
                return
            with self._lock:
                self._frame = frame
                self._count += 1
                self._lock.notify_all()

    def read(self) -> Frame:
        deadline = self._clock() + self.timeout_s
        with self._lock:
            while self._frame is None and self._error is None:
                left = deadline - self._clock()
                if left <= 0:
                    raise CameraError(f"{self.name}: no frame within {self.timeout_s:g} s of opening it")
                self._lock.wait(min(left, 0.1))
            if self._error is not None:
                raise CameraError(self._error)
            return self._frame

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._cap.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class VideoFile:
    """A video file played frame by frame (`cv2.VideoCapture`); CameraError at its end."""

    def __init__(self, path: str, *, clock: Callable[[], float] = time.monotonic):
        import cv2

        self.name = f"video {path}"
        self._clock = clock
        self._cap = cv2.VideoCapture(path)
        if not self._cap.isOpened():
            raise CameraError(f"{self.name}: OpenCV cannot read it (not a video its FFmpeg backend knows?)")
        self._count = 0

    def read(self) -> Frame:
        import cv2

        ok, image = self._cap.read()
        if not ok or image is None:
            raise CameraError(f"{self.name}: no more frames (after {self._count})")
        media = float(self._cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
        frame = Frame(_bgr(image, self.name), self._clock(), self._count, media)
        self._count += 1
        return frame

    def close(self) -> None:
        self._cap.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class ImageFolder:
    """The images of a folder in name order, one a read, at `fps` of media time;
    CameraError after the last (or with `loop`, from the first again)."""

    def __init__(self, path: str, *, fps: float = 8.0, loop: bool = False,
                 clock: Callable[[], float] = time.monotonic):
        self.name = f"image folder {path}"
        if not os.path.isdir(path):
            raise CameraError(f"{self.name}: no such folder")
        self.files = sorted(os.path.join(path, f) for f in os.listdir(path) if f.lower().endswith(IMAGE_SUFFIXES))
        if not self.files:
            raise CameraError(f"{self.name}: holds no images ({', '.join(IMAGE_SUFFIXES)})")
        if not fps > 0:
            raise CameraError(f"{self.name}: fps must be > 0, got {fps}")
        self.fps, self.loop, self._clock = float(fps), bool(loop), clock
        self._count = 0

    def read(self) -> Frame:
        import cv2

        i = self._count % len(self.files) if self.loop else self._count
        if i >= len(self.files):
            raise CameraError(f"{self.name}: no more images (after {len(self.files)})")
        image = cv2.imread(self.files[i], cv2.IMREAD_UNCHANGED)
        if image is None:
            raise CameraError(f"{self.name}: cannot read {self.files[i]} as an image")
        frame = Frame(_bgr(image, self.files[i]), self._clock(), self._count, self._count / self.fps)
        self._count += 1
        return frame

    def _only(self, path: str) -> "ImageFolder":
        """This source reduced to the one image at `path`, repeated."""
        self.files, self.loop, self.name = [path], True, f"image {path}"
        return self

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_camera(spec: str, *, virtual=None, **kwargs) -> CameraSource:
    """The camera source that `spec` names: a whole number or /dev/videoN (a device), a URL
    (rtsp://, http://, gst pipelines: a live stream), a folder (its images), a file (a video),
    an image file (that one image, repeated), or "virtual" / "virtual://?options" (`virtual`,
    the virtual camera's scene, must then be given: `diwbench.camera.virtual.VirtualCamera`).
    CameraError naming the source if it cannot be opened."""
    spec = str(spec).strip()
    if not spec:
        raise CameraError("camera: the source is empty; give a device index, a URL, a video file or a folder")
    if spec == "virtual" or spec.startswith("virtual://"):
        if virtual is None:
            raise CameraError(f"camera {spec!r}: the virtual camera looks at a virtual printer's bed; use it with a "
                              f"virtual printer (--port sim://...)")
        from diwbench.camera.virtual import virtual_camera_from_url

        return virtual_camera_from_url(spec, virtual, **kwargs)
    if spec.isdigit():
        return LiveCamera(int(spec), **kwargs)
    if "://" in spec or spec.startswith("/dev/") or "!" in spec:
        return LiveCamera(spec, **kwargs)
    if os.path.isdir(spec):
        return ImageFolder(spec, **kwargs)
    if os.path.isfile(spec):
        if spec.lower().endswith(IMAGE_SUFFIXES):
            return ImageFolder(os.path.dirname(spec) or ".", **kwargs)._only(spec)
        return VideoFile(spec, **kwargs)
    raise CameraError(f"camera {spec!r}: not a device index, a URL, an existing folder or an existing file")
