"""Write a print log (MCAP, see `diwbench.recording.schema`) step by step, crash-safe.

    with PrintLogWriter("logs/print.mcap", source="simulation", task="Outline-v0", slice=3) as log:
        for ...:
            log.write_step(step=i, time_s=t, action=a, speed_mm_s=v, offset_mm=o,
                           nozzle_mm=xyz, done=d, view=view_uint8)
        log.write_summary(steps=n, finished=True, average_offset_mm=...)

Every step is flushed to the file as its own MCAP chunk when it is written (`Writer.flush`), and
fsync'ed every `fsync_every` steps, so a writer that is killed leaves a file whose steps up to
the last flush read back (`read_print_log` reports it as incomplete; `diwbench log --recover`
rebuilds it as a complete, indexed file for other MCAP tools). An exception inside the `with`
block closes the file properly, with a summary that names the error. A log is never written
over an existing file unless `overwrite=True`; `default_log_path` gives names that differ even
for prints started within the same second.
"""

from __future__ import annotations

import base64
import datetime
import io
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from diwbench.recording import schema as S


class LogExistsError(ValueError, FileExistsError):
    """A log would be written over an existing file (pass overwrite=True, or --force)."""


def encode_png(image: np.ndarray) -> bytes:
    """(H, W, 3) uint8 -> PNG bytes (lossless, so a replay compares pixel for pixel)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image, mode="RGB").save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def view_to_uint8(view) -> np.ndarray:
    """An in-situ view in [0, 1] (any float dtype, (H, W, 3)) as uint8 (H, W, 3)."""
    v = np.asarray(view, np.float32)
    return np.clip(np.rint(v * 255.0), 0, 255).astype(np.uint8)


def default_log_path(stem: str, folder: str | os.PathLike = "logs") -> Path:
    """`folder/<stem>-<UTC time to the microsecond>.mcap`, a name no file has yet (a counter is
    added if one does). The writer opens it exclusively, so two prints never share a file."""
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in str(stem)) or "print"
    path = Path(folder) / f"{safe}-{stamp}.mcap"
    n = 1
    while path.exists():
        n += 1
        path = Path(folder) / f"{safe}-{stamp}-{n}.mcap"
    return path


def _number(name: str, value, *, optional: bool = False) -> float | None:
    """A finite number; for an optional field None or NaN (unknown) -> None."""
    if value is None and optional:
        return None
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"write_step: {name} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"write_step: {name} must be a number, got {value!r}") from None
    if optional and math.isnan(x):
        return None
    if not math.isfinite(x):
        raise ValueError(f"write_step: {name} must be finite, got {x}")
    return x


def _vector(name: str, value, n: int) -> list[float]:
    try:
        a = np.asarray(value, np.float64).reshape(-1) if value is not None else np.zeros(0)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"write_step: {name} must be {n} finite numbers, got {value!r}")
    return [float(x) for x in a]


def _flag(name: str, value) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and int(value) in (0, 1):
        return bool(value)
    raise ValueError(f"write_step: {name} must be true or false, got {value!r}")


def _time(method: str, time_s) -> float:
    try:
        t = float(time_s)
    except (TypeError, ValueError):
        raise ValueError(f"{method}: time_s must be a number, got {time_s!r}") from None
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"{method}: time_s must be a finite print time >= 0 s, got {time_s!r}")
    return t


class PrintLogWriter:
    """One print's MCAP log at `path` (the folder is created). `source`: "simulation" or
    "printer"; the other keywords (task, slice, split, seed, policy, env_overrides, ...) go into
    the `diwbench.print` metadata record as strings (dicts and lists as JSON).

    overwrite: replace a file at `path` (default: LogExistsError naming it). start_time_ns: the
    wall-clock time of the print's start, ns since the epoch (default: now); a message's MCAP
    log time is this plus its print time."""

    def __init__(self, path: str | os.PathLike, *, source: str, fsync_every: int = 8, overwrite: bool = False,
                 start_time_ns: int | None = None, **metadata: Any):
        from mcap.writer import CompressionType, Writer

        if source not in S.SOURCES:
            raise ValueError(f"PrintLogWriter: source must be one of {list(S.SOURCES)}, got {source!r}")
        if int(fsync_every) < 1:
            raise ValueError(f"PrintLogWriter: fsync_every must be >= 1, got {fsync_every}")
        self.path = os.fspath(path)
        start_ns = time.time_ns() if start_time_ns is None else int(start_time_ns)
        if start_ns < 0:
            raise ValueError(f"PrintLogWriter: start_time_ns must be >= 0 (ns since the epoch), got {start_time_ns}")
        if os.path.isdir(self.path):
            raise LogExistsError(f"{self.path}: is a folder, expected a .mcap file name")
        folder = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(folder, exist_ok=True)
        try:
            self._file = open(self.path, "wb" if overwrite else "xb")
        except FileExistsError:
            raise LogExistsError(f"{self.path}: a file exists there already; a log is never written over one "
                                 f"(choose another name, or --force / overwrite=True to replace it)") from None
        # no compression: chunks are one step each (flushed at once), and PNG views are compressed already
        self._writer = Writer(self._file, compression=CompressionType.NONE)
        from diwbench import __version__

        self._writer.start(profile=S.PROFILE, library=f"diwbench {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._start_ns = start_ns
        started = datetime.datetime.fromtimestamp(start_ns / 1e9, datetime.timezone.utc)
        meta = {"format_version": S.FORMAT_VERSION, "source": source,
                "started_utc": started.isoformat(timespec="microseconds"), "start_time_ns": start_ns,
                "diwbench_version": __version__, "units": S.METADATA_UNITS}
        meta.update({k: v for k, v in metadata.items() if v is not None})
        self.metadata = {k: str(v) if k in S.STRING_KEYS else json.dumps(v) for k, v in meta.items()}
        self._writer.add_metadata(S.METADATA_NAME, self.metadata)
        self._fsync_every = int(fsync_every)
        self._steps = 0
        self._last_step = -1
        self._last_t = 0.0
        self._sequence: dict[str, int] = {}
        self._summary_written = False
        self._closed = False
        self._flush(force_sync=True)

    # ---- writing ------------------------------------------------------------------------------
    def write_step(self, *, step: int, time_s: float, action: Sequence[float], speed_mm_s: float, offset_mm: float,
                   nozzle_mm: Sequence[float], done: bool, flow_factor: float | None = None,
                   reward: float | None = None, view: np.ndarray | None = None) -> None:
        """One control step, after it. Units: s, mm/s, mm. view: (H, W, 3) uint8 (see
        `view_to_uint8`) or None. flow_factor, reward: None (or NaN) where unknown. Steps must
        come in order (step = previous + 1) and time must not run backwards; ValueError naming
        the field otherwise, and then nothing of the step is written."""
        self._check_open()
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or int(step) != self._last_step + 1:
            raise ValueError(f"write_step: step must be {self._last_step + 1} (steps in order from 0), got {step!r}")
        t = _number("time_s", time_s)
        if t < 0 or t < self._last_t:
            raise ValueError(f"write_step: time_s must be >= 0 and not run backwards, got {t} after {self._last_t}")
        msg = {
            "step": int(step), "time_s": t, "action": _vector("action", action, 2),
            "speed_mm_s": _number("speed_mm_s", speed_mm_s), "offset_mm": _number("offset_mm", offset_mm),
            "nozzle_mm": _vector("nozzle_mm", nozzle_mm, 3),
            "flow_factor": _number("flow_factor", flow_factor, optional=True),
            "reward": _number("reward", reward, optional=True), "done": _flag("done", done),
        }
        png = None
        if view is not None:  # checked before anything is written: a bad view leaves no step behind
            v = np.asarray(view)
            if v.dtype != np.uint8 or v.ndim != 3 or v.shape[2] != 3 or v.shape[0] == 0 or v.shape[1] == 0:
                raise ValueError(f"write_step: view must be (H, W, 3) uint8 (view_to_uint8 converts a [0, 1] view), "
                                 f"got {v.dtype} {v.shape}")
            png = encode_png(v)
        ns = self._ns(t)
        # the step's own message last: a reader of a chunk cut short (`diwbench log --recover`)
        # keeps a step only with its view and nozzle frame
        if png is not None:
            img = {"timestamp": S.timestamp(ns), "frame_id": S.VIEW_FRAME_ID,
                   "data": base64.b64encode(png).decode("ascii"), "format": "png"}
            self._add(S.VIEW_TOPIC, img, ns, int(step))
        x, y, z = (c * S.MM_TO_M for c in msg["nozzle_mm"])
        self._add(S.NOZZLE_TOPIC, {"timestamp": S.timestamp(ns), "parent_frame_id": S.BED_FRAME_ID,
                                   "child_frame_id": S.NOZZLE_FRAME_ID, "translation": {"x": x, "y": y, "z": z},
                                   "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}, ns, int(step))
        self._add(S.STEP_TOPIC, msg, ns, int(step))
        self._last_step, self._last_t = int(step), t
        self._steps += 1
        self._flush(force_sync=self._steps % self._fsync_every == 0)

    def write_heightfield(self, *, time_s: float, height_mm, cell_mm: float) -> None:
        """The deposit's height over the bed at print time `time_s` (s): height_mm (H, W) mm,
        row iy, column ix the cell centred at ((ix + 0.5) cell_mm, (iy + 0.5) cell_mm) in the bed
        frame. Stored as uint16 um (0 to 65.535 mm; higher is an error)."""
        self._check_open()
        t = _time("write_heightfield", time_s)
        h = np.asarray(height_mm, np.float64)
        if h.ndim != 2 or h.size == 0 or not np.all(np.isfinite(h)):
            raise ValueError(f"write_heightfield: height_mm must be a finite (H, W) array, got shape {h.shape}")
        um = np.rint(np.maximum(h, 0.0) * 1000.0)
        if um.max() > 65535:
            raise ValueError(f"write_heightfield: height_mm must be below 65.5 mm, got {h.max():.3f} mm")
        try:
            cell = float(cell_mm)
        except (TypeError, ValueError):
            cell = float("nan")
        if not (math.isfinite(cell) and cell > 0):
            raise ValueError(f"write_heightfield: cell_mm must be a positive number, got {cell_mm!r}")
        rows, cols = h.shape
        ns = self._ns(t)
        grid = {"timestamp": S.timestamp(ns), "frame_id": S.BED_FRAME_ID,
                "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                         "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                "column_count": int(cols), "cell_size": {"x": cell * S.MM_TO_M, "y": cell * S.MM_TO_M},
                "row_stride": 2 * int(cols), "cell_stride": 2,
                "fields": [{"name": S.HEIGHTFIELD_FIELD, "offset": 0, "type": S.UINT16}],
                "data": base64.b64encode(um.astype("<u2").tobytes()).decode("ascii")}
        self._add(S.HEIGHTFIELD_TOPIC, grid, ns, self._next(S.HEIGHTFIELD_TOPIC))
        self._flush(force_sync=False)

    def write_image(self, topic: str, image_bgr: np.ndarray, time_s: float, *, fmt: str = "jpeg",
                    quality: int = 90) -> None:
        """A camera image on `topic` (`schema.CAMERA_TOPIC`, the raw frame, or
        `schema.BED_IMAGE_TOPIC`, the rectified bed) as foxglove.CompressedImage: image_bgr
        (H, W, 3) uint8 in OpenCV's channel order, at print time `time_s` (s; a frame's capture
        time), compressed as `fmt` ("jpeg" or "png")."""
        import cv2

        self._check_open()
        if topic not in (S.CAMERA_TOPIC, S.BED_IMAGE_TOPIC):
            raise ValueError(f"write_image: topic must be {S.CAMERA_TOPIC} or {S.BED_IMAGE_TOPIC}, got {topic!r}")
        img = np.asarray(image_bgr)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or img.shape[0] == 0 or img.shape[1] == 0:
            raise ValueError(f"write_image: image must be (H, W, 3) uint8 (BGR), got {img.dtype} {img.shape}")
        if fmt not in ("jpeg", "png"):
            raise ValueError(f"write_image: fmt must be jpeg or png, got {fmt!r}")
        ok, data = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", img,
                                [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == "jpeg" else [])
        if not ok:
            raise ValueError(f"write_image: OpenCV could not encode the image as {fmt}")
        t = _time("write_image", time_s)
        ns = self._ns(t)
        frame_id = S.CAMERA_FRAME_ID if topic == S.CAMERA_TOPIC else S.BED_FRAME_ID
        msg = {"timestamp": S.timestamp(ns), "frame_id": frame_id,
               "data": base64.b64encode(data.tobytes()).decode("ascii"), "format": fmt}
        self._add(topic, msg, ns, self._next(topic))
        self._flush(force_sync=False)

    def write_control(self, *, step: int, time_s: float, stages_ms: dict[str, float], frame_to_command_ms: float,
                      deadline_missed: bool, stale: bool, action, frame_index: int | None = None,
                      frame_time_s: float | None = None, frame_age_ms: float | None = None,
                      reported_mm=None) -> None:
        """How a closed-loop step was decided (`schema.CONTROL_SCHEMA`): the stages' latencies
        (ms, keys of `schema.CONTROL_STAGES`), the timing rules' verdicts, the action, the frame
        (its number, capture time as print time in s, age in ms) and the position the printer
        reported (bed frame, mm)."""
        self._check_open()
        unknown = set(stages_ms) - set(S.CONTROL_STAGES)
        if unknown:
            raise ValueError(f"write_control: unknown stages {sorted(unknown)}; known: {list(S.CONTROL_STAGES)}")
        msg = {"step": int(step), "time_s": _time("write_control", time_s),
               "frame_index": None if frame_index is None else int(frame_index),
               "frame_time_s": _number("frame_time_s", frame_time_s, optional=True),
               "frame_age_ms": _number("frame_age_ms", frame_age_ms, optional=True),
               "stages_ms": {k: _number(k, v) for k, v in stages_ms.items()},
               "frame_to_command_ms": _number("frame_to_command_ms", frame_to_command_ms),
               "deadline_missed": _flag("deadline_missed", deadline_missed), "stale": _flag("stale", stale),
               "action": _vector("action", action, 2),
               "reported_mm": None if reported_mm is None else _vector("reported_mm", reported_mm, 3)}
        ns = self._ns(msg["time_s"])
        self._add(S.CONTROL_TOPIC, msg, ns, int(step))
        self._flush(force_sync=False)

    def write_gcode(self, direction: str, text: str, time_s: float) -> None:
        """One line of the G-code transcript: `direction` "sent" (host to printer) or "received"
        (the printer's reply), the line without its line ending, at print time `time_s` (s). A
        reply that reports an error (`Error:`, `!!`) is logged at level error, one that warns
        (`echo:Unknown command`, `Warning`) at warning, the rest at info."""
        self._check_open()
        if direction not in S.GCODE_DIRECTIONS:
            raise ValueError(f"write_gcode: direction must be one of {list(S.GCODE_DIRECTIONS)}, got {direction!r}")
        if not isinstance(text, str):
            raise ValueError(f"write_gcode: text must be a str, got {type(text).__name__}")
        line = text.rstrip("\r\n")
        level = "info"
        if direction == "received":
            low = line.lower()
            if low.startswith(("error", "!!")):
                level = "error"
            elif low.startswith(("echo:unknown command", "warning", "echo:warning")):
                level = "warning"
        self._log(S.GCODE_TOPIC, level, line, S.GCODE_DIRECTIONS[direction], _time("write_gcode", time_s))

    def write_event(self, level: str, message: str, time_s: float | None = None) -> None:
        """Something that happened during the print, for people (an error, a warning, a note):
        level one of debug, info, warning, error, fatal; time_s the print time (default: the
        last step's)."""
        self._check_open()
        if level not in S.LOG_LEVELS or level == "unknown":
            raise ValueError(f"write_event: level must be one of {[k for k in S.LOG_LEVELS if k != 'unknown']}, "
                             f"got {level!r}")
        t = self._last_t if time_s is None else _time("write_event", time_s)
        self._log(S.EVENT_TOPIC, level, str(message), S.EVENT_NAME, t)

    def write_summary(self, *, steps: int, finished: bool, error: str | None = None, **metrics: float | None) -> None:
        """The print's end: its step count, whether the path was printed to its end, and its
        metrics (average_offset_mm, under_mm, over_mm, height_std_um; None where not known). An
        error is also logged as an event (level error) on /diw/log."""
        self._check_open()
        if self._summary_written:
            raise ValueError("write_summary: the summary was written already")
        known = set(S.SUMMARY_SCHEMA["properties"]) - {"steps", "finished", "error"}
        unknown = set(metrics) - known
        if unknown:
            raise ValueError(f"write_summary: unknown metrics {sorted(unknown)}; known: {sorted(known)}")
        values = {}
        for k, v in metrics.items():
            x = None if v is None else _number(k, v, optional=True)
            values[k] = x
        msg = {"steps": int(steps), "finished": bool(finished), "error": None if error is None else str(error),
               **values}
        ns = self._ns(self._last_t)
        if error:
            self._log(S.EVENT_TOPIC, "error", f"the print stopped: {error}", S.EVENT_NAME, self._last_t, flush=False)
        self._add(S.SUMMARY_TOPIC, msg, ns, max(self._last_step, 0))
        self._summary_written = True
        self._flush(force_sync=True)

    def close(self) -> None:
        """Write the MCAP footer (indexes) and close the file; idempotent."""
        if self._closed:
            return
        try:
            self._writer.finish()
        finally:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            self._closed = True

    def __enter__(self) -> "PrintLogWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._closed:
            return
        if exc is not None and not self._summary_written:
            self.write_summary(steps=self._steps, finished=False, error=f"{exc_type.__name__}: {exc}".rstrip(": "))
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def steps_written(self) -> int:
        return self._steps

    @property
    def start_time_ns(self) -> int:
        """The print's start, wall-clock ns since the epoch (the log times' origin)."""
        return self._start_ns

    # ---- internals ----------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: the log is closed")

    def _ns(self, t: float) -> int:
        return self._start_ns + int(round(t * 1e9))

    def _next(self, topic: str) -> int:
        n = self._sequence.get(topic, 0)
        self._sequence[topic] = n + 1
        return n

    def _log(self, topic: str, level: str, message: str, name: str, t: float, flush: bool = True) -> None:
        ns = self._ns(t)
        msg = {"timestamp": S.timestamp(ns), "level": S.LOG_LEVELS[level], "message": message, "name": name,
               "file": "", "line": 0}
        self._add(topic, msg, ns, self._next(topic))
        if flush:
            self._flush(force_sync=level in ("error", "fatal"))

    def _channel(self, topic: str) -> int:
        if topic not in self._channels:
            name, sch = S.SCHEMAS[topic]
            if name not in self._schemas:
                self._schemas[name] = self._writer.register_schema(name, S.SCHEMA_ENCODING, S.schema_bytes(sch))
            self._channels[topic] = self._writer.register_channel(topic, S.MESSAGE_ENCODING, self._schemas[name])
        return self._channels[topic]

    def _add(self, topic: str, msg: dict, ns: int, sequence: int) -> None:
        data = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()
        self._writer.add_message(self._channel(topic), log_time=ns, data=data, publish_time=ns, sequence=sequence)

    def _flush(self, force_sync: bool) -> None:
        self._writer.flush()  # ends the chunk in progress and writes it out
        if force_sync:
            os.fsync(self._file.fileno())
