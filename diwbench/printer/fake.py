"""A stand-in printer on the serial protocol (`--port fake://`): a Marlin-like firmware in memory.

It behaves as Marlin 2 does where the driver and a print session depend on it:

- **Lines.** A numbered line (`N<n> ...*<checksum>`) is checked: a damaged one, one out of
  order, one with a number but no checksum or the other way round gets `Error:...`,
  `Resend: <last + 1>` and `ok`. An unnumbered line is taken as it is, as Marlin takes one.
- **Motion.** `G0`/`G1` go into a planner queue of `planner_moves` blocks and are answered `ok`
  at once; a block is *executed* (recorded in `moves`, with the dispenser's state at that time)
  when the queue overflows, when `M400`, `G4` or `G28` waits for the queue, or when the port
  closes. `G90`/`G91` switch absolute and relative moves.
- **The dispenser.** `M42` acts at once, ahead of the moves still queued, as Marlin's does (it
  does not wait for motion); `M106`/`M107` (fan outputs) are planned with the moves, as Marlin
  plans them. So a dispenser on `M42` switched without `M400` starts ink during the queued
  travel and stops it short of the run's end, as it would on the machine.
- **Replies.** `M114` reports the position; an unknown command gets
  `echo:Unknown command: "..."` and `ok`; `M112` halts at once.
- **A halt** (`M112`, or the `halt_after` fault) says `Error:Printer halted. kill() called!`,
  drops the queued moves, switches the dispenser off (the board's kill() cuts the output the
  dispenser hangs on) and answers nothing more.

Faults and variants, as keywords or as the options of a `fake://` URL
(`fake://?halt_after=5&corrupt_lines=2,7`; an unknown option is an error):

| option | meaning |
| --- | --- |
| `dispense_on=M106+S255`, `dispense_off=M107` | the commands that switch its dispenser (default `M42 P4 S255` / `M42 P4 S0`) |
| `corrupt_lines=2,7` | these line numbers arrive damaged, once each |
| `drop_lines=4` | these line numbers are lost on the wire, once each (no reply at all) |
| `silent_after=N` | after N executed commands, answer nothing |
| `halt_after=N` | after N executed commands, halt (kill) |
| `unknown=M42,M400` | commands this firmware was built without |
| `boot_s=2` | the board resets when the port opens: for boot_s it hears nothing (a bootloader), then greets `start` |
| `split_replies=1` | every reply reaches the host in two pieces, as a USB adapter may split them |
| `planner_moves=16` | the planner queue's length (blocks) |
"""

from __future__ import annotations

import collections
import re
import time
import urllib.parse
from dataclasses import dataclass

from diwbench.printer import gcode


@dataclass(frozen=True)
class FakeMove:
    """An executed G0/G1: the end point (mm, printer frame), feed (mm/s) and whether ink flowed."""

    x: float
    y: float
    z: float
    feed_mm_s: float
    dispensing: bool


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(",") if v.strip())


def _words(text: str) -> tuple[str, ...]:
    return tuple(v.strip().upper() for v in text.split(",") if v.strip())


def _flag(text: str) -> bool:
    if text.lower() not in ("1", "0", "true", "false", "yes", "no"):
        raise ValueError(f"expected 1 or 0, got {text!r}")
    return text.lower() in ("1", "true", "yes")


# option -> how its URL value is read
_URL_OPTIONS = {"dispense_on": str, "dispense_off": str, "corrupt_lines": _ints, "drop_lines": _ints, "silent_after": int, "halt_after": int,
                "unknown": _words, "boot_s": float, "split_replies": _flag, "planner_moves": int}

# Marlin plans its fan outputs with the moves; every other output switches at once
_PLANNED_WORDS = ("M106", "M107")


class FakeMarlin:
    """The transport the driver writes to and reads from (pyserial's write/readline/close)."""

    def __init__(self, *, dispense_on: str = "M42 P4 S255", dispense_off: str = "M42 P4 S0",
                 corrupt_lines: tuple[int, ...] = (), drop_lines: tuple[int, ...] = (),
                 silent_after: int | None = None, halt_after: int | None = None, unknown: tuple[str, ...] = (),
                 boot_s: float = 0.0, split_replies: bool = False, planner_moves: int = 16, clock=time.monotonic):
        if int(planner_moves) < 1:
            raise ValueError(f"planner_moves must be >= 1, got {planner_moves}")
        if float(boot_s) < 0:
            raise ValueError(f"boot_s must be >= 0, got {boot_s}")
        self.dispense_on, self.dispense_off = dispense_on, dispense_off
        self.corrupt_lines = set(corrupt_lines)  # N of lines damaged once on their first arrival
        self.drop_lines = set(drop_lines)  # N of lines lost once on their first arrival
        self.silent_after = silent_after  # after this many executed commands, answer nothing
        self.halt_after = halt_after  # after this many executed commands, halt with an error
        self.unknown = {w.upper() for w in unknown}
        self.split_replies = bool(split_replies)
        self.planner_moves = int(planner_moves)
        self._clock = clock
        self._boot_until = clock() + float(boot_s) if boot_s else None
        self.position = [0.0, 0.0, 0.0]
        self.relative = False
        self.feed_mm_s = 10.0
        self.dispensing = False
        self.halted = False
        self.moves: list[FakeMove] = []  # executed moves, in order
        self.planner: collections.deque = collections.deque()  # queued: ("move", FakeMove args) or ("dispense", bool)
        self.commands: list[str] = []  # executed commands, in order (M110 left out)
        self.received: list[str] = []  # every line as it arrived, damaged or not
        self.resends = 0
        self.last_line = 0
        self.is_open = True
        self._out: collections.deque[bytes] = collections.deque()
        self._buf = b""

    @classmethod
    def from_url(cls, url: str) -> "FakeMarlin":
        """A stand-in configured by the options of a `fake://?option=value&...` URL (see the
        module's table). ValueError naming the option if one is unknown or its value is bad."""
        parts = urllib.parse.urlsplit(url)
        if parts.scheme != "fake" or parts.netloc or parts.path not in ("", "/"):
            raise ValueError(f"a stand-in printer's URL is fake://[?option=value&...], got {url!r}")
        kwargs = {}
        for key, value in urllib.parse.parse_qsl(parts.query, keep_blank_values=True, strict_parsing=False):
            if key not in _URL_OPTIONS:
                raise ValueError(f"fake:// option {key!r} is unknown; known: {sorted(_URL_OPTIONS)}")
            try:
                kwargs[key] = _URL_OPTIONS[key](value)
            except ValueError as err:
                raise ValueError(f"fake:// option {key}={value!r}: {err}") from None
        if parts.query and not kwargs:
            raise ValueError(f"fake:// options must be option=value pairs, got {parts.query!r}")
        return cls(**kwargs)

    # ---- the transport -------------------------------------------------------------------------
    def write(self, data: bytes) -> int:
        if not self.is_open:
            raise OSError("fake printer: the port is closed")
        self._booting()
        if self._boot_until is not None:
            return len(data)  # the bootloader hears nothing of it
        self._buf += bytes(data)
        while b"\n" in self._buf:
            raw, self._buf = self._buf.split(b"\n", 1)
            self._receive(raw.decode("ascii", "replace").strip())
        return len(data)

    def readline(self) -> bytes:
        if not self.is_open:
            raise OSError("fake printer: the port is closed")
        self._booting()
        return self._out.popleft() if self._out else b""  # b"": a read timeout, as pyserial's

    def reset_input_buffer(self) -> None:
        self._out.clear()

    def close(self) -> None:
        """The port closes; the printer finishes the moves it has queued."""
        if not self.halted:
            self._run_planner()
        self.is_open = False

    # ---- the firmware --------------------------------------------------------------------------
    def _booting(self) -> None:
        if self._boot_until is not None and self._clock() >= self._boot_until:
            self._boot_until = None
            self._say("start", "echo:Marlin (diwbench stand-in)", "echo: Last Updated: stand-in")

    def _say(self, *lines: str) -> None:
        for t in lines:
            data = f"{t}\n".encode()
            if self.split_replies and len(data) > 1:
                cut = max(1, len(data) // 2)
                self._out.extend((data[:cut], data[cut:]))
            else:
                self._out.append(data)

    def _line_error(self, message: str) -> None:
        self.resends += 1
        self._say(f"Error:{message}, Last Line: {self.last_line}", f"Resend: {self.last_line + 1}", "ok")

    def _receive(self, line: str) -> None:
        if self.halted or not line:
            return
        self.received.append(line)
        if "M112" in line.split("*")[0].split(";")[0]:  # the emergency parser: at once, numbered or not
            self._halt()
            return
        if self.silent_after is not None and len(self.commands) >= self.silent_after:
            return
        m = re.match(r"N(\d+) ", line)
        if m and int(m.group(1)) in self.drop_lines:
            self.drop_lines.discard(int(m.group(1)))
            return
        if m and int(m.group(1)) in self.corrupt_lines:
            self.corrupt_lines.discard(int(m.group(1)))
            line = line.replace("G1", "G7", 1) if "G1" in line else line + "0"  # a flipped bit on the wire
        if line.startswith("N"):
            if "*" not in line:
                self._line_error("No Checksum with line number")
                return
            try:
                n, command = gcode.parse_numbered(line)
            except ValueError:
                self._line_error("checksum mismatch")
                return
            if command.split()[0].upper() == "M110":
                self.last_line = n
                self._say("ok")
                return
            if n != self.last_line + 1:
                self._line_error("Line Number is not Last Line Number+1")
                return
            self.last_line = n
        else:
            if "*" in line:
                self._line_error("No Line Number with checksum")
                return
            command = line
        if self.halt_after is not None and len(self.commands) >= self.halt_after:
            self._halt()
            return
        self._execute(command)

    def _halt(self) -> None:
        self._say("Error:Printer halted. kill() called!")
        self.halted = True
        self.planner.clear()  # motion stops where it is
        self.dispensing = False

    def _run_planner(self, keep: int = 0) -> None:
        """Execute queued blocks until at most `keep` moves remain queued."""
        while sum(1 for kind, _ in self.planner if kind == "move") > keep:
            kind, value = self.planner.popleft()
            if kind == "dispense":
                self.dispensing = value
            else:
                move = FakeMove(*value, self.dispensing)
                self.moves.append(move)
                following = self.planner[0] if self.planner else None
                self._executed(move, FakeMove(*following[1], self.dispensing) if following and following[0] == "move"
                               else None)
        if keep == 0:
            while self.planner:  # switches planned after the last move
                _, value = self.planner.popleft()
                self.dispensing = value

    def _executed(self, move: FakeMove, following: FakeMove | None) -> None:
        """A queued move has just been executed; `following`: the move queued right after it,
        if one is (None: the planner runs dry, or a dispenser switch comes first, so the nozzle
        stops at the move's end). Nothing here: a plant (`diwbench.printer.simulated`) acts on it."""

    def _execute(self, command: str) -> None:
        command = command.split(";")[0].strip()
        word = command.split()[0].upper()
        if word in self.unknown:
            self.commands.append(command)
            self._say(f'echo:Unknown command: "{command}"', "ok")
            return
        self.commands.append(command)
        if word in ("G0", "G1"):
            for axis, value in re.findall(r"([XYZF])([-+]?[\d.]+)", command.upper()):
                v = float(value)
                if axis == "F":
                    self.feed_mm_s = v / 60.0
                else:
                    i = "XYZ".index(axis)
                    self.position[i] = self.position[i] + v if self.relative else v
            self.planner.append(("move", (*self.position, self.feed_mm_s)))
            self._run_planner(keep=self.planner_moves)
        elif word in ("M400", "G4"):
            self._run_planner()
        elif word == "G28":
            self._run_planner()
            self.position = [0.0, 0.0, 0.0]
        elif word == "G90":
            self.relative = False
        elif word == "G91":
            self.relative = True
        elif word == "M114":
            x, y, z = self.position
            self._say(f"X:{x:.2f} Y:{y:.2f} Z:{z:.2f} E:0.00 Count X:0 Y:0 Z:0")
        elif command in (self.dispense_on, self.dispense_off):
            on = command == self.dispense_on
            if word in _PLANNED_WORDS:
                self.planner.append(("dispense", on))
            else:
                self.dispensing = on
        elif word == "G92":
            for axis, value in re.findall(r"([XYZ])([-+]?[\d.]+)", command.upper()):
                self.position["XYZ".index(axis)] = float(value)
        elif word in ("M42", "M106", "M107", "G21", "M82", "M83", "M105", "M999"):
            pass  # known, and nothing this stand-in models
        else:
            self._say(f'echo:Unknown command: "{command}"', "ok")
            return
        self._say("ok")
