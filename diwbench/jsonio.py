"""JSON output, one convention for every command: `--json [FILE]` writes the result to FILE,
atomically, or to stdout when no FILE is given; non-finite numbers become null (strict JSON
has no NaN or Infinity)."""

from __future__ import annotations

import argparse
import json
import math
import os
from typing import Any

import numpy as np


def json_safe(obj: Any) -> Any:
    """`obj` with numpy scalars and arrays as Python values and non-finite floats as None."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def write_json(path: str, obj: Any) -> None:
    """Write `obj` (made JSON-safe) to `path` atomically: a crash leaves the old file or the new
    one, whole."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(json_safe(obj), f, indent=2)
        f.write("\n")
    os.replace(tmp, path)


def emit_json(target: str | None, obj: Any) -> bool:
    """A command's `--json [FILE]`: write `obj` to FILE, or print it to stdout for "-" (the flag
    without a file); nothing for None. True if it went to stdout, where the command then prints
    nothing else there."""
    if not target:
        return False
    if target == "-":
        print(json.dumps(json_safe(obj), indent=2))
        return True
    write_json(target, obj)
    return False


def add_json_argument(parser: argparse.ArgumentParser, what: str = "the result") -> None:
    """The `--json [FILE]` option (no FILE: stdout), as every command takes it."""
    parser.add_argument("--json", nargs="?", const="-", metavar="FILE",
                        help=f"write {what} as JSON to FILE (no FILE: to stdout)")
