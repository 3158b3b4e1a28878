"""The stand-in firmware (diwbench.printer.fake) behaves as Marlin where a print depends on it:
its fault options come from its URL, it takes unnumbered lines, M42 switches at once (ahead of
the queued moves) while fan outputs are planned with them, a halt leaves its dispenser off."""

from __future__ import annotations

import pytest

from diwbench.printer import PrinterDriver, PrinterError, gcode
from diwbench.printer.fake import FakeMarlin


def lines(fake: FakeMarlin, *commands: str) -> list[str]:
    """Send `commands` numbered from 1 (after M110), return what the stand-in answered."""
    out = []
    for n, command in enumerate(("M110 N0",) + commands):
        fake.write((gcode.numbered(n, command) + "\n").encode())
    while (line := fake.readline()):
        out.append(line.decode().strip())
    return out


# options from the URL ------------------------------------------------------------------------

def test_fault_options_come_from_the_url():
    fake = FakeMarlin.from_url("fake://?halt_after=5&corrupt_lines=2,7&unknown=m42&boot_s=0.5&split_replies=1"
                               "&planner_moves=4&silent_after=9&drop_lines=3")
    assert (fake.halt_after, fake.corrupt_lines, fake.unknown, fake.split_replies, fake.planner_moves,
            fake.silent_after, fake.drop_lines) == (5, {2, 7}, {"M42"}, True, 4, 9, {3})
    assert FakeMarlin.from_url("fake://").halt_after is None


def test_halt_after_from_the_url_halts_the_print():
    driver = PrinterDriver.open("fake://?halt_after=2", boot_wait_s=0)
    driver.send("G21")
    driver.send("G90")
    with pytest.raises(PrinterError, match="halted while running 'G28'"):
        driver.send("G28")


@pytest.mark.parametrize("url, message", [
    ("fake://?halt_afterr=5", "option 'halt_afterr' is unknown; known: "),
    ("fake://?halt_after=soon", "halt_after='soon'"),
    ("fake://?split_replies=maybe", "split_replies='maybe': expected 1 or 0"),
    ("fake://?planner_moves=0", "planner_moves must be >= 1"),
    ("fake://printer", "fake://[?option=value"),
])
def test_a_bad_url_option_is_refused_naming_it(url, message):
    with pytest.raises(PrinterError) as err:
        PrinterDriver.open(url)
    assert message in str(err.value) and url in str(err.value)


# lines ----------------------------------------------------------------------------------------

def test_unnumbered_lines_are_taken_as_marlin_takes_them():
    fake = FakeMarlin()
    fake.write(b"G1 X5 Y6 Z0.3 F600\nM400\nM114\n")
    m = fake.moves[-1]
    assert (m.x, m.y, m.z) == (5.0, 6.0, 0.3)
    assert [fake.readline().decode().strip() for _ in range(4)][-2:] == [
        "X:5.00 Y:6.00 Z:0.30 E:0.00 Count X:0 Y:0 Z:0", "ok"]


def test_a_number_without_checksum_and_a_checksum_without_number_are_line_errors():
    fake = FakeMarlin()
    fake.write(b"N1 G28\nG28*18\n")
    out = [fake.readline().decode().strip() for _ in range(6)]
    assert out[0].startswith("Error:No Checksum with line number") and out[1] == "Resend: 1"
    assert out[3].startswith("Error:No Line Number with checksum") and fake.commands == []


def test_a_numbered_line_out_of_order_asks_for_the_expected_one():
    fake = FakeMarlin()
    fake.write(b"N0 M110 N0*125\n")
    fake.write((gcode.numbered(2, "G28") + "\n").encode())
    assert [fake.readline().decode().strip() for _ in range(4)][1:3] == [
        "Error:Line Number is not Last Line Number+1, Last Line: 0", "Resend: 1"]


def test_an_unknown_command_is_answered_as_marlin_does():
    out = lines(FakeMarlin(unknown=("M42",)), "M42 P4 S255", "G4 P1")
    assert out == ["ok", 'echo:Unknown command: "M42 P4 S255"', "ok", "ok"]


# the dispenser and the planner -----------------------------------------------------------------

def test_m42_switches_at_once_ahead_of_the_queued_moves():
    """Three moves queued, then M42 on: on Marlin the pin switches before the queued moves have
    run, so ink flows during them (a print session must wait for the moves, M400, first)."""
    fake = FakeMarlin()
    lines(fake, "G1 X1 Y0 Z0.3 F600", "G1 X2 Y0 Z0.3 F600", "G1 X3 Y0 Z0.3 F600", "M42 P4 S255", "M400")
    assert [m.dispensing for m in fake.moves] == [True, True, True]
    fake = FakeMarlin()
    lines(fake, "G1 X1 Y0 Z0.3 F600", "M400", "M42 P4 S255", "G1 X2 Y0 Z0.3 F600", "M400", "M42 P4 S0")
    assert [m.dispensing for m in fake.moves] == [False, True]


def test_a_fan_output_is_planned_with_the_moves():
    fake = FakeMarlin(dispense_on="M106 S255", dispense_off="M107")
    lines(fake, "G1 X1 Y0 Z0.3 F600", "M106 S255", "G1 X2 Y0 Z0.3 F600", "M107", "G1 X3 Y0 Z0.3 F600", "M400")
    assert [m.dispensing for m in fake.moves] == [False, True, False]


def test_a_full_planner_runs_its_oldest_move():
    fake = FakeMarlin(planner_moves=2)
    lines(fake, *(f"G1 X{i} Y0 Z0.3 F600" for i in range(1, 5)))
    assert [m.x for m in fake.moves] == [1.0, 2.0] and len(fake.planner) == 2
    fake.close()  # the port closes; the printer finishes its queue
    assert [m.x for m in fake.moves] == [1.0, 2.0, 3.0, 4.0]


def test_relative_moves_add_up():
    fake = FakeMarlin()
    lines(fake, "G1 X1 Y1 Z0.3 F600", "G91", "G1 Z1.000 F600", "G90", "M400")
    assert fake.position == pytest.approx([1.0, 1.0, 1.3])


def test_a_halt_drops_the_queue_switches_the_dispenser_off_and_answers_nothing_more():
    fake = FakeMarlin(halt_after=3)
    out = lines(fake, "M42 P4 S255", "G1 X1 Y0 Z0.3 F600", "G1 X2 Y0 Z0.3 F600", "G1 X3 Y0 Z0.3 F600", "M114")
    assert out[-1] == "Error:Printer halted. kill() called!" and out.count("ok") == 4
    assert fake.halted and not fake.dispensing and fake.moves == [] and fake.planner == type(fake.planner)()
