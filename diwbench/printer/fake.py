"""A stand-in printer on the serial protocol (`--port fake://`): a Marlin-like firmware in memory.

It checks each line's number and checksum as Marlin does (asking again with `Resend:` for a
damaged or out-of-order line), keeps the position and the dispenser's state, and records every
executed move, so that the driver, a print session and their logs are tested without a printer.
Faults can be injected: a line damaged on the wire (`corrupt_lines`), a firmware that stops
answering (`silent_after`), or one that halts (`halt_after`).
"""

from __future__ import annotations

import collections
import re
from dataclasses import dataclass

from diwbench.printer.gcode import parse_numbered


@dataclass(frozen=True)
class FakeMove:
    """An executed G1: the end point (mm, printer frame), feed (mm/s) and whether ink flowed."""

    x: float
    y: float
    z: float
    feed_mm_s: float
    dispensing: bool


class FakeMarlin:
    """The transport the driver writes to and reads from (pyserial's write/readline/close)."""

    def __init__(self, *, dispense_on: str = "M42 P4 S255", dispense_off: str = "M42 P4 S0",
                 corrupt_lines: tuple[int, ...] = (), silent_after: int | None = None,
                 halt_after: int | None = None):
        self.dispense_on, self.dispense_off = dispense_on, dispense_off
        self.corrupt_lines = set(corrupt_lines)  # N of lines damaged once on their first arrival
        self.silent_after = silent_after  # after this many executed commands, answer nothing
        self.halt_after = halt_after  # after this many executed commands, halt with an error
        self.position = [0.0, 0.0, 0.0]
        self.feed_mm_s = 10.0
        self.dispensing = False
        self.moves: list[FakeMove] = []
        self.commands: list[str] = []  # executed commands, in order
        self.resends = 0
        self.last_line = 0
        self.is_open = True
        self._out: collections.deque[bytes] = collections.deque([b"start\n"])
        self._buf = b""

    # ---- the transport -------------------------------------------------------------------------
    def write(self, data: bytes) -> int:
        if not self.is_open:
            raise OSError("fake printer: the port is closed")
        self._buf += bytes(data)
        while b"\n" in self._buf:
            raw, self._buf = self._buf.split(b"\n", 1)
            self._receive(raw.decode("ascii", "replace"))
        return len(data)

    def readline(self) -> bytes:
        return self._out.popleft() if self._out else b""  # b"": a read timeout, as pyserial's

    def reset_input_buffer(self) -> None:
        self._out.clear()

    def close(self) -> None:
        self.is_open = False

    # ---- the firmware --------------------------------------------------------------------------
    def _say(self, *lines: str) -> None:
        self._out.extend(f"{t}\n".encode() for t in lines)

    def _receive(self, line: str) -> None:
        if self.silent_after is not None and len(self.commands) >= self.silent_after:
            return
        m = re.match(r"N(\d+) ", line)
        if m and int(m.group(1)) in self.corrupt_lines:
            self.corrupt_lines.discard(int(m.group(1)))
            line = line.replace("G1", "G7", 1) if "G1" in line else line + "0"  # a flipped bit on the wire
        try:
            n, command = parse_numbered(line)
        except ValueError:
            self.resends += 1
            self._say(f"Error:checksum mismatch, Last Line: {self.last_line}", f"Resend: {self.last_line + 1}", "ok")
            return
        if command.startswith("M110"):
            self.last_line = n
            self._say("ok")
            return
        if n != self.last_line + 1:
            self.resends += 1
            self._say(f"Error:Line Number is not Last Line Number+1, Last Line: {self.last_line}",
                      f"Resend: {self.last_line + 1}", "ok")
            return
        self.last_line = n
        if self.halt_after is not None and len(self.commands) >= self.halt_after:
            self._say("Error:Printer halted. kill() called!")
            return
        self._execute(command)

    def _execute(self, command: str) -> None:
        self.commands.append(command)
        word = command.split()[0]
        if word in ("G0", "G1"):
            for axis, value in re.findall(r"([XYZF])(-?[\d.]+)", command):
                if axis == "F":
                    self.feed_mm_s = float(value) / 60.0
                else:
                    self.position["XYZ".index(axis)] = float(value)
            self.moves.append(FakeMove(*self.position, self.feed_mm_s, self.dispensing))
        elif word == "G28":
            self.position = [0.0, 0.0, 0.0]
        elif word == "M114":
            x, y, z = self.position
            self._say(f"X:{x:.2f} Y:{y:.2f} Z:{z:.2f} E:0.00 Count X:0 Y:0 Z:0")
        elif command == self.dispense_on:
            self.dispensing = True
        elif command == self.dispense_off:
            self.dispensing = False
        self._say("ok")
