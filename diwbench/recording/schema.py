"""The print-log format: what an MCAP recording of one print holds (docs/log_format.md).

One file per print. Every message is JSON (MCAP message encoding "json", schemas in JSON
Schema), so the file opens in Foxglove and any MCAP reader without our code:

- metadata record `diwbench.print` (string map): FORMAT_VERSION, source ("simulation" or
  "printer"), task, slice, split, seed, policy, env_overrides (JSON), started_utc, and the
  units of the fields below;
- `/diw/step` (`diwbench.PrintStep`): one per control step, after it; `sequence` = step index;
- `/diw/view` (`foxglove.CompressedImage`, PNG): the 84 x 84 x 3 in-situ view after the step
  (deposit, target, path; the print direction +x), `sequence` = the same step index;
- `/diw/summary` (`diwbench.PrintSummary`): once, at the end, the print's metrics (absent in
  a file whose writer was killed).

MCAP log times are nanoseconds of print time (the simulator's clock, or the printer's since
the print started), so a simulated and a recorded print line up on one time axis.
"""

from __future__ import annotations

import json

FORMAT_VERSION = "1"
"""Version of this layout; a reader refuses a file of a version it does not know."""

METADATA_NAME = "diwbench.print"
PROFILE = ""  # no ROS profile: plain JSON messages
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"

STEP_TOPIC = "/diw/step"
VIEW_TOPIC = "/diw/view"
SUMMARY_TOPIC = "/diw/summary"

SOURCES = ("simulation", "printer")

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

VIEW_SCHEMA_NAME = "foxglove.CompressedImage"
VIEW_SCHEMA = {
    "title": VIEW_SCHEMA_NAME,
    "description": "A compressed image (Foxglove's well-known schema)",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                       "nsec": {"type": "integer", "minimum": 0}}},
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}
VIEW_FRAME_ID = "nozzle_view"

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

SCHEMAS = {
    STEP_TOPIC: (STEP_SCHEMA_NAME, STEP_SCHEMA),
    VIEW_TOPIC: (VIEW_SCHEMA_NAME, VIEW_SCHEMA),
    SUMMARY_TOPIC: (SUMMARY_SCHEMA_NAME, SUMMARY_SCHEMA),
}

STRING_KEYS = ("format_version", "source", "task", "split", "policy", "started_utc", "diwbench_version", "device")
"""Metadata keys whose values are text; every other value is stored as JSON (numbers, dicts)."""

METADATA_UNITS = {"length": "mm", "time": "s", "speed": "mm/s", "log_time": "ns of print time"}


def schema_bytes(schema: dict) -> bytes:
    """A JSON Schema as the bytes of an MCAP Schema record."""
    return json.dumps(schema, sort_keys=True).encode()
