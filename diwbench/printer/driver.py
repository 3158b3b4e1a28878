"""The serial driver: send G-code to a printer line by line and wait for each `ok`.

    with PrinterDriver.open("/dev/ttyUSB0", 115200) as printer:   # or "fake://" (diwbench.printer.fake)
        printer.send("G28")
        printer.move_to((60.0, 60.0, 0.25), feed_mm_s=1.2)
        printer.position()      # (x, y, z) mm, from M114

Lines go out numbered and checksummed (`diwbench.printer.gcode`); a line the firmware asks for
again (`Resend:`) is sent again from the driver's history, up to `max_resends` times. A reply
that does not come within `reply_timeout_s` (the firmware's `busy` keeps it waiting) raises
`PrinterTimeout`, a halt raises `PrinterError`; both name the command. The firmware answers `ok`
once a move is queued, not done, so moves stream without stops; `wait_for_moves` (M400) waits.

We write this ourselves because the Python G-code senders on PyPI (printrun's printcore, for
one) run their own threads and callbacks around a print *file*; a controller that decides each
0.315 mm move at 8 Hz needs one blocking call per move.
"""

from __future__ import annotations

import time
from typing import Callable

from diwbench.printer import gcode
from diwbench.printer.gcode import Reply


class PrinterError(RuntimeError):
    """The printer refused or failed a command; the message names the command and the reply."""


class PrinterTimeout(PrinterError):
    """No reply within the timeout."""


class PrinterDriver:
    """G-code over a transport with pyserial's write(bytes) / readline() -> bytes (b"" when
    nothing came within the port's read timeout) / close()."""

    def __init__(self, transport, *, reply_timeout_s: float = 10.0, max_resends: int = 5,
                 clock: Callable[[], float] = time.monotonic, on_line: Callable[[str, str], None] | None = None):
        if reply_timeout_s <= 0:
            raise ValueError(f"reply_timeout_s must be > 0, got {reply_timeout_s}")
        self.transport = transport
        self.reply_timeout_s = float(reply_timeout_s)
        self.max_resends = int(max_resends)
        self._clock = clock
        self._on_line = on_line  # on_line(direction ">" or "<", text): a transcript, if wanted
        self._line = 0
        self._history: dict[int, str] = {}
        self.resends = 0

    @classmethod
    def open(cls, port: str, baud: int = 115200, **kwargs) -> "PrinterDriver":
        """The printer on `port` (a device such as /dev/ttyUSB0, any pyserial URL, or "fake://"
        for `diwbench.printer.fake.FakeMarlin`); resets the line numbering (M110)."""
        if port.startswith("fake://"):
            from diwbench.printer.fake import FakeMarlin

            transport = FakeMarlin()
        else:
            import serial

            try:
                transport = serial.serial_for_url(port, baudrate=baud, timeout=0.1)
            except (serial.SerialException, ValueError) as err:
                raise PrinterError(f"cannot open the printer's port {port!r}: {err}") from None
        driver = cls(transport, **kwargs)
        driver.reset_line_numbers()
        return driver

    # ---- the protocol --------------------------------------------------------------------------
    def reset_line_numbers(self) -> None:
        """M110 N0: the firmware and the driver count lines from 1 again. A board that resets
        when its port opens greets with `start` first; that is expected here."""
        self._write(gcode.numbered(0, "M110 N0"))
        self._line = 0
        self._history.clear()
        self._await_ok("M110 N0", 0, starting=True)

    def send(self, command: str) -> list[Reply]:
        """Send one command and wait until it is acknowledged; returns the replies before the
        `ok` that carry information (a position, echo lines)."""
        self._line += 1
        n = self._line
        self._history[n] = command
        self._history.pop(n - 64, None)  # the firmware asks only for recent lines
        self._write(gcode.numbered(n, command))
        return self._await_ok(command, n)

    def _write(self, line: str) -> None:
        if self._on_line:
            self._on_line(">", line)
        try:
            self.transport.write((line + "\n").encode("ascii"))
        except OSError as err:
            raise PrinterError(f"writing {line!r} to the printer failed: {err}") from None

    def _await_ok(self, command: str, n: int, starting: bool = False) -> list[Reply]:
        replies: list[Reply] = []
        deadline = self._clock() + self.reply_timeout_s
        resends = 0
        while True:
            raw = self.transport.readline()
            if not raw:
                if self._clock() > deadline:
                    raise PrinterTimeout(f"no reply from the printer within {self.reply_timeout_s:g} s to "
                                         f"{command!r} (line {n})")
                continue
            text = raw.decode("ascii", "replace").strip()
            if not text:
                continue
            if self._on_line:
                self._on_line("<", text)
            reply = gcode.parse_reply(text)
            if reply.kind == "ok":
                return replies
            if reply.kind == "busy":
                deadline = self._clock() + self.reply_timeout_s
            elif reply.kind == "resend":
                resends += 1
                self.resends += 1
                if resends > self.max_resends:
                    raise PrinterError(f"the printer asked for {command!r} (line {n}) again {resends} times; "
                                       f"the serial link is failing")
                # the `ok` after a resend request belongs to the damaged line: read past it, then resend
                self._skip_one_ok(command, n)
                for k in range(reply.line, n + 1):
                    if k not in self._history:
                        raise PrinterError(f"the printer asked for line {k}, which the driver no longer holds")
                    self._write(gcode.numbered(k, self._history[k]))
                deadline = self._clock() + self.reply_timeout_s
            elif reply.kind == "error":
                if not gcode.is_line_error(reply):
                    raise PrinterError(f"the printer failed {command!r} (line {n}): {reply.text}")
            elif reply.kind == "start" and not starting:
                raise PrinterError(f"the printer reset while running {command!r} (line {n}); the print is lost")
            else:
                replies.append(reply)

    def _skip_one_ok(self, command: str, n: int) -> None:
        deadline = self._clock() + self.reply_timeout_s
        while self._clock() <= deadline:
            raw = self.transport.readline()
            if raw and gcode.parse_reply(raw.decode("ascii", "replace")).kind == "ok":
                return
        raise PrinterTimeout(f"no ok after the printer's resend request for {command!r} (line {n})")

    # ---- commands ------------------------------------------------------------------------------
    def move_to(self, xyz_mm, feed_mm_s: float) -> None:
        """G1 to (x, y, z) mm, printer frame, at feed_mm_s."""
        self.send(gcode.move(*xyz_mm, feed_mm_s))

    def wait_for_moves(self) -> None:
        """M400: returns once every queued move is done."""
        self.send("M400")

    def position(self) -> tuple[float, float, float]:
        """The printer's position (mm), from M114."""
        for reply in self.send("M114"):
            if reply.kind == "position":
                return reply.position
        raise PrinterError("the printer's reply to M114 held no position")

    def close(self) -> None:
        self.transport.close()

    def __enter__(self) -> "PrinterDriver":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
