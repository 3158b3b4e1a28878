"""The print log's Foxglove channels: every message of a Foxglove type validates against the
schema Foxglove publishes (tests/data/foxglove_schemas, see its README), and log times are
wall-clock time."""

import json
import time
from pathlib import Path

import numpy as np
import pytest

from diwbench.recording import PrintLogWriter, read_print_log
from diwbench.recording import schema as S
from diwbench.recording.reader import read_heightfields

jsonschema = pytest.importorskip("jsonschema")

SCHEMAS = Path(__file__).parent / "data" / "foxglove_schemas"


def _foxglove(name: str) -> dict:
    return json.loads((SCHEMAS / f"{name.split('.', 1)[1]}.json").read_text())


def _write(path, start_ns=None):
    with PrintLogWriter(path, source="printer", task="Outline-v0", slice=0, start_time_ns=start_ns) as log:
        log.write_gcode("sent", "N1 G28*18", 0.0)
        log.write_gcode("received", "ok\n", 0.01)
        log.write_gcode("sent", "M42 P4 S255", 0.02)
        log.write_gcode("received", "echo:Unknown command: \"M42 P4 S255\"", 0.03)
        log.write_gcode("received", "Error:Printer halted. kill() called!", 0.04)
        for t in range(3):
            log.write_step(step=t, time_s=0.5 * (t + 1), action=[0.1, 0.0], speed_mm_s=1.1, offset_mm=0.0,
                           nozzle_mm=[4.0 + t, 5.0, 0.254], done=t == 2, view=np.full((6, 7, 3), 40 * t, np.uint8))
        heights = np.zeros((4, 6))
        heights[1, 2] = 0.2544
        log.write_heightfield(time_s=1.5, height_mm=heights, cell_mm=0.25)
        log.write_event("warning", "the camera dropped a frame")
        log.write_summary(steps=3, finished=False, error="PrinterError: halted")


def _messages(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        return [(schema, channel, message) for schema, channel, message in reader.iter_messages()]


def test_every_foxglove_message_validates_against_foxglove_schema(tmp_path):
    path = tmp_path / "p.mcap"
    _write(path)
    seen = {}
    for schema, channel, message in _messages(path):
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        msg = json.loads(message.data)
        # our own schema, as registered in the file, holds for every message
        jsonschema.validate(msg, json.loads(schema.data))
        if schema.name.startswith("foxglove."):
            official = _foxglove(schema.name)
            assert official["title"] == schema.name
            jsonschema.Draft202012Validator(official).validate(msg)
            seen[schema.name] = seen.get(schema.name, 0) + 1
    assert seen == {"foxglove.Log": 7, "foxglove.FrameTransform": 3, "foxglove.CompressedImage": 3,
                    "foxglove.Grid": 1}


def test_a_message_off_foxglove_schema_is_caught_by_the_check():
    """The check itself: a FrameTransform whose translation is a list, a Log whose level is a name."""
    bad_tf = {"timestamp": {"sec": 1, "nsec": 0}, "parent_frame_id": "bed", "child_frame_id": "nozzle",
              "translation": [0, 0, 0], "rotation": {"x": 0, "y": 0, "z": 0, "w": 1}}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft202012Validator(_foxglove("foxglove.FrameTransform")).validate(bad_tf)
    bad_log = {"timestamp": {"sec": 1, "nsec": 0}, "level": "info", "message": "", "name": "", "file": "", "line": 0}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft202012Validator(_foxglove("foxglove.Log")).validate(bad_log)


def test_log_times_are_wall_clock_from_the_print_start(tmp_path):
    before = time.time_ns()
    _write(tmp_path / "now.mcap")
    after = time.time_ns()
    log = read_print_log(tmp_path / "now.mcap")
    start = log.metadata["start_time_ns"]
    assert before <= start <= after
    for _, channel, message in _messages(tmp_path / "now.mcap"):
        msg = json.loads(message.data)
        assert before <= message.log_time <= after + 3 * 10**9  # start + at most 1.5 s of print time
        if "timestamp" in msg:
            assert msg["timestamp"]["sec"] * 10**9 + msg["timestamp"]["nsec"] == message.log_time
        if channel.topic == S.STEP_TOPIC:
            assert message.log_time == start + round(msg["time_s"] * 1e9)
    # a given start (a printer's clock) is kept to the nanosecond
    _write(tmp_path / "given.mcap", start_ns=1_700_000_000_123_456_789)
    first = min(m.log_time for _, _, m in _messages(tmp_path / "given.mcap"))
    assert first == 1_700_000_000_123_456_789


def test_gcode_transcript_levels_and_the_nozzle_frame(tmp_path):
    path = tmp_path / "p.mcap"
    _write(path)
    log = read_print_log(path)
    assert [(g["name"], g["level"], g["message"]) for g in log.gcode] == [
        ("host", 2, "N1 G28*18"), ("printer", 2, "ok"), ("host", 2, "M42 P4 S255"),
        ("printer", 3, 'echo:Unknown command: "M42 P4 S255"'), ("printer", 4, "Error:Printer halted. kill() called!")]
    assert log.gcode[1]["time_s"] == pytest.approx(0.01)
    assert [(e["level"], e["message"]) for e in log.events] == [
        (3, "the camera dropped a frame"), (4, "the print stopped: PrinterError: halted")]
    frames = [json.loads(m.data) for _, c, m in _messages(path) if c.topic == S.NOZZLE_TOPIC]
    assert [f["translation"] for f in frames] == [{"x": pytest.approx((4.0 + t) / 1000), "y": pytest.approx(0.005),
                                                    "z": pytest.approx(0.000254)} for t in range(3)]
    assert {(f["parent_frame_id"], f["child_frame_id"]) for f in frames} == {("bed", "nozzle")}


def test_heightfield_round_trip(tmp_path):
    path = tmp_path / "p.mcap"
    _write(path)
    times, grids = read_heightfields(path)
    assert times.tolist() == [1.5] and grids.shape == (1, 4, 6)
    assert grids[0, 1, 2] == pytest.approx(0.254, abs=1e-9) and grids.sum() == pytest.approx(0.254)
    grid = next(json.loads(m.data) for _, c, m in _messages(path) if c.topic == S.HEIGHTFIELD_TOPIC)
    assert grid["cell_size"] == {"x": 0.00025, "y": 0.00025} and grid["column_count"] == 6


@pytest.mark.parametrize("kwargs, message", [
    ({"height_mm": np.zeros(5)}, "height_mm must be a finite (H, W) array"),
    ({"height_mm": np.full((2, 2), np.nan)}, "height_mm must be a finite (H, W) array"),
    ({"height_mm": np.full((2, 2), 70.0)}, "below 65.5 mm"),
    ({"cell_mm": 0}, "cell_mm must be a positive number"),
    ({"time_s": -1}, "time_s must be a finite print time"),
])
def test_bad_heightfields_are_refused_by_name(tmp_path, kwargs, message):
    args = dict(time_s=0.0, height_mm=np.zeros((2, 2)), cell_mm=0.1)
    args.update(kwargs)
    with PrintLogWriter(tmp_path / "p.mcap", source="simulation") as log:
        with pytest.raises(ValueError) as err:
            log.write_heightfield(**args)
    assert message in str(err.value)


def test_bad_gcode_and_events_are_refused(tmp_path):
    with PrintLogWriter(tmp_path / "p.mcap", source="printer") as log:
        with pytest.raises(ValueError, match="direction must be one of"):
            log.write_gcode("out", "G28", 0.0)
        with pytest.raises(ValueError, match="text must be a str"):
            log.write_gcode("sent", b"G28", 0.0)
        with pytest.raises(ValueError, match="time_s must be a finite"):
            log.write_gcode("sent", "G28", float("nan"))
        with pytest.raises(ValueError, match="level must be one of"):
            log.write_event("loud", "x")
    assert read_print_log(tmp_path / "p.mcap").gcode == []
