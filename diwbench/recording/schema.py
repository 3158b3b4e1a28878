"""The print-log format: what an MCAP recording of one print holds (docs/log_format.md).

One file per print. Every message is JSON (MCAP message encoding "json", schemas in JSON
Schema), so the file opens in Foxglove and any MCAP reader without our code:

- metadata record `diwbench.print` (string map): FORMAT_VERSION, source ("simulation" or
  "printer"), task, slice, split, seed, policy, env_overrides (JSON), started_utc,
  start_time_ns, and the units of the fields below;
- `/diw/step` (`diwbench.PrintStep`): one per control step, after it; `sequence` = step index;
- `/diw/view` (`foxglove.CompressedImage`, PNG): the 84 x 84 x 3 in-situ view after the step
  (deposit, target, path; the print direction +x), `sequence` = the same step index;
- `/diw/nozzle` (`foxglove.FrameTransform`): the nozzle frame in the bed frame after the step;
- `/diw/heightfield` (`foxglove.Grid`, simulated prints): the deposit's height over the bed;
- `/diw/gcode` (`foxglove.Log`): every G-code line sent to the printer and every line it sent
  back (printer prints);
- `/diw/log` (`foxglove.Log`): what went wrong or was noted during the print (errors, warnings);
- `/diw/summary` (`diwbench.PrintSummary`): once, at the end, the print's metrics (absent in
  a file whose writer was killed);
- `/camera/image` (`foxglove.CompressedImage`, JPEG, closed-loop printer prints): the camera's
  frame each step's decision was taken on, stamped with its capture time;
- `/camera/bed` (`foxglove.CompressedImage`, JPEG): that frame rectified onto the bed grid;
- `/diw/control` (`diwbench.ControlStep`): per step of a closed-loop print, the frame's age, each
  stage's latency, and whether the deadline was missed or the frame stale.

MCAP log times (and the `timestamp` of the Foxglove messages) are wall-clock nanoseconds since
the Unix epoch: the print's start (metadata start_time_ns) plus its print time. The print time
itself, the simulator's clock or the printer's since the print started, is the step's
`time_s`, so a simulated and a recorded print line up on one axis of print time.

Our own messages use mm and s; the Foxglove ones use Foxglove's convention, metres (its 3D
panel draws the nozzle frame and the heightfield together in the bed frame).
"""

from __future__ import annotations

import json

FORMAT_VERSION = "1"
"""Version of this layout; a reader refuses a file of a version it does not know."""

METADATA_NAME = "diwbench.print"
RECOVERY_METADATA_NAME = "diwbench.recovery"
"""The metadata record `diwbench log --recover` adds to a file it rebuilt from a cut one."""
PROFILE = ""  # no ROS profile: plain JSON messages
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"

STEP_TOPIC = "/diw/step"
VIEW_TOPIC = "/diw/view"
NOZZLE_TOPIC = "/diw/nozzle"
HEIGHTFIELD_TOPIC = "/diw/heightfield"
GCODE_TOPIC = "/diw/gcode"
EVENT_TOPIC = "/diw/log"
SUMMARY_TOPIC = "/diw/summary"
CAMERA_TOPIC = "/camera/image"
BED_IMAGE_TOPIC = "/camera/bed"
CONTROL_TOPIC = "/diw/control"

SOURCES = ("simulation", "printer")

BED_FRAME_ID = "bed"
"""The bed frame: origin at the bed's corner, x and y along its sides, z up from the plate."""
NOZZLE_FRAME_ID = "nozzle"
VIEW_FRAME_ID = "nozzle_view"
CAMERA_FRAME_ID = "camera"
MM_TO_M = 1e-3

STEP_SCHEMA_NAME = "diwbench.PrintStep"
STEP_SCHEMA = {
    "title": STEP_SCHEMA_NAME,
    "description": "One control step of a direct-ink-writing print, recorded after the step.",
    "type": "object",
    "properties": {
        "step": {"type": "integer", "minimum": 0, "description": "control step index, from 0"},
        "time_s": {"type": "number", "description": "print time at the end of the step, s"},
        "action": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2,
                   "description": "the executed action in [-1, 1]: (speed, offset)"},
        "speed_mm_s": {"type": "number", "description": "commanded nozzle speed, mm/s"},
        "offset_mm": {"type": "number", "description": "commanded sideways offset from the planned path, mm"},
        "nozzle_mm": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3,
                      "description": "nozzle tip position after the step (x, y, z), mm, bed frame"},
        "flow_factor": {"type": ["number", "null"],
                        "description": "flow during the step as a multiple of the nominal flow; null where unknown (a printer)"},
        "reward": {"type": ["number", "null"], "description": "the environment's reward of the step; null on a printer"},
        "done": {"type": "boolean", "description": "the print ended with this step"},
    },
    "required": ["step", "time_s", "action", "speed_mm_s", "offset_mm", "nozzle_mm", "done"],
}
STEP_NUMBERS = ("time_s", "speed_mm_s", "offset_mm")
"""The required scalar fields of a step: finite numbers, never null or NaN."""

_TIME = {"type": "object", "title": "time", "description": "wall-clock time since the Unix epoch",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
         "required": ["sec", "nsec"]}


def _xyz(title: str, names: str, description: str) -> dict:
    return {"title": title, "type": "object", "description": description,
            "properties": {c: {"type": "number"} for c in names}, "required": list(names)}


VIEW_SCHEMA_NAME = "foxglove.CompressedImage"
VIEW_SCHEMA = {
    "title": VIEW_SCHEMA_NAME,
    "description": "A compressed image (Foxglove's schema): the in-situ view after a step, PNG",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
    "required": ["timestamp", "frame_id", "data", "format"],
}

NOZZLE_SCHEMA_NAME = "foxglove.FrameTransform"
NOZZLE_SCHEMA = {
    "title": NOZZLE_SCHEMA_NAME,
    "description": "A transform between two frames (Foxglove's schema): the nozzle tip in the bed frame, m",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _xyz("foxglove.Vector3", "xyz", "the nozzle tip in the bed frame, m"),
        "rotation": _xyz("foxglove.Quaternion", "xyzw", "identity: the nozzle frame is parallel to the bed's"),
    },
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}

HEIGHTFIELD_SCHEMA_NAME = "foxglove.Grid"
HEIGHTFIELD_FIELD = "height_um"
"""The one field of a heightfield grid: deposit height over the plate, um, uint16 little-endian."""
HEIGHTFIELD_SCHEMA = {
    "title": HEIGHTFIELD_SCHEMA_NAME,
    "description": "A 2D grid of data (Foxglove's schema): the deposit's height over the bed, um per cell",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": {"type": "object", "title": "foxglove.Pose",
                 "properties": {"position": _xyz("foxglove.Vector3", "xyz", "the grid's corner, m"),
                                "orientation": _xyz("foxglove.Quaternion", "xyzw", "identity")}},
        "column_count": {"type": "integer", "minimum": 0},
        "cell_size": _xyz("foxglove.Vector2", "xy", "cell size along x and y, m"),
        "row_stride": {"type": "integer", "minimum": 0},
        "cell_stride": {"type": "integer", "minimum": 0},
        "fields": {"type": "array", "items": {
            "type": "object", "title": "foxglove.PackedElementField",
            "properties": {"name": {"type": "string"}, "offset": {"type": "integer", "minimum": 0},
                           "type": {"type": "integer", "description": "foxglove.NumericType (3: UINT16)"}}}},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
    "required": ["timestamp", "frame_id", "pose", "column_count", "cell_size", "row_stride", "cell_stride",
                 "fields", "data"],
}
UINT16 = 3
"""foxglove.NumericType of an unsigned 16-bit integer."""

LOG_SCHEMA_NAME = "foxglove.Log"
LOG_LEVELS = {"unknown": 0, "debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}
"""foxglove.LogLevel by name."""
LOG_SCHEMA = {
    "title": LOG_SCHEMA_NAME,
    "description": "A log message (Foxglove's schema)",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": {"type": "integer", "enum": sorted(LOG_LEVELS.values()),
                  "description": "foxglove.LogLevel: 0 unknown, 1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"},
        "name": {"type": "string", "description": "who said it: host (sent to the printer), printer (its reply), "
                                                  "diwbench (an event of the print)"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}
GCODE_DIRECTIONS = {"sent": "host", "received": "printer"}
"""`write_gcode` direction -> the foxglove.Log `name` of the line."""
EVENT_NAME = "diwbench"

SUMMARY_SCHEMA_NAME = "diwbench.PrintSummary"
SUMMARY_SCHEMA = {
    "title": SUMMARY_SCHEMA_NAME,
    "description": "The metrics of a finished print (see docs/observation_reward.md).",
    "type": "object",
    "properties": {
        "steps": {"type": "integer", "minimum": 0},
        "finished": {"type": "boolean", "description": "the path was printed to its end"},
        "average_offset_mm": {"type": ["number", "null"]},
        "under_mm": {"type": ["number", "null"]},
        "over_mm": {"type": ["number", "null"]},
        "height_std_um": {"type": ["number", "null"]},
        "error": {"type": ["string", "null"], "description": "why the print stopped early, if it did"},
    },
    "required": ["steps", "finished"],
}

CONTROL_STAGES = ("frame_wait", "rectify", "ink", "observe", "policy", "command")
"""The stages of a closed-loop step, in order: waiting for a fresh frame, rectifying it,
measuring its ink, building the observation, the policy, and sending the command (until the
firmware's `ok`)."""
CONTROL_SCHEMA_NAME = "diwbench.ControlStep"
CONTROL_SCHEMA = {
    "title": CONTROL_SCHEMA_NAME,
    "description": "How one closed-loop step was decided: the frame, each stage's latency, the timing rules.",
    "type": "object",
    "properties": {
        "step": {"type": "integer", "minimum": 0, "description": "the control step the decision is for"},
        "time_s": {"type": "number", "description": "print time when the command was sent, s"},
        "frame_index": {"type": ["integer", "null"], "description": "the camera frame's number (null: no fresh frame)"},
        "frame_time_s": {"type": ["number", "null"], "description": "the frame's capture time, print time, s"},
        "frame_age_ms": {"type": ["number", "null"], "description": "the frame's age when its observation was built, ms"},
        "stages_ms": {"type": "object", "description": "latency of each stage, ms: " + ", ".join(CONTROL_STAGES),
                      "properties": {k: {"type": "number"} for k in CONTROL_STAGES}},
        "frame_to_command_ms": {"type": "number",
                                "description": "from the frame's capture to the command's ok, ms"},
        "deadline_missed": {"type": "boolean",
                            "description": "the command went out after the printer's queued moves had run out"},
        "stale": {"type": "boolean", "description": "no fresh frame came in time: the last action was held"},
        "action": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2},
        "reported_mm": {"type": ["array", "null"], "items": {"type": "number"},
                        "description": "the position the printer reported (M114) after the step's command, bed frame, mm"},
    },
    "required": ["step", "time_s", "stages_ms", "frame_to_command_ms", "deadline_missed", "stale", "action"],
}

SCHEMAS = {
    STEP_TOPIC: (STEP_SCHEMA_NAME, STEP_SCHEMA),
    VIEW_TOPIC: (VIEW_SCHEMA_NAME, VIEW_SCHEMA),
    NOZZLE_TOPIC: (NOZZLE_SCHEMA_NAME, NOZZLE_SCHEMA),
    HEIGHTFIELD_TOPIC: (HEIGHTFIELD_SCHEMA_NAME, HEIGHTFIELD_SCHEMA),
    GCODE_TOPIC: (LOG_SCHEMA_NAME, LOG_SCHEMA),
    EVENT_TOPIC: (LOG_SCHEMA_NAME, LOG_SCHEMA),
    SUMMARY_TOPIC: (SUMMARY_SCHEMA_NAME, SUMMARY_SCHEMA),
    CAMERA_TOPIC: (VIEW_SCHEMA_NAME, VIEW_SCHEMA),
    BED_IMAGE_TOPIC: (VIEW_SCHEMA_NAME, VIEW_SCHEMA),
    CONTROL_TOPIC: (CONTROL_SCHEMA_NAME, CONTROL_SCHEMA),
}
"""topic -> (schema name, JSON Schema). A channel is registered when its first message is written."""

STRING_KEYS = ("format_version", "source", "task", "split", "policy", "started_utc", "diwbench_version", "device")
"""Metadata keys whose values are text; every other value is stored as JSON (numbers, dicts)."""

METADATA_UNITS = {"length": "mm", "time": "s", "speed": "mm/s",
                  "log_time": "ns since the Unix epoch (start_time_ns + print time)",
                  "foxglove_length": "m"}


def schema_bytes(schema: dict) -> bytes:
    """A JSON Schema as the bytes of an MCAP Schema record."""
    return json.dumps(schema, sort_keys=True).encode()


def timestamp(ns: int) -> dict[str, int]:
    """Nanoseconds since the epoch as Foxglove's time {"sec", "nsec"}."""
    return {"sec": int(ns) // 10**9, "nsec": int(ns) % 10**9}
