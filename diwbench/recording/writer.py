"""Write a print log (MCAP, see `diwbench.recording.schema`) step by step, crash-safe.

    with PrintLogWriter("logs/print.mcap", source="simulation", task="Outline-v0", slice=3) as log:
        for ...:
            log.write_step(step=i, time_s=t, action=a, speed_mm_s=v, offset_mm=o,
                           nozzle_mm=xyz, done=d, view=view_uint8)
        log.write_summary(steps=n, finished=True, average_offset_mm=...)

Every step is flushed to the file as its own MCAP chunk when it is written (`Writer.flush`), and
fsync'ed every `fsync_every` steps, so a writer that is killed leaves a file whose steps up to
the last flush read back (`read_print_log` reports it as incomplete). An exception inside the
`with` block closes the file properly, with a summary that names the error.
"""

from __future__ import annotations

import base64
import datetime
import io
import json
import math
import os
from typing import Any, Sequence

import numpy as np

from diwbench.recording import schema as S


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


def _number(name: str, value, *, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"write_step: {name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"write_step: {name} must be finite, got {x}")
    return x


def _vector(name: str, value, n: int) -> list[float]:
    a = np.asarray(value, np.float64).reshape(-1) if value is not None else np.zeros(0)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"write_step: {name} must be {n} finite numbers, got {value!r}")
    return [float(x) for x in a]


class PrintLogWriter:
    """One print's MCAP log at `path` (the folder is created). `source`: "simulation" or
    "printer"; the other keywords (task, slice, split, seed, policy, env_overrides, ...) go into
    the `diwbench.print` metadata record as strings (dicts and lists as JSON)."""

    def __init__(self, path: str | os.PathLike, *, source: str, fsync_every: int = 8, **metadata: Any):
        from mcap.writer import CompressionType, Writer

        if source not in S.SOURCES:
            raise ValueError(f"PrintLogWriter: source must be one of {list(S.SOURCES)}, got {source!r}")
        if int(fsync_every) < 1:
            raise ValueError(f"PrintLogWriter: fsync_every must be >= 1, got {fsync_every}")
        self.path = os.fspath(path)
        folder = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(folder, exist_ok=True)
        self._file = open(self.path, "wb")
        # no compression: chunks are one step each (flushed at once), and PNG views are compressed already
        self._writer = Writer(self._file, compression=CompressionType.NONE)
        from diwbench import __version__

        self._writer.start(profile=S.PROFILE, library=f"diwbench {__version__}")
        self._channels = {}
        for topic, (name, sch) in S.SCHEMAS.items():
            sid = self._writer.register_schema(name, S.SCHEMA_ENCODING, S.schema_bytes(sch))
            self._channels[topic] = self._writer.register_channel(topic, S.MESSAGE_ENCODING, sid)
        meta = {"format_version": S.FORMAT_VERSION, "source": source,
                "started_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "diwbench_version": __version__, "units": S.METADATA_UNITS}
        meta.update({k: v for k, v in metadata.items() if v is not None})
        self.metadata = {k: str(v) if k in S.STRING_KEYS else json.dumps(v) for k, v in meta.items()}
        self._writer.add_metadata(S.METADATA_NAME, self.metadata)
        self._fsync_every = int(fsync_every)
        self._steps = 0
        self._last_step = -1
        self._last_ns = 0
        self._summary_written = False
        self._closed = False
        self._flush(force_sync=True)

    # ---- writing ------------------------------------------------------------------------------
    def write_step(self, *, step: int, time_s: float, action: Sequence[float], speed_mm_s: float, offset_mm: float,
                   nozzle_mm: Sequence[float], done: bool, flow_factor: float | None = None,
                   reward: float | None = None, view: np.ndarray | None = None) -> None:
        """One control step, after it. Units: s, mm/s, mm. view: (H, W, 3) uint8 (see
        `view_to_uint8`) or None. Steps must come in order (step = previous + 1) and time must
        not run backwards; ValueError naming the field otherwise."""
        self._check_open()
        if int(step) != self._last_step + 1:
            raise ValueError(f"write_step: step must be {self._last_step + 1} (steps in order from 0), got {step}")
        t = _number("time_s", time_s)
        ns = int(round(t * 1e9))
        if t < 0 or ns < self._last_ns:
            raise ValueError(f"write_step: time_s must be >= 0 and not run backwards, got {t} after "
                             f"{self._last_ns / 1e9}")
        msg = {
            "step": int(step), "time_s": t, "action": _vector("action", action, 2),
            "speed_mm_s": _number("speed_mm_s", speed_mm_s), "offset_mm": _number("offset_mm", offset_mm),
            "nozzle_mm": _vector("nozzle_mm", nozzle_mm, 3),
            "flow_factor": _number("flow_factor", flow_factor, allow_none=True),
            "reward": _number("reward", reward, allow_none=True), "done": bool(done),
        }
        self._add(S.STEP_TOPIC, msg, ns, int(step))
        if view is not None:
            v = np.asarray(view)
            if v.dtype != np.uint8 or v.ndim != 3 or v.shape[2] != 3:
                raise ValueError(f"write_step: view must be (H, W, 3) uint8 (view_to_uint8 converts a [0, 1] view), "
                                 f"got {v.dtype} {v.shape}")
            img = {"timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9}, "frame_id": S.VIEW_FRAME_ID,
                   "data": base64.b64encode(encode_png(v)).decode("ascii"), "format": "png"}
            self._add(S.VIEW_TOPIC, img, ns, int(step))
        self._last_step, self._last_ns = int(step), ns
        self._steps += 1
        self._flush(force_sync=self._steps % self._fsync_every == 0)

    def write_summary(self, *, steps: int, finished: bool, error: str | None = None, **metrics: float | None) -> None:
        """The print's end: its step count, whether the path was printed to its end, and its
        metrics (average_offset_mm, under_mm, over_mm, height_std_um; None where not known)."""
        self._check_open()
        if self._summary_written:
            raise ValueError("write_summary: the summary was written already")
        known = set(S.SUMMARY_SCHEMA["properties"]) - {"steps", "finished", "error"}
        unknown = set(metrics) - known
        if unknown:
            raise ValueError(f"write_summary: unknown metrics {sorted(unknown)}; known: {sorted(known)}")
        msg = {"steps": int(steps), "finished": bool(finished), "error": error,
               **{k: (None if v is None else float(v)) for k, v in metrics.items()}}
        self._add(S.SUMMARY_TOPIC, msg, self._last_ns, max(self._last_step, 0))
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
            self.write_summary(steps=self._steps, finished=False, error=f"{exc_type.__name__}: {exc}")
        self.close()

    @property
    def steps_written(self) -> int:
        return self._steps

    # ---- internals ----------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: the log is closed")

    def _add(self, topic: str, msg: dict, ns: int, sequence: int) -> None:
        data = json.dumps(msg, separators=(",", ":")).encode()
        self._writer.add_message(self._channels[topic], log_time=ns, data=data, publish_time=ns, sequence=sequence)

    def _flush(self, force_sync: bool) -> None:
        self._writer.flush()  # ends the chunk in progress and writes it out
        if force_sync:
            os.fsync(self._file.fileno())
