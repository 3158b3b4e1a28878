"""The serial driver: send G-code to a printer line by line and wait for each `ok`.

    with PrinterDriver.open("/dev/ttyUSB0", 115200) as printer:   # or "fake://" (diwbench.printer.fake)
        printer.send("G28")
        printer.move_to((60.0, 60.0, 0.25), feed_mm_s=1.2)
        printer.position()      # (x, y, z) mm, from M114

The protocol is Marlin's (`diwbench.printer.gcode`), handled as a real serial link needs it:

- **Lines in pieces.** A read can end inside a line (a USB adapter splits its packets, a read
  times out mid-line); the driver joins the pieces and acts only on whole lines.
- **Lines out numbered and checksummed.** A line the firmware asks for again (`Resend: k`) is
  sent again from the driver's history, with every line after it that it had sent, one per
  `ok`, up to `max_resends` requests per command. A request for the line after the last one
  sent means the firmware has that line already. A request for a line the driver no longer
  holds, or one it never numbered, is an error that says so.
- **Replies.** `busy` (in its variants) keeps the driver waiting; a firmware error fails the
  command (its `ok` is read first, so it cannot be taken for the next command's); an unknown
  command is an error, not a silent no-op; `ok X:.. Y:.. Z:..` carries a position.
- **Connecting.** Many boards reset when their port opens and spend a second or two in a
  bootloader that drops what it hears; `connect` re-sends M110 once the board greets (`start`),
  or once `boot_wait_s` has passed without a word.
- **Faults.** No reply within `reply_timeout_s` raises `PrinterTimeout`; a halt `PrinterError`
  (and `halted` is set); a port that fails (unplugged) `PrinterError` (and `lost` is set). Each
  names the command. A silent port is waited on with the port's own read timeout, never a busy
  loop.
- **Making safe.** `resync` brings the link back into step after a fault (stale replies read
  and dropped, the numbering restarted, so no old line is ever sent again); `emergency_stop`
  sends M112.

The firmware answers `ok` once a move is queued, not done, so moves stream without stops;
`wait_for_moves` (M400) waits for them.

We write this ourselves because the Python G-code senders on PyPI (printrun's printcore, for
one) run their own threads and callbacks around a print *file*; a controller that decides each
0.315 mm move at 8 Hz needs one blocking call per move.
"""

from __future__ import annotations

import time
from typing import Callable

from diwbench.printer import gcode
from diwbench.printer.gcode import Reply

_POLL_S = 0.02  # the shortest wait between two empty reads (a transport without a read timeout)
_HISTORY = 256  # lines kept for resends (Marlin asks only for the last few)


class PrinterError(RuntimeError):
    """The printer refused or failed a command, or the link to it failed; the message names the
    command and the reply."""


class PrinterTimeout(PrinterError):
    """No reply within the timeout."""


class PrinterDriver:
    """G-code over a transport with pyserial's write(bytes) / readline() -> bytes (what came
    within the port's read timeout: a whole line, a piece of one, or b"") / close().

    reply_timeout_s: how long a command may go without any sign of life (`busy` restarts it);
    error_grace_s: how long to wait for the `ok` that follows a firmware's error before raising;
    limits_mm: ((xmin, ymin, zmin), (xmax, ymax, zmax)) of the machine: `move_to` refuses a point
    outside before sending it. on_line(direction ">" or "<", text) sees every line, for a
    transcript."""

    def __init__(self, transport, *, reply_timeout_s: float = 10.0, max_resends: int = 5,
                 error_grace_s: float = 1.0, limits_mm=None, port: str = "",
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 on_line: Callable[[str, str], None] | None = None):
        if not reply_timeout_s > 0:
            raise ValueError(f"reply_timeout_s must be > 0, got {reply_timeout_s}")
        if int(max_resends) < 0:
            raise ValueError(f"max_resends must be >= 0, got {max_resends}")
        self.transport = transport
        self.port = port
        self.reply_timeout_s = float(reply_timeout_s)
        self.error_grace_s = float(error_grace_s)
        self.max_resends = int(max_resends)
        self.limits_mm = None if limits_mm is None else (tuple(map(float, limits_mm[0])), tuple(map(float, limits_mm[1])))
        self._clock = clock
        self._sleep = sleep
        self._on_line = on_line
        self._line = 0
        self._history: dict[int, str] = {}
        self._buffer = b""
        self.resends = 0  # resend requests answered, over the driver's life
        self.halted = False  # the firmware said it halted (kill): it takes nothing until reset
        self.lost = False  # the port failed (unplugged): nothing reaches the printer any more
        self.emergency_stopped = False  # M112 was sent

    @classmethod
    def open(cls, port: str, baud: int = 115200, *, boot_wait_s: float = 3.0, **kwargs) -> "PrinterDriver":
        """The printer on `port` (a device such as /dev/ttyUSB0, any pyserial URL,
        "fake://[?options]" for `diwbench.printer.fake.FakeMarlin`, or "sim://?task=..." for the
        virtual printer, `diwbench.printer.simulated.SimulatedPrinter`), connected (`connect`).
        PrinterError naming the port if it cannot be opened or does not answer."""
        if port.startswith(("fake://", "sim://")):
            from diwbench.printer.fake import FakeMarlin
            from diwbench.printer.simulated import SimulatedPrinter

            try:
                transport = (FakeMarlin if port.startswith("fake://") else SimulatedPrinter).from_url(port)
            except ValueError as err:
                raise PrinterError(f"cannot open the printer's port {port!r}: {err}") from None
        else:
            import serial

            try:
                transport = serial.serial_for_url(port, baudrate=baud, timeout=0.1, write_timeout=5.0)
            except (serial.SerialException, OSError, ValueError) as err:
                raise PrinterError(f"cannot open the printer's port {port!r}: {err}") from None
        driver = cls(transport, port=port, **kwargs)
        try:
            driver.connect(boot_wait_s)
        except BaseException:
            driver.close()
            raise
        return driver

    # ---- connecting ----------------------------------------------------------------------------
    def connect(self, boot_wait_s: float = 3.0) -> None:
        """Start the line numbering (M110 N0) on a printer whose port has just opened. A board
        that resets on opening drops what it hears until it has booted: M110 is sent again once
        it greets (`start`), or once `boot_wait_s` has passed in silence."""
        self._restart_numbering(boot_wait_s=float(boot_wait_s))

    def reset_line_numbers(self) -> None:
        """M110 N0: the firmware and the driver count lines from 1 again; the driver forgets the
        lines it had sent (none of them is sent again)."""
        self._restart_numbering(boot_wait_s=None)

    def _restart_numbering(self, boot_wait_s: float | None) -> None:
        hello = gcode.numbered(0, "M110 N0")
        self._line = 0
        self._history.clear()
        self._write(hello)
        start = self._clock()
        deadline = start + self.reply_timeout_s + (boot_wait_s or 0.0)
        retry_at = start + boot_wait_s if boot_wait_s else None
        pending_resend = False
        resends = 0
        unanswered = 1  # M110s sent whose ok has not come: a late one is read past, not kept
        while True:
            wake = deadline if retry_at is None else min(deadline, retry_at)
            text = self._read_line(wake)
            if text is None:
                if retry_at is not None and self._clock() >= retry_at < deadline:
                    retry_at = None  # booted in silence (no `start`): say it once more
                    self._write(hello)
                    unanswered += 1
                    continue
                if self._clock() < deadline:
                    continue
                hint = ("" if boot_wait_s is None else
                        f"; a board that resets when its port opens may need a longer boot_wait_s (now {boot_wait_s:g} s)")
                raise PrinterTimeout(f"no reply from the printer{self._on_port()} within "
                                     f"{self.reply_timeout_s:g} s to 'M110 N0' (line 0){hint}")
            reply = gcode.parse_reply(text)
            if reply.kind == "ok":
                unanswered -= 1
                if pending_resend:  # the M110 arrived damaged: say it again
                    pending_resend = False
                    self._write(hello)
                    unanswered += 1
                    continue
                if unanswered > 0:
                    self._drain(0.3, 1.0)  # the M110 said twice got two oks: drop the late one
                return
            if reply.kind == "resend":
                resends += 1
                self.resends += 1
                if resends > self.max_resends:
                    raise PrinterError(f"the printer asked for 'M110 N0' (line 0) again {resends} times; "
                                       f"the serial link is failing")
                pending_resend = True
                deadline = self._clock() + self.reply_timeout_s
            elif reply.kind == "start":
                # the board has (re)booted: what it heard before is gone
                self._drain(0.3, 2.0)
                retry_at, pending_resend, unanswered = None, False, 1
                self._write(hello)
                deadline = self._clock() + self.reply_timeout_s
            elif reply.kind == "busy":
                deadline = self._clock() + self.reply_timeout_s
            elif reply.kind == "error" and gcode.is_halt(reply):
                self.halted = True
                raise PrinterError(f"the printer{self._on_port()} is halted ({reply.text}); reset it (M999 or "
                                   f"its reset button) and connect again")

    # ---- the protocol --------------------------------------------------------------------------
    def send(self, command: str) -> list[Reply]:
        """Send one command and wait until it is acknowledged; returns the replies that came
        with it, the `ok` last (a position, echo lines). PrinterError if the firmware fails it."""
        self._check_usable(command)
        self._line += 1
        n = self._line
        self._history[n] = command
        self._history.pop(n - _HISTORY, None)
        self._write(gcode.numbered(n, command))
        return self._await_ok(command, n)

    def _await_ok(self, command: str, n: int, *, want_position: bool = False) -> list[Reply]:
        replies: list[Reply] = []
        deadline = self._clock() + self.reply_timeout_s
        cursor = n  # the newest line written while replaying a resend
        pending: int | None = None  # the line a resend request asked for, sent on its ok
        resends = 0
        failure: str | None = None
        seen_position = False
        line_error_at: float | None = None  # a line error not yet followed by its resend request
        while True:
            wake = deadline if line_error_at is None else min(deadline, line_error_at + self.error_grace_s)
            text = self._read_line(wake)
            if text is None and line_error_at is not None and self._clock() < deadline:
                # a line error without a resend request (some firmwares send none for a line
                # without its number): send the line again; a copy it holds already is refused
                # by its number, so nothing runs twice
                line_error_at = None
                resends += 1
                self.resends += 1
                if resends > self.max_resends:
                    raise PrinterError(f"the printer refused {command!r} (line {n}) {resends} times; "
                                       f"the serial link is failing")
                self._write(gcode.numbered(cursor, self._history[cursor]))
                continue
            if text is None:
                if failure is not None:
                    raise PrinterError(failure)
                raise PrinterTimeout(f"no reply from the printer{self._on_port()} within {self.reply_timeout_s:g} s "
                                     f"to {command!r} (line {n})")
            reply = gcode.parse_reply(text)
            if reply.kind == "ok":
                if pending is not None:
                    k, pending = pending, None
                    if k <= n:
                        cursor = k
                        self._write(gcode.numbered(k, self._history[k]))
                        continue
                    cursor = n  # k == n + 1: the firmware holds every line up to n
                elif cursor < n:
                    cursor += 1
                    self._write(gcode.numbered(cursor, self._history[cursor]))
                    continue
                if failure is not None:
                    raise PrinterError(failure)
                if want_position and not seen_position and reply.position is None:
                    continue  # an ok from before the resync: not this command's
                replies.append(reply)
                return replies
            if reply.kind == "resend":
                resends += 1
                self.resends += 1
                if resends > self.max_resends:
                    raise PrinterError(f"the printer asked for {command!r} (line {n}) again {resends} times; "
                                       f"the serial link is failing")
                k = reply.line
                if k > n + 1:
                    raise PrinterError(f"the printer asked for line {k} while running {command!r} (line {n}), "
                                       f"a line the driver never sent: the line numbering is out of step")
                if k <= n and k not in self._history:
                    raise PrinterError(f"the printer asked for line {k}, which the driver no longer holds "
                                       f"(it was running {command!r}, line {n})")
                pending = k
                line_error_at = None
                deadline = self._clock() + self.reply_timeout_s
            elif reply.kind == "busy":
                deadline = self._clock() + self.reply_timeout_s
            elif reply.kind == "error":
                if gcode.is_line_error(reply):
                    line_error_at = self._clock()  # its resend request follows
                    continue
                if gcode.is_halt(reply):
                    self.halted = True
                    raise PrinterError(f"the printer halted while running {command!r} (line {n}): {reply.text}")
                if failure is None:
                    what = "does not know" if gcode.is_unknown_command(reply) else "failed"
                    failure = f"the printer {what} {command!r} (line {n}): {reply.text}"
                    deadline = self._clock() + self.error_grace_s  # for its ok, then raise
            elif reply.kind == "start":
                self.halted = True
                raise PrinterError(f"the printer reset while running {command!r} (line {n}); the print is lost")
            else:
                if reply.kind == "position":
                    seen_position = True
                replies.append(reply)

    # ---- reading and writing -------------------------------------------------------------------
    def _read_line(self, deadline: float) -> str | None:
        """The next whole, non-empty line from the firmware, or None if none is complete by
        `deadline` (the clock's time). Pieces of a line wait in the buffer for the rest."""
        while True:
            while b"\n" in self._buffer:
                raw, self._buffer = self._buffer.split(b"\n", 1)
                text = raw.decode("ascii", "replace").strip()
                if text:
                    if self._on_line:
                        self._on_line("<", text)
                    return text
            now = self._clock()
            if now >= deadline:
                return None
            try:
                chunk = self.transport.readline()
            except OSError as err:  # pyserial's SerialException is an OSError
                self.lost = True
                raise PrinterError(f"the printer's port{self._on_port()} failed while waiting for a reply "
                                   f"(unplugged?): {err}") from None
            if chunk:
                self._buffer += bytes(chunk)
            else:
                waited = self._clock() - now
                if waited < _POLL_S:  # a transport that does not block: wait, do not spin
                    self._sleep(_POLL_S - max(waited, 0.0))

    def _drain(self, quiet_s: float, max_s: float) -> list[str]:
        """Read and drop lines until none has come for `quiet_s` (at most `max_s` in all)."""
        dropped = []
        end = self._clock() + max_s
        while True:
            text = self._read_line(min(end, self._clock() + quiet_s))
            if text is None:
                return dropped
            dropped.append(text)

    def _write(self, line: str) -> None:
        if self._on_line:
            self._on_line(">", line)
        data = (line + "\n").encode("ascii")
        try:
            while data:
                n = self.transport.write(data)
                data = data[len(data) if n is None else int(n):]
        except OSError as err:  # SerialException, SerialTimeoutException and the OS's own
            self.lost = True
            raise PrinterError(f"writing {line!r} to the printer's port{self._on_port()} failed (unplugged?): "
                               f"{err}") from None

    def _check_usable(self, command: str) -> None:
        if self.lost:
            raise PrinterError(f"cannot send {command!r}: the printer's port{self._on_port()} was lost")
        if self.halted:
            raise PrinterError(f"cannot send {command!r}: the printer is halted (it takes nothing until reset)")

    def _on_port(self) -> str:
        return f" on {self.port}" if self.port else ""

    # ---- after a fault -------------------------------------------------------------------------
    def resync(self) -> tuple[float, float, float]:
        """Bring the link back into step after a fault: drop the replies still coming for
        earlier lines, restart the numbering (M110 N0, so no earlier line is ever sent again),
        and read the position (M114), past any stale `ok`. Returns the position (mm)."""
        self._check_usable("M110 N0")
        self._drain(0.3, 2.0)
        self.reset_line_numbers()
        return self._position(self._send_for_position())

    def _send_for_position(self) -> list[Reply]:
        self._check_usable("M114")
        self._line += 1
        self._history[self._line] = "M114"
        self._write(gcode.numbered(self._line, "M114"))
        return self._await_ok("M114", self._line, want_position=True)

    def emergency_stop(self) -> bool:
        """M112, unnumbered (Marlin's emergency parser acts on it at once, ahead of the queue);
        no reply is awaited (the firmware halts). True if it was written."""
        if self.lost:
            return False
        try:
            self._write("M112")
        except PrinterError:
            return False
        self.emergency_stopped = True
        self.halted = True
        return True

    # ---- commands ------------------------------------------------------------------------------
    def move_to(self, xyz_mm, feed_mm_s: float) -> None:
        """G1 to (x, y, z) mm, printer frame, at feed_mm_s. PrinterError, before anything is
        sent, for a point outside `limits_mm`."""
        xyz = tuple(float(v) for v in xyz_mm)
        if self.limits_mm is not None:
            lo, hi = self.limits_mm
            for axis, v, a, b in zip("XYZ", xyz, lo, hi):
                if not a - 1e-9 <= v <= b + 1e-9:
                    raise PrinterError(f"refusing G1 {axis}{v:.3f}: outside the machine's {axis} travel "
                                       f"[{a:g}, {b:g}] mm (the profile's machine_min_mm / machine_max_mm)")
        self.send(gcode.move(*xyz, feed_mm_s))

    def wait_for_moves(self) -> None:
        """M400: returns once every queued move is done."""
        self.send("M400")

    def position(self) -> tuple[float, float, float]:
        """The printer's position (mm), from M114."""
        return self._position(self.send("M114"))

    @staticmethod
    def _position(replies: list[Reply]) -> tuple[float, float, float]:
        for reply in replies:
            if reply.position is not None:
                return reply.position
        raise PrinterError("the printer's reply to M114 held no position")

    def close(self) -> None:
        try:
            self.transport.close()
        except OSError:
            pass  # a port that is gone already

    def __enter__(self) -> "PrinterDriver":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
