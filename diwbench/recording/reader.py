"""Read a print log (MCAP, `diwbench.recording.schema`) into arrays, also one cut short.

    log = read_print_log("logs/print.mcap")
    log.speed_mm_s        # (T,) commanded speed per step, mm/s
    log.views             # (T, 84, 84, 3) uint8, or None if the log has no views
    log.complete          # False if the writer was killed before it closed the file
    log.gcode             # the G-code transcript of a printer print: [{"time_s", "name", "level", "message"}]

The file is read record by record (`mcap.stream_reader.StreamReader`) rather than through its
index, so a file without a footer (a killed writer) yields every step written before the cut
(`diwbench log --recover` rebuilds such a file for tools that read the index).
"""

from __future__ import annotations

import base64
import io
import json
import math
import os
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from diwbench.recording import schema as S


class PrintLogError(ValueError):
    """A file that is not a readable print log; the message names the file and the problem."""


@dataclass
class PrintLog:
    """One print's log as arrays over its T recorded steps (units: s, mm/s, mm).

    metadata: the `diwbench.print` record (JSON values decoded). action (T, 2) in [-1, 1];
    time_s, speed_mm_s, offset_mm, flow_factor (NaN where unknown), reward (NaN where unknown)
    (T,); nozzle_mm (T, 3); done (T,) bool; views (T, H, W, 3) uint8 or None; summary: the
    `/diw/summary` message or None; complete: the file ended with its MCAP footer and closing magic; truncated:
    why reading stopped early, or None. gcode, events: the `/diw/gcode` transcript and the
    `/diw/log` events, each a list of {"time_s" (print time), "name", "level" (foxglove.LogLevel),
    "message"}; heightfields: how many `/diw/heightfield` grids the log holds (`read_heightfields`
    reads them); recovery: the `diwbench.recovery` record of a file rebuilt from a cut one, or None;
    control: the `/diw/control` messages of a closed-loop print (each stage's latency, the frame,
    the timing rules' verdicts), in step order; camera_frames: how many `/camera/image` frames.
    """

    path: str
    metadata: dict[str, Any]
    action: np.ndarray
    time_s: np.ndarray
    speed_mm_s: np.ndarray
    offset_mm: np.ndarray
    nozzle_mm: np.ndarray
    flow_factor: np.ndarray
    reward: np.ndarray
    done: np.ndarray
    views: np.ndarray | None
    summary: dict[str, Any] | None
    complete: bool
    truncated: str | None = None
    extra_topics: dict[str, int] = field(default_factory=dict)
    gcode: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    heightfields: int = 0
    recovery: dict[str, Any] | None = None
    control: list[dict[str, Any]] = field(default_factory=list)
    camera_frames: int = 0

    @property
    def steps(self) -> int:
        return int(self.action.shape[0])

    @property
    def source(self) -> str:
        return str(self.metadata.get("source", ""))

    def describe(self) -> dict[str, Any]:
        """A JSON-ready overview: metadata, step count, duration, mean speed, summary, state of the file."""
        return {
            "path": self.path, "metadata": self.metadata, "steps": self.steps,
            "duration_s": float(self.time_s[-1]) if self.steps else 0.0,
            "mean_speed_mm_s": float(self.speed_mm_s.mean()) if self.steps else None,
            "has_views": self.views is not None, "has_flow_factor": bool(np.isfinite(self.flow_factor).any()),
            "summary": self.summary, "complete": self.complete, "truncated": self.truncated,
            "gcode_lines": len(self.gcode), "events": self.events, "heightfields": self.heightfields,
            "recovery": self.recovery, "extra_topics": self.extra_topics,
            "camera_frames": self.camera_frames, "control_steps": len(self.control),
        }


def _decode_png(data: bytes) -> np.ndarray:
    from PIL import Image

    with Image.open(io.BytesIO(data)) as img:
        return np.asarray(img.convert("RGB"), np.uint8)


def _metadata_value(key: str, text: str) -> Any:
    if key in S.STRING_KEYS:
        return text
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        return text


def read_print_log(path: str | os.PathLike) -> PrintLog:
    """The print log at `path`. PrintLogError (a ValueError) naming the file if it is missing,
    not MCAP, not a diwbench print log, of an unknown format version, or holds malformed steps."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise PrintLogError(f"{path}: no such file")
    channels: dict[int, str] = {}
    metadata: dict[str, Any] | None = None
    recovery: dict[str, Any] | None = None
    steps: list[dict] = []
    views: dict[int, np.ndarray] = {}
    logs: dict[str, list[dict]] = {S.GCODE_TOPIC: [], S.EVENT_TOPIC: []}
    heightfields = 0
    control: list[dict] = []
    camera_frames = 0
    summary = None
    complete, truncated = False, None
    extra: dict[str, int] = {}
    with open(path, "rb") as f:
        head = f.read(8)
        if head != b"\x89MCAP0\r\n":
            raise PrintLogError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
        f.seek(0)
        reader = StreamReader(f, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    continue
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Metadata) and record.name == S.METADATA_NAME:
                    metadata = {k: _metadata_value(k, v) for k, v in record.metadata.items()}
                elif isinstance(record, Metadata) and record.name == S.RECOVERY_METADATA_NAME:
                    recovery = {k: _metadata_value(k, v) for k, v in record.metadata.items()}
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is None:
                        raise PrintLogError(f"{path}: a message on channel {record.channel_id}, which no Channel "
                                            f"record declares")
                    if topic == S.STEP_TOPIC:
                        steps.append(_json(path, topic, record.data))
                    elif topic == S.VIEW_TOPIC:
                        img = _json(path, topic, record.data)
                        try:
                            views[int(record.sequence)] = _decode_png(base64.b64decode(img["data"]))
                        except Exception as err:  # a damaged image: name it, do not guess
                            raise PrintLogError(f"{path}: {topic} of step {record.sequence}: not a PNG image "
                                                f"({type(err).__name__}: {err})") from None
                    elif topic in logs:
                        logs[topic].append(_log_line(path, topic, record, metadata))
                    elif topic == S.HEIGHTFIELD_TOPIC:
                        heightfields += 1
                    elif topic == S.CONTROL_TOPIC:
                        control.append(_json(path, topic, record.data))
                    elif topic == S.CAMERA_TOPIC:
                        camera_frames += 1
                    elif topic == S.BED_IMAGE_TOPIC:
                        continue
                    elif topic == S.NOZZLE_TOPIC:
                        continue  # the same position as the step's nozzle_mm, for Foxglove
                    elif topic == S.SUMMARY_TOPIC:
                        summary = _json(path, topic, record.data)
                    else:
                        extra[topic] = extra.get(topic, 0) + 1
                elif isinstance(record, Footer):
                    complete = True
        except PrintLogError:
            raise
        except (McapError, EOFError, struct.error, ValueError) as err:
            # a writer killed mid-file: keep what was read, say where and why it stopped
            truncated = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
    if metadata is None:
        raise PrintLogError(f"{path}: not a diwbench print log (no {S.METADATA_NAME!r} metadata record"
                            + (f"; reading stopped early: {truncated}" if truncated else "") + ")")
    version = metadata.get("format_version")
    if version != S.FORMAT_VERSION:
        raise PrintLogError(f"{path}: format_version {version!r}; this diwbench reads version {S.FORMAT_VERSION!r}")
    log = _assemble(path, metadata, steps, views, summary, complete and truncated is None, truncated, extra)
    log.gcode, log.events = logs[S.GCODE_TOPIC], logs[S.EVENT_TOPIC]
    log.heightfields, log.recovery = heightfields, recovery
    log.control, log.camera_frames = control, camera_frames
    return log


def _log_line(path: str, topic: str, record, metadata) -> dict[str, Any]:
    """A foxglove.Log message as {"time_s" (print time, s), "name", "level", "message"}."""
    msg = _json(path, topic, record.data)
    if not isinstance(msg.get("message"), str):
        raise PrintLogError(f"{path}: a {topic} message has no text (field 'message')")
    start = (metadata or {}).get("start_time_ns")
    t = (record.log_time - start) / 1e9 if isinstance(start, int) else record.log_time / 1e9
    return {"time_s": t, "name": str(msg.get("name", "")), "level": msg.get("level"), "message": msg["message"]}


def read_heightfields(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """The `/diw/heightfield` grids of a simulated print log, also one cut short: (times (K,) s
    of print time, heights (K, H, W) mm). PrintLogError naming the file if a grid is not the
    uint16 um layout the writer writes."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Metadata
    from mcap.stream_reader import StreamReader

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise PrintLogError(f"{path}: no such file")
    times, grids, topic_ids, start = [], [], set(), 0
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Channel) and record.topic == S.HEIGHTFIELD_TOPIC:
                    topic_ids.add(record.id)
                elif isinstance(record, Metadata) and record.name == S.METADATA_NAME:
                    value = _metadata_value("start_time_ns", record.metadata.get("start_time_ns", "0"))
                    start = value if isinstance(value, int) else 0
                elif isinstance(record, Message) and record.channel_id in topic_ids:
                    grids.append(_grid(path, _json(path, S.HEIGHTFIELD_TOPIC, record.data)))
                    times.append((record.log_time - start) / 1e9)
        except PrintLogError:
            raise
        except (McapError, EOFError, struct.error, ValueError):
            pass  # a cut file: the grids before the cut
    if not grids:
        return np.zeros(0), np.zeros((0, 0, 0))
    return np.asarray(times), np.stack(grids)


def _grid(path: str, grid: dict) -> np.ndarray:
    try:
        cols, fields = int(grid["column_count"]), grid["fields"]
        raw = base64.b64decode(grid["data"])
        ok = (cols > 0 and grid["cell_stride"] == 2 and grid["row_stride"] == 2 * cols and len(fields) == 1
              and fields[0]["type"] == S.UINT16 and fields[0]["offset"] == 0 and len(raw) % (2 * cols) == 0)
    except (KeyError, TypeError, ValueError, IndexError):
        ok = False
    if not ok:
        raise PrintLogError(f"{path}: a {S.HEIGHTFIELD_TOPIC} grid is not one uint16 field {S.HEIGHTFIELD_FIELD!r} "
                            f"per cell")
    return np.frombuffer(raw, "<u2").reshape(-1, cols).astype(np.float64) / 1000.0


def _json(path: str, topic: str, data: bytes) -> dict:
    try:
        msg = json.loads(data)
    except ValueError as err:
        raise PrintLogError(f"{path}: a {topic} message is not JSON ({err})") from None
    if not isinstance(msg, dict):
        raise PrintLogError(f"{path}: a {topic} message is not a JSON object")
    return msg


def _assemble(path, metadata, steps, views, summary, complete, truncated, extra) -> PrintLog:
    for i, msg in enumerate(steps):
        missing = [k for k in S.STEP_SCHEMA["required"] if k not in msg]
        if missing:
            raise PrintLogError(f"{path}: {S.STEP_TOPIC} message {i} lacks {missing}")
        if msg["step"] != i:
            raise PrintLogError(f"{path}: {S.STEP_TOPIC} message {i} has step {msg['step']}; steps must run 0, 1, 2, ...")
        for name in (*S.STEP_NUMBERS, "action", "nozzle_mm"):
            values = msg[name] if isinstance(msg[name], list) else [msg[name]]
            if not values or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                                     for v in values):
                raise PrintLogError(f"{path}: {S.STEP_TOPIC} message {i}: required field {name!r} must be finite "
                                    f"numbers, got {msg[name]!r}")
        if not isinstance(msg["done"], bool):
            raise PrintLogError(f"{path}: {S.STEP_TOPIC} message {i}: required field 'done' must be true or false, "
                                f"got {msg['done']!r}")
    T = len(steps)

    def col(name, shape=(), none=np.nan):
        vals = [none if m.get(name) is None else m[name] for m in steps]
        try:
            return np.asarray(vals, np.float64).reshape((T, *shape))
        except ValueError:
            raise PrintLogError(f"{path}: {S.STEP_TOPIC} field {name!r} is not a number array of shape {shape}") from None

    view_arr = None
    if views and T:
        # only whole steps: a view whose step message was cut off is dropped, a step without a view is an error
        idx = [i for i in range(T) if i in views]
        if len(idx) != T:
            raise PrintLogError(f"{path}: {S.VIEW_TOPIC} has views for {len(idx)} of {T} steps (first missing: "
                                f"{next(i for i in range(T) if i not in views)})")
        shapes = {views[i].shape for i in idx}
        if len(shapes) != 1:
            raise PrintLogError(f"{path}: {S.VIEW_TOPIC} images differ in size: {sorted(shapes)}")
        view_arr = np.stack([views[i] for i in idx])
    return PrintLog(
        path=path, metadata=metadata, action=col("action", (2,)), time_s=col("time_s"),
        speed_mm_s=col("speed_mm_s"), offset_mm=col("offset_mm"), nozzle_mm=col("nozzle_mm", (3,)),
        flow_factor=col("flow_factor"), reward=col("reward"),
        done=np.asarray([bool(m["done"]) for m in steps], bool).reshape(T),
        views=view_arr, summary=summary, complete=complete, truncated=truncated, extra_topics=extra,
    )
