"""A printer's settings (TOML): its port, where the simulator's bed lies in its frame, how it
switches the dispenser, its travel speeds. `diwbench print --profile FILE` reads one.

    port = "/dev/ttyUSB0"
    baud = 115200
    bed_origin_mm = [60.0, 60.0, 0.0]   # printer coordinates of the bed frame's (0, 0, 0)
    dispense_on = "M42 P4 S255"         # pressure on (a digital out driving the dispenser's valve)
    dispense_off = "M42 P4 S0"
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, field


@dataclass(frozen=True)
class PrinterProfile:
    """Units: mm, mm/s, s. bed_origin_mm: (3,) the printer coordinates of the bed frame's origin
    (the corner of the simulator's 18 mm bed, on the plate's surface). z_offset_mm is added to
    every z (the nozzle's height calibration). travel_feed_mm_s and lift_mm: travel between
    runs, lifted. start_gcode / end_gcode: sent before and after a print."""

    port: str = "fake://"
    baud: int = 115200
    bed_origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    z_offset_mm: float = 0.0
    travel_feed_mm_s: float = 10.0
    lift_mm: float = 1.0
    max_feed_mm_s: float = 20.0
    dispense_on: str = "M42 P4 S255"
    dispense_off: str = "M42 P4 S0"
    start_gcode: tuple[str, ...] = ("G21", "G90", "G28")
    end_gcode: tuple[str, ...] = ("M400",)
    reply_timeout_s: float = 10.0
    max_resends: int = 5
    name: str = field(default="default")

    def __post_init__(self):
        origin = tuple(float(v) for v in self.bed_origin_mm)
        if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
            raise ValueError(f"printer profile {self.name}: bed_origin_mm must be 3 finite numbers (mm), "
                             f"got {self.bed_origin_mm!r}")
        object.__setattr__(self, "bed_origin_mm", origin)
        for key in ("travel_feed_mm_s", "lift_mm", "max_feed_mm_s", "reply_timeout_s"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"printer profile {self.name}: {key} must be a positive number, got {v!r}")
        if not isinstance(self.baud, int) or self.baud <= 0:
            raise ValueError(f"printer profile {self.name}: baud must be a positive integer, got {self.baud!r}")
        if not isinstance(self.max_resends, int) or self.max_resends < 0:
            raise ValueError(f"printer profile {self.name}: max_resends must be an integer >= 0, got "
                             f"{self.max_resends!r}")
        for key in ("dispense_on", "dispense_off", "port"):
            if not isinstance(getattr(self, key), str) or not getattr(self, key).strip():
                raise ValueError(f"printer profile {self.name}: {key} must be a non-empty string")
        for key in ("start_gcode", "end_gcode"):
            lines = getattr(self, key)
            if isinstance(lines, str) or not all(isinstance(t, str) for t in lines):
                raise ValueError(f"printer profile {self.name}: {key} must be a list of G-code lines")
            object.__setattr__(self, key, tuple(lines))

    def to_printer(self, xyz_bed_mm) -> tuple[float, float, float]:
        """A point of the bed frame (mm) in the printer's frame (mm), z offset included."""
        x, y, z = (float(v) for v in xyz_bed_mm)
        ox, oy, oz = self.bed_origin_mm
        return x + ox, y + oy, z + oz + self.z_offset_mm


def load_profile(path: str | os.PathLike, **overrides) -> PrinterProfile:
    """The profile in the TOML file at `path` (keys as `PrinterProfile`'s fields), with
    `overrides` on top. ValueError naming the file and the key if a key is unknown or bad."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ValueError(f"printer profile {path}: no such file") from None
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"printer profile {path}: not valid TOML ({err})") from None
    known = {f.name for f in dataclasses.fields(PrinterProfile)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"printer profile {path}: unknown keys {unknown}; known: {sorted(known)}")
    data.setdefault("name", os.path.basename(path))
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return PrinterProfile(**data)
    except (TypeError, ValueError) as err:
        raise ValueError(str(err).replace(f"printer profile {data['name']}", f"printer profile {path}")) from None
