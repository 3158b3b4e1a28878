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
    """One line from the firmware. kind: "ok" (it took the line; position set when the ok
    carries one, as `ok X:.. Y:.. Z:..`), "resend" (line = the number it wants), "busy" (it is
    working: keep waiting), "error" (text says what; see `is_line_error`, `is_halt`), "position"
    (position = (x, y, z) mm, an M114 report), "start" (it has just booted or reset), or
    "other" (echo, `wait`, temperatures and the like)."""

    kind: str
    text: str
    line: int | None = None
    position: tuple[float, float, float] | None = None


_NUMBER = r"([-+]?\d+(?:\.\d*)?|[-+]?\.\d+)"
_POSITION = re.compile(rf"\bX:\s*{_NUMBER}\s+Y:\s*{_NUMBER}\s+Z:\s*{_NUMBER}")
_RESEND = re.compile(r"(?:resend|rs)\s*:?\s*N?:?\s*(\d+)", flags=re.IGNORECASE)
# Marlin's host keepalive is "echo:busy: processing" (or "paused for user", "paused for input");
# other firmwares and simulators drop the echo: or the space ("busy:processing")
_BUSY = re.compile(r"(?:echo:\s*)?busy\b", flags=re.IGNORECASE)


def _position(text: str) -> tuple[float, float, float] | None:
    m = _POSITION.search(text)
    return None if m is None else (float(m.group(1)), float(m.group(2)), float(m.group(3)))


def parse_reply(text: str) -> Reply:
    """The meaning of one firmware line (see `Reply`)."""
    t = text.strip()
    low = t.lower()
    if low == "ok" or low.startswith("ok ") or low.startswith("ok:"):
        # Marlin's ADVANCED_OK ("ok N12 P15 B3"), temperatures ("ok T:21.3 /0.0") or, in some
        # firmwares and OctoPrint's virtual printer, M114's position on the ok line itself
        return Reply("ok", t, position=_position(t[2:]) if "X:" in t else None)
    m = _RESEND.match(t)
    if m:
        return Reply("resend", t, line=int(m.group(1)))
    if _BUSY.match(t):
        return Reply("busy", t)
    if low.startswith(("error", "!!", "fatal", "echo:unknown command", "unknown command")):
        return Reply("error", t)
    if low == "start":
        return Reply("start", t)
    pos = _position(t) if t.startswith("X:") else None
    if pos is not None:
        return Reply("position", t, position=pos)
    return Reply("other", t)


def is_line_error(reply: Reply) -> bool:
    """A firmware error about a damaged or out-of-order line, which the resend request after it
    answers (not a failed command): Marlin's "checksum mismatch", "Line Number is not Last Line
    Number+1", "No Checksum with line number", and OctoPrint's virtual printer's "expected line"."""
    low = reply.text.lower()
    return reply.kind == "error" and ("checksum" in low or "line number" in low or "last line" in low
                                      or "expected line" in low)


def is_halt(reply: Reply) -> bool:
    """An error after which the firmware takes no more commands until it is reset (Marlin's
    kill(): "Printer halted. kill() called!", "Printer stopped due to errors"; an emergency stop;
    Klipper's shutdown; Repetier's "fatal:")."""
    low = reply.text.lower()
    return reply.kind == "error" and (low.startswith("fatal") or any(
        w in low for w in ("halted", "kill", "stopped", "shutdown", "emergency")))


def is_unknown_command(reply: Reply) -> bool:
    """The firmware does not know the command (Marlin: `echo:Unknown command: "M42 P4 S255"`, a
    firmware built without it)."""
    return reply.kind == "error" and "unknown command" in reply.text.lower()
