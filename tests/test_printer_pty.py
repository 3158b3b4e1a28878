"""The driver over a real serial device (a pseudo-terminal, through pyserial) against two
firmwares: our stand-in, and an independent one, OctoPrint's bundled virtual printer (an
optional test dependency: pip install -e '.[printer-test]', or DIWBENCH_OCTOPRINT_PYTHON naming
an interpreter that has OctoPrint; these tests skip, saying so, where neither is there)."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from diwbench.printer import PrinterDriver, PrinterError, PrinterProfile, PrinterTimeout
from diwbench.printer.fake import FakeMarlin

if sys.platform == "win32":  # pragma: no cover
    pytest.skip("pseudo-terminals are POSIX", allow_module_level=True)

from diwbench.printer.virtual_port import VirtualPort  # noqa: E402

HERE = Path(__file__).resolve().parent


# our stand-in behind a real device ------------------------------------------------------------

def test_a_stall_inside_an_ok_on_a_real_port_loses_nothing():
    """The port's read timeout (0.1 s) ends a read inside `ok` (the line stalls 0.15 s after its
    first byte, as a USB adapter's split packet does): the driver joins the pieces."""
    with VirtualPort(FakeMarlin(), stall_after=b"o", stall_s=0.15) as port:
        with PrinterDriver.open(port.path, reply_timeout_s=2.0, boot_wait_s=0) as driver:
            driver.move_to((3.0, 4.0, 0.5), 2.0)
            assert driver.position() == (3.0, 4.0, 0.5)


def test_unplugging_the_port_is_a_printer_error():
    with VirtualPort(FakeMarlin()) as port:
        driver = PrinterDriver.open(port.path, reply_timeout_s=2.0, boot_wait_s=0)
        driver.send("G28")
        port.unplug()
        with pytest.raises(PrinterError, match=r"\(unplugged\?\)") as err:
            for _ in range(3):  # the write may still land in the device's buffer; the read fails
                driver.send("G28")
        assert type(err.value) is PrinterError and driver.lost
        driver.close()


def test_a_board_that_resets_when_its_port_opens():
    with VirtualPort(FakeMarlin(boot_s=0.5)) as port:
        with PrinterDriver.open(port.path, reply_timeout_s=2.0, boot_wait_s=3.0) as driver:
            driver.send("G28")
            assert port.firmware.commands == ["G28"]


# OctoPrint's virtual printer -------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def _octoprint_python() -> str | None:
    python = os.environ.get("DIWBENCH_OCTOPRINT_PYTHON") or sys.executable
    try:
        ok = subprocess.run([python, "-c", "import octoprint.plugins.virtual_printer.virtual"],
                            capture_output=True, timeout=120).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    return python if ok else None


class OctoPrintPort:
    """OctoPrint's virtual printer on a pseudo-terminal, in its own process (tests/octoprint_printer.py)."""

    def __init__(self, settings: dict):
        python = _octoprint_python()
        if python is None:
            pytest.skip("OctoPrint's virtual printer is not installed: make printer-test-env (or pip install -e "
                        "'.[printer-test]'), or set "
                        "DIWBENCH_OCTOPRINT_PYTHON to a Python that has OctoPrint")
        # no idle `wait` chatter, no simulated errors unless a test asks, moves 10x faster
        values = {"simulated_errors": [], "sendWait": False, **settings}
        self.process = subprocess.Popen([python, str(HERE / "octoprint_printer.py"), json.dumps(values)],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.path = self.process.stdout.readline().strip()
        if not self.path.startswith("/dev/"):
            self.close()
            raise RuntimeError(f"OctoPrint's virtual printer did not start (said {self.path!r})")

    def close(self):
        if self.process.poll() is None:
            self.process.stdin.close()
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


@pytest.fixture
def octoprint():
    ports = []

    def start(**settings):
        ports.append(OctoPrintPort(settings))
        return ports[-1]

    yield start
    for p in ports:
        p.close()


def test_octoprint_virtual_printer_moves_reports_and_stops(octoprint):
    """Connecting (it greets as a reset board does), moves, its `ok X:...` position report,
    M400, and M112, which it answers by killing itself."""
    port = octoprint()
    seen = []
    with PrinterDriver.open(port.path, reply_timeout_s=5.0, on_line=lambda d, t: seen.append((d, t))) as driver:
        driver.send("G28")
        driver.send("G90")  # it starts in relative mode
        driver.move_to((10.0, 20.0, 0.3), 20.0)
        driver.wait_for_moves()
        assert driver.position() == (10.0, 20.0, 0.3)
        assert any(t.startswith("ok X:10") for d, t in seen if d == "<")  # the position came on the ok
        assert driver.emergency_stop()
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and not any("KILLED" in t for _, t in seen):
            driver._read_line(time.monotonic() + 0.2)
        assert any("KILLED" in t for _, t in seen)


@pytest.mark.slow
def test_octoprint_virtual_printer_resend_requests_are_answered(octoprint):
    """Its simulated line faults (a resend request, a checksum error, a line error without a
    resend request) and a resend request for an earlier, acknowledged line (several lines again):
    every move runs, in order, and each reply stays with its command."""
    port = octoprint(simulated_errors=["3:resend", "5:checksum_mismatch", "7:missing_lineno"])
    with PrinterDriver.open(port.path, reply_timeout_s=5.0, error_grace_s=0.5) as driver:
        driver.send("G90")  # it starts in relative mode
        for i in range(2, 9):
            driver.move_to((float(i), 0.0, 0.3), 50.0)
        driver.transport.write(b"!!DEBUG:trigger_resend_lineno\n")  # the next line is answered with Resend: <last>
        for i in range(9, 12):
            driver.move_to((float(i), 1.0, 0.3), 50.0)
        driver.wait_for_moves()  # it reports where its moves have got to, not where they go
        assert driver.position() == (11.0, 1.0, 0.3)
        assert driver.resends >= 4


@pytest.mark.slow
def test_octoprint_virtual_printer_busy_keeps_a_long_command_alive(octoprint):
    port = octoprint(sendBusy=True, busyInterval=0.2)
    with PrinterDriver.open(port.path, reply_timeout_s=0.8) as driver:
        t0 = time.monotonic()
        driver.send("G4 P1500")  # a 1.5 s dwell: longer than the timeout, with busy:processing meanwhile
        assert time.monotonic() - t0 >= 1.4


@pytest.mark.slow
def test_octoprint_virtual_printer_losing_a_line_it_counted_stops_the_print(octoprint):
    """Its `resend_with_timeout` fault asks for a line, counts it as received and drops the copy
    sent again: the firmware will never run it. The driver must not carry on as if it had (a
    move missing from the print); it times out naming the line."""
    port = octoprint(simulated_errors=["3:resend_with_timeout"])
    with PrinterDriver.open(port.path, reply_timeout_s=1.0) as driver:
        driver.send("G28")
        driver.send("G90")
        with pytest.raises(PrinterTimeout, match=r"\(line 3\)"):
            driver.send("G21")


@pytest.mark.slow
def test_a_print_session_on_octoprint_virtual_printer(octoprint, tmp_path):
    """A whole print of Infill-Tiny-v0 (two runs) over the pty, logged; every dispenser switch
    waits for the moves before it (M400 right before each M42)."""
    import diwbench
    from diwbench.cli.print_cmd import open_loop_actions
    from diwbench.printer.session import print_slice
    from diwbench.recording import read_print_log

    env = diwbench.make("Infill-Tiny-v0")
    actions, _ = open_loop_actions("baseline", env)
    port = octoprint(simulated_errors=["12:resend", "20:checksum_mismatch"])
    profile = PrinterProfile(port=port.path, start_gcode=("G21", "G90", "G28", "M220 S1000"))
    sent = []
    with PrinterDriver.open(port.path, limits_mm=profile.limits_mm, on_line=lambda d, t: d == ">" and sent.append(t)) \
            as driver:
        out = print_slice(driver, profile, env, 0, actions, log_path=str(tmp_path / "p.mcap"))
        assert driver.resends == 2
    assert out["finished"] and out["stop"]["dispenser_off"]
    commands = [t.split(" ", 1)[1].rsplit("*", 1)[0] for t in sent if t.startswith("N")]
    switches = [i for i, c in enumerate(commands) if c.startswith("M42")]
    assert len(switches) == 4 and all(commands[i - 1] == "M400" for i in switches)
    log = read_print_log(tmp_path / "p.mcap")
    assert log.complete and log.steps == out["steps"]
