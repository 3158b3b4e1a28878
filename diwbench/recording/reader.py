"""Read a print log (MCAP, `diwbench.recording.schema`) into arrays, also one cut short.

    log = read_print_log("logs/print.mcap")
    log.speed_mm_s        # (T,) commanded speed per step, mm/s
    log.views             # (T, 84, 84, 3) uint8, or None if the log has no views
    log.complete          # False if the writer was killed before it closed the file

The file is read record by record (`mcap.stream_reader.StreamReader`) rather than through its
index, so a file without a footer (a killed writer) yields every step written before the cut.
"""

from __future__ import annotations

import base64
import io
import json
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
    why reading stopped early, or None.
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
            "extra_topics": self.extra_topics,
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
    steps: list[dict] = []
    views: dict[int, np.ndarray] = {}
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
    return _assemble(path, metadata, steps, views, summary, complete and truncated is None, truncated, extra)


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
    T = len(steps)

    def col(name, shape=(), none=np.nan):
        vals = [none if m.get(name) is None else m[name] for m in steps]
        try:
            return np.asarray(vals, np.float64).reshape((T, *shape))
        except ValueError:
            raise PrintLogError(f"{path}: {S.STEP_TOPIC} field {name!r} is not a number array of shape {shape}") from None

    view_arr = None
    if views:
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
