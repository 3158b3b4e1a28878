"""G-code lines and firmware replies of the serial protocol (Marlin's, which most gantry
printers and many DIW conversions run).

Every line is sent numbered and checksummed, `N<n> <command>*<checksum>`, the checksum the XOR
of the line's bytes before `*`; the firmware answers `ok` once it has queued the line, or asks
for it again (`Resend: <n>`) if it arrived damaged. Moves are `G1 X Y Z F`, with F in mm/min.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass


def checksum(text: str) -> int:
    """XOR of the bytes of `text` (Marlin's line checksum)."""
    c = 0
    for b in text.encode("ascii"):
        c ^= b
    return c


def numbered(line_number: int, command: str) -> str:
    """`command` as the numbered, checksummed line the firmware expects (no newline)."""
    command = command.strip()
    if not command or "\n" in command or "*" in command or ";" in command:
        raise ValueError(f"G-code command must be one non-empty line without '*' or ';', got {command!r}")
    body = f"N{int(line_number)} {command}"
    return f"{body}*{checksum(body)}"


def parse_numbered(line: str) -> tuple[int, str]:
    """(line number, command) of a numbered line; ValueError if its checksum does not match."""
    m = re.fullmatch(r"N(-?\d+) (.*)\*(\d+)", line.strip())
    if m is None:
        raise ValueError(f"not a numbered G-code line: {line!r}")
    body = line.strip().rsplit("*", 1)[0]
    if checksum(body) != int(m.group(3)):
        raise ValueError(f"checksum mismatch in {line!r}")
    return int(m.group(1)), m.group(2)


def _coord(name: str, value: float) -> str:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"G1 {name} must be finite, got {value}")
    return f"{name}{v:.3f}"


def move(x_mm: float, y_mm: float, z_mm: float, feed_mm_s: float) -> str:
    """`G1` to (x, y, z) mm in the printer's frame at `feed_mm_s` (sent as F in mm/min)."""
    f = float(feed_mm_s)
    if not (math.isfinite(f) and f > 0):
        raise ValueError(f"G1 feed must be a positive number of mm/s, got {feed_mm_s}")
    return f"G1 {_coord('X', x_mm)} {_coord('Y', y_mm)} {_coord('Z', z_mm)} F{f * 60.0:.2f}"


@dataclass(frozen=True)
class Reply:
    """One line from the firmware. kind: "ok", "resend" (line = the number it wants), "busy",
    "error" (text says what), "position" (position = (x, y, z) mm), "start" (it reset), or
    "other" (echo and the like)."""

    kind: str
    text: str
    line: int | None = None
    position: tuple[float, float, float] | None = None


_POSITION = re.compile(r"X:\s*(-?[\d.]+)\s+Y:\s*(-?[\d.]+)\s+Z:\s*(-?[\d.]+)")


def parse_reply(text: str) -> Reply:
    """The meaning of one firmware line (see `Reply`)."""
    t = text.strip()
    low = t.lower()
    if low.startswith("ok"):
        return Reply("ok", t)
    m = re.match(r"(?:resend|rs)[:\s]\s*N?(\d+)", t, flags=re.IGNORECASE)
    if m:
        return Reply("resend", t, line=int(m.group(1)))
    if low.startswith("echo:busy"):
        return Reply("busy", t)
    if low.startswith(("error", "!!")):
        return Reply("error", t)
    if low == "start":
        return Reply("start", t)
    m = _POSITION.match(t)
    if m:
        return Reply("position", t, position=(float(m.group(1)), float(m.group(2)), float(m.group(3))))
    return Reply("other", t)


def is_line_error(reply: Reply) -> bool:
    """A firmware error about a damaged or out-of-order line, which a resend answers (not a halt)."""
    low = reply.text.lower()
    return reply.kind == "error" and ("checksum" in low or "line number" in low or "last line" in low)
