"""diwbench.printer.driver on a faulty link: lines that arrive in pieces, resend requests for
several lines, for a line not yet sent and for M110, boards that reset when their port opens,
the replies other firmwares send (busy variants, unknown commands, `ok X:..`), a port that is
unplugged, a printer that goes silent (without spinning a core), machine limits, M112."""

from __future__ import annotations

import collections
import re
import time

import pytest

from diwbench.printer import PrinterDriver, PrinterError, PrinterTimeout, gcode
from diwbench.printer.fake import FakeMarlin


class ScriptedLink:
    """A transport whose firmware is a function: reply(line) -> the lines it answers with.
    `chunks` splits every reply into pieces of that many bytes; each readline returns one
    piece (or b""), and advances `now` by `step_s` (a clock for the driver)."""

    def __init__(self, reply, chunks: int | None = None, step_s: float = 0.0):
        self.reply, self.chunks, self.step_s = reply, chunks, step_s
        self.now = 0.0
        self.out: collections.deque[bytes] = collections.deque()
        self.written: list[str] = []

    def say(self, *lines: str) -> None:
        for t in lines:
            data = (t + "\n").encode()
            step = self.chunks or len(data)
            self.out.extend(data[i:i + step] for i in range(0, len(data), step))

    def write(self, data: bytes) -> int:
        for line in data.decode().splitlines():
            if line:
                self.written.append(line)
                self.say(*self.reply(line))
        return len(data)

    def readline(self) -> bytes:
        self.now += self.step_s
        return self.out.popleft() if self.out else b""

    def clock(self) -> float:
        return self.now

    def close(self) -> None:
        pass


def marlin(line: str) -> list[str]:
    """A well-behaved Marlin: ok to everything, a position for M114."""
    _, command = gcode.parse_numbered(line)
    if command == "M114":
        return ["X:1.00 Y:2.00 Z:3.00 E:0.00 Count X:0 Y:0 Z:0", "ok"]
    return ["ok"]


def commands(link: ScriptedLink) -> list[tuple[int, str]]:
    return [gcode.parse_numbered(t) for t in link.written if t.startswith("N")]


def connected(link: ScriptedLink, **kwargs) -> PrinterDriver:
    kwargs.setdefault("clock", link.clock)
    kwargs.setdefault("sleep", lambda s: None)
    driver = PrinterDriver(link, **kwargs)
    driver.reset_line_numbers()
    return driver


# lines in pieces ------------------------------------------------------------------------------

@pytest.mark.parametrize("chunk", [1, 2, 3])
def test_replies_in_pieces_are_joined_before_they_are_read(chunk):
    """A read that ends inside `ok` (a USB adapter's split packet, a read timeout mid-line) must
    not lose the ok: the pieces wait for the rest of their line."""
    link = ScriptedLink(marlin, chunks=chunk)
    driver = connected(link, reply_timeout_s=5.0)
    driver.send("G28")
    assert driver.position() == (1.0, 2.0, 3.0)
    assert [c for _, c in commands(link)] == ["M110 N0", "G28", "M114"]


def test_the_stand_in_splitting_its_replies_still_prints():
    fake = FakeMarlin(split_replies=True)
    driver = PrinterDriver(fake)
    driver.reset_line_numbers()
    driver.move_to((4.0, 5.0, 0.3), 1.0)
    assert driver.position() == (4.0, 5.0, 0.3)


# resend requests --------------------------------------------------------------------------------

def test_a_resend_request_for_several_lines_sends_each_again_and_keeps_the_oks_in_step():
    """The firmware asks, while line 3 is waited for, for line 2 again: 2 and 3 go out again,
    one per ok, and the next command's reply (a position) is its own, not a stale one."""
    asked = []

    def firmware(line):
        n, command = gcode.parse_numbered(line)
        if n == 3 and not asked:
            asked.append(n)
            return ["Error:Line Number is not Last Line Number+1, Last Line: 1", "Resend: 2", "ok"]
        return marlin(line)

    link = ScriptedLink(firmware)
    driver = connected(link)
    for x in (1, 2, 3):
        driver.move_to((x, 0, 0.2), 1.0)
    assert driver.position() == (1.0, 2.0, 3.0)
    assert [n for n, _ in commands(link)] == [0, 1, 2, 3, 2, 3, 4]
    assert driver.resends == 1


def test_a_resend_request_for_the_line_after_the_last_sent_means_the_firmware_has_it():
    """`Resend: n+1` while line n is waited for: the firmware holds n (it got it twice, say);
    nothing is sent again and nothing waits for an ok that will not come."""
    asked = []

    def firmware(line):
        n, _ = gcode.parse_numbered(line)
        if n == 2 and not asked:
            asked.append(n)
            return ["Error:Line Number is not Last Line Number+1, Last Line: 2", "Resend: 3", "ok"]
        return marlin(line)

    link = ScriptedLink(firmware, step_s=0.1)
    driver = connected(link, reply_timeout_s=2.0)
    driver.send("G28")
    driver.send("G90")  # line 2: answered with Resend: 3
    driver.send("M400")  # line 3, sent once
    assert [n for n, _ in commands(link)] == [0, 1, 2, 3]


def test_a_resend_request_for_a_line_never_sent_is_an_error_that_says_so():
    link = ScriptedLink(lambda line: ["Resend: 9", "ok"] if "G28" in line else marlin(line))
    driver = connected(link)
    with pytest.raises(PrinterError, match="asked for line 9 .*never sent: the line numbering is out of step"):
        driver.send("G28")


def test_a_resend_request_for_a_line_the_driver_no_longer_holds_is_an_error():
    link = ScriptedLink(marlin)
    driver = connected(link)
    for _ in range(300):
        driver.send("M105")
    link.reply = lambda line: ["Resend: 5", "ok"]
    with pytest.raises(PrinterError, match="asked for line 5, which the driver no longer holds"):
        driver.send("G28")


def test_a_damaged_first_m110_is_sent_again():
    """The M110 N0 that starts the numbering arrives damaged: the firmware asks for a line the
    driver has not numbered yet; the M110 itself goes out again."""
    fake = FakeMarlin(corrupt_lines=(0,))
    fake.last_line = 41  # where an earlier host left its numbering: without the M110, line 1 is refused
    driver = PrinterDriver(fake)
    driver.connect(boot_wait_s=0.0)
    driver.send("G28")
    assert fake.resends == 1 and driver.resends == 1 and fake.commands == ["G28"] and fake.last_line == 1


def test_a_line_error_without_a_resend_request_sends_the_line_again():
    """Some firmwares answer a line with a bad number with an error and nothing else; the line
    goes out again after the grace time instead of timing out."""
    seen = collections.Counter()

    def firmware(line):
        n, _ = gcode.parse_numbered(line)
        seen[n] += 1
        if n == 2 and seen[n] == 1:
            return ["Error: No Line Number with checksum, Last Line: 1"]
        return marlin(line)

    link = ScriptedLink(firmware, step_s=0.05)
    driver = connected(link, reply_timeout_s=3.0, error_grace_s=0.5)
    driver.send("G28")
    driver.send("G90")
    assert seen[2] == 2 and driver.resends == 1


# connecting to a board that resets when its port opens ----------------------------------------

def test_a_board_that_resets_on_opening_gets_m110_again_once_it_has_booted():
    fake = FakeMarlin(boot_s=0.4)  # drops what it hears for 0.4 s, then greets `start`
    driver = PrinterDriver(fake, reply_timeout_s=2.0)
    t0 = time.monotonic()
    driver.connect(boot_wait_s=3.0)
    assert time.monotonic() - t0 >= 0.4
    driver.send("G28")
    assert fake.commands == ["G28"] and fake.last_line == 1


def test_a_board_that_boots_in_silence_gets_m110_again_after_boot_wait():
    heard = []

    def firmware(line):
        heard.append(line)
        return [] if len(heard) == 1 else marlin(line)  # the first M110 is lost, no `start` comes

    link = ScriptedLink(firmware, step_s=0.05)
    driver = PrinterDriver(link, reply_timeout_s=1.0, clock=link.clock, sleep=lambda s: None)
    driver.connect(boot_wait_s=0.5)
    driver.send("G28")
    assert [c for _, c in commands(link)] == ["M110 N0", "M110 N0", "G28"]


def test_a_board_that_never_answers_times_out_with_a_hint():
    link = ScriptedLink(lambda line: [], step_s=0.1)
    driver = PrinterDriver(link, reply_timeout_s=1.0, clock=link.clock, sleep=lambda s: None)
    with pytest.raises(PrinterTimeout, match="'M110 N0'.*longer boot_wait_s"):
        driver.connect(boot_wait_s=0.5)


# replies -------------------------------------------------------------------------------------

@pytest.mark.parametrize("busy", ["echo:busy: processing", "busy: processing", "busy:processing",
                                  "echo:busy: paused for user"])
def test_every_busy_variant_keeps_the_driver_waiting(busy):
    count = [0]

    def firmware(line):
        if "G28" in line:
            return [busy] * 12 + ["ok"]  # 12 reads of 0.1 s: longer than the timeout, but alive
        return marlin(line)

    link = ScriptedLink(firmware, step_s=0.1)
    driver = connected(link, reply_timeout_s=0.5)
    driver.send("G28")
    count[0] += 1
    link.reply = lambda line: []
    with pytest.raises(PrinterTimeout):  # and without busy it does time out
        driver.send("G28")


def test_an_unknown_command_is_an_error_and_its_ok_is_not_left_for_the_next_command():
    """A firmware built without M42 answers `echo:Unknown command` and ok: a printer that would
    never dispense. The command fails, naming it; the next command reads its own reply."""
    fake = FakeMarlin(unknown=("M42",))
    driver = PrinterDriver(fake)
    driver.reset_line_numbers()
    with pytest.raises(PrinterError, match=r"does not know 'M42 P4 S255' \(line 1\): echo:Unknown command"):
        driver.send("M42 P4 S255")
    driver.move_to((7.0, 0.0, 0.5), 1.0)
    assert driver.position() == (7.0, 0.0, 0.5)


def test_a_firmware_error_fails_the_command_after_its_ok():
    link = ScriptedLink(lambda line: ["!! Move out of range: 300.000 0.000 0.300", "ok"] if "G1" in line
                        else marlin(line))
    driver = connected(link)
    with pytest.raises(PrinterError, match="failed 'G1 .*Move out of range"):
        driver.move_to((300, 0, 0.3), 1.0)
    assert driver.position() == (1.0, 2.0, 3.0)  # the G1's ok was read, not taken for M114's


def test_a_position_on_the_ok_line_is_read():
    link = ScriptedLink(lambda line: ["ok X:10.0 Y:20.0 Z:0.3 E:0 Count: A:1000 B:2000 C:30"] if "M114" in line
                        else marlin(line))
    assert connected(link).position() == (10.0, 20.0, 0.3)


def test_a_halt_marks_the_driver_halted():
    link = ScriptedLink(lambda line: ["Error:Thermal Runaway, system stopped! Heater_ID: bed",
                                      "Error:Printer halted. kill() called!"] if "G28" in line else marlin(line))
    driver = connected(link)
    with pytest.raises(PrinterError, match="halted while running 'G28'"):
        driver.send("G28")
    assert driver.halted


# faults of the port --------------------------------------------------------------------------

class Unplugged(ScriptedLink):
    def readline(self):
        import serial

        raise serial.SerialException("device reports readiness to read but returned no data "
                                     "(device disconnected or multiple access on port?)")


def test_an_unplugged_port_is_a_printer_error_not_a_serial_traceback():
    link = Unplugged(marlin)
    driver = PrinterDriver(link, port="/dev/ttyUSB0")
    with pytest.raises(PrinterError, match=r"port on /dev/ttyUSB0 failed .*\(unplugged\?\)"):
        driver.send("G28")
    assert driver.lost
    with pytest.raises(PrinterError, match="was lost"):
        driver.send("G28")


def test_a_silent_printer_is_waited_for_without_spinning_a_core():
    """The stand-in's reads return at once (no read timeout): the driver must wait between them,
    not poll at full speed until its timeout."""
    driver = PrinterDriver(FakeMarlin(silent_after=1), reply_timeout_s=0.6)
    driver.reset_line_numbers()
    driver.send("G90")
    wall, cpu = time.monotonic(), time.process_time()
    with pytest.raises(PrinterTimeout, match=r"within 0.6 s to 'G28' \(line 2\)"):
        driver.send("G28")
    wall, cpu = time.monotonic() - wall, time.process_time() - cpu
    assert wall >= 0.6 and cpu < 0.3 * wall, (wall, cpu)


# limits and the emergency stop -----------------------------------------------------------------

def test_a_move_outside_the_machine_is_refused_before_it_is_sent():
    link = ScriptedLink(marlin)
    driver = connected(link, limits_mm=((0, 0, 0), (200, 200, 100)))
    driver.move_to((200.0, 0.0, 0.0), 1.0)
    sent = len(link.written)
    for bad, axis in (((504.7, 10, 1), "X"), ((10, 10, -4.7), "Z"), ((10, -0.01, 1), "Y")):
        with pytest.raises(PrinterError, match=rf"refusing G1 {axis}.*outside the machine's {axis} travel"):
            driver.move_to(bad, 1.0)
    assert len(link.written) == sent


def test_emergency_stop_sends_m112_and_the_stand_in_halts_with_its_dispenser_off():
    fake = FakeMarlin()
    driver = PrinterDriver(fake)
    driver.reset_line_numbers()
    driver.send("M42 P4 S255")
    assert fake.dispensing
    assert driver.emergency_stop()
    assert fake.halted and not fake.dispensing and "M112" in fake.received
    assert re.search("halted", fake.readline().decode())
    with pytest.raises(PrinterError, match="halted"):
        driver.send("G28")
