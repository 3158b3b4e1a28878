"""A printer's settings (TOML): its port, where the simulator's bed lies in its frame, how it
switches the dispenser, its travel speeds. `diwbench print --profile FILE` reads one.

    port = "/dev/ttyUSB0"
    baud = 115200
    bed_origin_mm = [60.0, 60.0, 0.0]   # printer coordinates of the bed frame's (0, 0, 0)
    dispense_on = "M42 P4 S255"         # pressure on (a digital out driving the dispenser's valve)
    dispense_off = "M42 P4 S0"
    machine_min_mm = [0.0, 0.0, 0.0]    # the machine's travel: nothing outside is ever sent
    machine_max_mm = [220.0, 220.0, 250.0]
    camera = "0"                        # the camera above the bed (diwbench.camera.source.open_camera)
    camera_calibration = "camera.json"  # its calibration (`diwbench camera calibrate`), beside this file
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
    every z (the nozzle's height calibration). machine_min_mm / machine_max_mm: (3,) the
    machine's travel; no move outside is sent, and a print that would leave it is refused
    before it starts. travel_feed_mm_s and lift_mm: travel between runs, lifted.
    dispense_synchronised: the firmware runs dispense_on / dispense_off in order with the
    queued moves (a planned output, such as Marlin's fan M106 / M107); false (M42, which
    switches at once): each switch waits for the moves first (M400). start_gcode / end_gcode:
    sent before and after a print. boot_wait_s: how long the board may take to boot when its
    port opens (many reset then); reply_timeout_s, max_resends: when the driver gives up.
    camera: the camera source (`diwbench.camera.source.open_camera`; "" none); camera_calibration:
    its calibration file (`diwbench camera calibrate`; a relative path is taken from the
    profile's folder)."""

    port: str = "fake://"
    baud: int = 115200
    bed_origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    z_offset_mm: float = 0.0
    travel_feed_mm_s: float = 10.0
    lift_mm: float = 1.0
    max_feed_mm_s: float = 20.0
    dispense_on: str = "M42 P4 S255"
    dispense_off: str = "M42 P4 S0"
    dispense_synchronised: bool = False
    machine_min_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    machine_max_mm: tuple[float, float, float] = (220.0, 220.0, 250.0)
    start_gcode: tuple[str, ...] = ("G21", "G90", "G28")
    end_gcode: tuple[str, ...] = ("M400",)
    reply_timeout_s: float = 10.0
    max_resends: int = 5
    boot_wait_s: float = 3.0
    camera: str = ""
    camera_calibration: str = ""
    name: str = field(default="default")

    def __post_init__(self):
        for key in ("bed_origin_mm", "machine_min_mm", "machine_max_mm"):
            object.__setattr__(self, key, self._point(key))
        for key in ("travel_feed_mm_s", "lift_mm", "max_feed_mm_s", "reply_timeout_s"):
            v = getattr(self, key)
            if not (_is_number(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"printer profile {self.name}: {key} must be a positive number, got {v!r}")
        for key in ("z_offset_mm", "boot_wait_s"):
            v = getattr(self, key)
            if not (_is_number(v) and math.isfinite(v)) or (key == "boot_wait_s" and v < 0):
                raise ValueError(f"printer profile {self.name}: {key} must be a {'number >= 0' if key == 'boot_wait_s' else 'finite number'}, "
                                 f"got {v!r}")
        if not isinstance(self.dispense_synchronised, bool):
            raise ValueError(f"printer profile {self.name}: dispense_synchronised must be true or false, got "
                             f"{self.dispense_synchronised!r}")
        lo, hi = self.machine_min_mm, self.machine_max_mm
        for axis, a, b in zip("xyz", lo, hi):
            if not a < b:
                raise ValueError(f"printer profile {self.name}: machine_min_mm must be below machine_max_mm on "
                                 f"every axis, got {axis} {a:g} .. {b:g}")
        for axis, v, a, b in zip("xyz", self.bed_origin_mm, lo, hi):
            if not a <= v <= b:
                raise ValueError(f"printer profile {self.name}: bed_origin_mm {list(self.bed_origin_mm)} is off the "
                                 f"machine: {axis} = {v:g} mm, outside its travel [{a:g}, {b:g}] "
                                 f"(machine_min_mm / machine_max_mm)")
        if not isinstance(self.baud, int) or isinstance(self.baud, bool) or self.baud <= 0:
            raise ValueError(f"printer profile {self.name}: baud must be a positive integer, got {self.baud!r}")
        if not isinstance(self.max_resends, int) or isinstance(self.max_resends, bool) or self.max_resends < 0:
            raise ValueError(f"printer profile {self.name}: max_resends must be an integer >= 0, got "
                             f"{self.max_resends!r}")
        for key in ("camera", "camera_calibration"):
            if not isinstance(getattr(self, key), str):
                raise ValueError(f"printer profile {self.name}: {key} must be a string, got {getattr(self, key)!r}")
        for key in ("dispense_on", "dispense_off", "port"):
            if not isinstance(getattr(self, key), str) or not getattr(self, key).strip():
                raise ValueError(f"printer profile {self.name}: {key} must be a non-empty string")
        for key in ("start_gcode", "end_gcode"):
            lines = getattr(self, key)
            if isinstance(lines, str) or not all(isinstance(t, str) for t in lines):
                raise ValueError(f"printer profile {self.name}: {key} must be a list of G-code lines")
            object.__setattr__(self, key, tuple(lines))

    def _point(self, key: str) -> tuple[float, float, float]:
        v = getattr(self, key)
        if isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or len(v) != 3 or not all(_is_number(c) for c in v) \
                or not all(math.isfinite(c) for c in v):
            raise ValueError(f"printer profile {self.name}: {key} must be 3 finite numbers (mm), got {v!r}")
        return tuple(float(c) for c in v)

    @property
    def limits_mm(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(machine_min_mm, machine_max_mm), as `PrinterDriver` takes them."""
        return self.machine_min_mm, self.machine_max_mm

    def to_printer(self, xyz_bed_mm) -> tuple[float, float, float]:
        """A point of the bed frame (mm) in the printer's frame (mm), z offset included."""
        x, y, z = (float(v) for v in xyz_bed_mm)
        ox, oy, oz = self.bed_origin_mm
        return x + ox, y + oy, z + oz + self.z_offset_mm


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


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
    cal = data.get("camera_calibration")
    if isinstance(cal, str) and cal and not os.path.isabs(cal):
        data["camera_calibration"] = os.path.join(os.path.dirname(os.path.abspath(path)), cal)
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return PrinterProfile(**data)
    except (TypeError, ValueError) as err:
        raise ValueError(str(err).replace(f"printer profile {data['name']}", f"printer profile {path}")) from None
