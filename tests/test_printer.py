"""diwbench.printer: G-code framing and replies, the serial driver against the stand-in firmware
(resends, timeouts, halts), printer profiles, and a print session that logs what it sent."""

import json

import numpy as np
import pytest

from diwbench.printer import PrinterDriver, PrinterError, PrinterProfile, PrinterTimeout, gcode, load_profile
from diwbench.printer.fake import FakeMarlin

# G-code -------------------------------------------------------------------------------------

def test_checksum_is_the_xor_of_the_line():
    assert gcode.checksum("N1 G28") == ord("N") ^ ord("1") ^ ord(" ") ^ ord("G") ^ ord("2") ^ ord("8") == 18
    assert gcode.numbered(1, "G28") == "N1 G28*18"
    assert gcode.parse_numbered("N1 G28*18") == (1, "G28")
    with pytest.raises(ValueError, match="checksum mismatch"):
        gcode.parse_numbered("N1 G29*18")


@pytest.mark.parametrize("command", ["", "G1 X1\nG1 X2", "G1 X1 ; comment", "G1*3"])
def test_bad_commands_are_refused(command):
    with pytest.raises(ValueError, match="one non-empty line"):
        gcode.numbered(3, command)


def test_move_sends_the_feed_in_mm_per_min():
    assert gcode.move(1.23456, -2, 0.254, 1.5) == "G1 X1.235 Y-2.000 Z0.254 F90.00"
    with pytest.raises(ValueError, match="feed must be a positive number"):
        gcode.move(0, 0, 0, 0.0)
    with pytest.raises(ValueError, match="G1 Y must be finite"):
        gcode.move(0, float("nan"), 0, 1.0)


@pytest.mark.parametrize("text, kind, extra", [
    ("ok", "ok", None), ("ok N12 P15 B3", "ok", None), ("Resend: 7", "resend", 7), ("rs N7", "resend", 7),
    ("echo:busy: processing", "busy", None), ("Error:Printer halted. kill() called!", "error", None),
    ("start", "start", None), ("X:1.00 Y:2.50 Z:0.25 E:0.00 Count X:0 Y:0 Z:0", "position", (1.0, 2.5, 0.25)),
    # the variants other firmwares and OctoPrint's virtual printer send
    ("ok X:1.5 Y:-2 Z:0.25 E:0.0 Count: A:0 B:0 C:0", "ok", (1.5, -2.0, 0.25)), ("ok T:21.3 /0.0", "ok", None),
    ("Resend:7", "resend", 7), ("resend: N7", "resend", 7),
    ("busy: processing", "busy", None), ("busy:processing", "busy", None), ("echo:busy: paused for user", "busy", None),
    ('echo:Unknown command: "M42 P4 S255"', "error", None), ("!! Move out of range", "error", None),
    ("wait", "other", None), ("echo:SD card ok", "other", None), ("T:21.30 /0.00 B:21.30 /0.00 @:0", "other", None),
])
def test_replies_are_read(text, kind, extra):
    r = gcode.parse_reply(text)
    assert r.kind == kind
    if kind == "resend":
        assert r.line == extra
    if kind in ("position", "ok"):
        assert r.position == extra


# the driver ---------------------------------------------------------------------------------

def test_driver_numbers_lines_and_reads_the_position():
    lines = []
    fake = FakeMarlin()
    driver = PrinterDriver(fake, on_line=lambda d, t: lines.append((d, t)))
    driver.reset_line_numbers()
    driver.move_to((10.0, 20.0, 0.3), feed_mm_s=2.0)
    assert driver.position() == (10.0, 20.0, 0.3)
    driver.wait_for_moves()
    assert fake.moves[-1].feed_mm_s == pytest.approx(2.0)
    sent = [t for d, t in lines if d == ">"]
    assert sent[0].startswith("N0 M110 N0*") and sent[1].startswith("N1 G1 X10.000") and sent[2].startswith("N2 M114*")
    assert ("<", "ok") in lines


def test_a_damaged_line_is_sent_again_and_runs_once():
    fake = FakeMarlin(corrupt_lines=(2,))
    driver = PrinterDriver(fake)
    driver.reset_line_numbers()
    for x in (1.0, 2.0, 3.0):
        driver.move_to((x, 0.0, 0.2), 1.0)
    driver.wait_for_moves()
    assert fake.resends == 1 and driver.resends == 1
    assert [m.x for m in fake.moves] == [1.0, 2.0, 3.0]  # line 2 ran once, after its resend


def test_a_silent_printer_times_out_naming_the_command():
    now = [0.0]

    def clock():
        now[0] += 0.5
        return now[0]

    fake = FakeMarlin(silent_after=1)
    driver = PrinterDriver(fake, reply_timeout_s=3.0, clock=clock)
    driver.reset_line_numbers()
    driver.send("G28")
    with pytest.raises(PrinterTimeout, match=r"within 3 s to .G1 X1.000 Y0.000 Z0.000 F60.00. \(line 2\)"):
        driver.move_to((1, 0, 0), 1.0)


def test_a_halted_printer_raises_with_its_message():
    driver = PrinterDriver(FakeMarlin(halt_after=0))
    driver.reset_line_numbers()
    with pytest.raises(PrinterError, match="halted while running 'G28' .*Printer halted"):
        driver.send("G28")
    assert driver.halted
    with pytest.raises(PrinterError, match="the printer is halted"):  # nothing more is sent
        driver.send("G28")


def test_a_link_that_keeps_failing_gives_up():
    fake = FakeMarlin(corrupt_lines=(1,))
    fake._receive_orig = fake._receive

    def always_corrupt(line):  # every copy of line 1 arrives damaged
        fake.corrupt_lines.add(1)
        fake._receive_orig(line)

    fake._receive = always_corrupt
    driver = PrinterDriver(fake, max_resends=3)
    driver.reset_line_numbers()
    with pytest.raises(PrinterError, match="again 4 times; the serial link is failing"):
        driver.send("G28")


def test_open_reports_a_missing_port():
    with pytest.raises(PrinterError, match="cannot open the printer's port '/dev/no-such-tty'"):
        PrinterDriver.open("/dev/no-such-tty")


# profiles -----------------------------------------------------------------------------------

def test_profile_from_toml_and_its_frame(tmp_path):
    f = tmp_path / "printer.toml"
    f.write_text('port = "fake://"\nbed_origin_mm = [50.0, 60.0, 1.5]\nz_offset_mm = 0.05\n'
                 'start_gcode = ["G21", "G90"]\n')
    p = load_profile(f)
    assert p.name == "printer.toml" and p.start_gcode == ("G21", "G90")
    assert p.to_printer((1.0, 2.0, 0.25)) == pytest.approx((51.0, 62.0, 1.8))
    assert load_profile(f, port="/dev/ttyACM0").port == "/dev/ttyACM0"


@pytest.mark.parametrize("text, message", [
    ("bed_origin = [0, 0, 0]\n", "unknown keys ['bed_origin']"),
    ("bed_origin_mm = [0, 0]\n", "bed_origin_mm must be 3 finite numbers"),
    ("travel_feed_mm_s = -1\n", "travel_feed_mm_s must be a positive number"),
    ("start_gcode = \"G28\"\n", "start_gcode must be a list of G-code lines"),
    ("port = \n", "not valid TOML"),
])
def test_bad_profiles_name_the_file_and_key(tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ValueError) as err:
        load_profile(f)
    assert message in str(err.value) and str(f) in str(err.value)


# a print session ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_env():
    import diwbench

    return diwbench.make("Infill-Tiny-v0")  # two runs: a travel between them


def test_a_session_prints_the_route_and_logs_it(tiny_env, tmp_path):
    from diwbench.cli.print_cmd import open_loop_actions
    from diwbench.printer.session import print_slice
    from diwbench.recording import read_print_log

    actions, info = open_loop_actions("baseline", tiny_env)
    profile = PrinterProfile(bed_origin_mm=(50.0, 60.0, 0.0))
    driver = PrinterDriver.open("fake://")
    res = print_slice(driver, profile, tiny_env, 0, actions, log_path=str(tmp_path / "p.mcap"), policy_name="baseline")
    fake = driver.transport
    printing = [m for m in fake.moves if m.dispensing]
    assert res["finished"] and len(printing) == res["steps"]  # one G1 per control step, with ink
    assert all(abs(m.feed_mm_s - info["speed_mm_s"]) < 1e-3 for m in printing)  # F has 0.01 mm/min steps
    z = tiny_env.sim.config.print_height_mm
    assert all(abs(m.z - z) < 1e-3 for m in printing)  # printing at the print height ...
    assert all(m.z > z + 0.5 for m in fake.moves if not m.dispensing and abs(m.x - fake.moves[-1].x) > 1.0
               and m is not fake.moves[0])  # ... travel lifted
    xy = np.array([(m.x - 50.0, m.y - 60.0) for m in printing])
    bed = tiny_env.sim.config.bed_size_mm
    assert xy.min() > 0 and xy.max() < bed
    assert not fake.dispensing and fake.commands.count(profile.dispense_on) == 2  # two runs, the dispenser off at the end
    log = read_print_log(tmp_path / "p.mcap")
    assert log.source == "printer" and log.complete and log.steps == res["steps"] and log.summary["finished"]
    # the log holds the moves in the bed frame (the first run's steps: where each move went)
    np.testing.assert_allclose(log.nozzle_mm[:5, :2], xy[:5], atol=2e-3)
    assert np.isnan(log.flow_factor).all() and log.views is None
    assert log.metadata["profile"]["bed_origin_mm"] == [50.0, 60.0, 0.0]


def test_travel_between_runs_is_lifted(tiny_env):
    """Every move that crosses the bed without ink, after the first run started, goes at the
    lifted height (a nozzle dragged through the deposit would smear it)."""
    from diwbench.cli.print_cmd import open_loop_actions
    from diwbench.printer.session import print_slice

    actions, _ = open_loop_actions("baseline", tiny_env)
    profile = PrinterProfile()
    driver = PrinterDriver.open("fake://")
    print_slice(driver, profile, tiny_env, 0, actions)
    moves = driver.transport.moves
    first_ink = next(i for i, m in enumerate(moves) if m.dispensing)
    crossings = [b for a, b in zip(moves[first_ink:], moves[first_ink + 1:])
                 if not b.dispensing and np.hypot(b.x - a.x, b.y - a.y) > 0.5]
    assert len(crossings) >= 1  # Infill-Tiny's two runs: one travel
    z = tiny_env.sim.config.print_height_mm
    assert all(abs(m.z - (z + profile.lift_mm)) < 1e-3 for m in crossings)


@pytest.mark.slow
def test_the_printer_log_replays_in_the_simulator(tiny_env, tmp_path):
    """The session's kinematics are the env's: the replay's nozzle follows the log's."""
    from diwbench.cli.print_cmd import open_loop_actions
    from diwbench.printer.session import print_slice
    from diwbench.recording import read_print_log
    from diwbench.recording.replay import replay_log

    actions, _ = open_loop_actions("constant:0.8,0.1", tiny_env)
    print_slice(PrinterDriver.open("fake://"), PrinterProfile(), tiny_env, 1, actions, log_path=str(tmp_path / "p.mcap"))
    log = read_print_log(tmp_path / "p.mcap")
    rep = replay_log(log, noise="off", env=tiny_env)
    assert rep["first_divergence_step"] is None and rep["nozzle_err_mm"].max() < 1e-4


def test_an_error_mid_print_stops_the_dispenser_and_keeps_the_log(tiny_env, tmp_path):
    from diwbench.printer.session import print_slice
    from diwbench.recording import read_print_log

    def actions(t):
        if t == 5:
            raise RuntimeError("camera unplugged")
        return np.zeros(2, np.float32)

    driver = PrinterDriver.open("fake://")
    with pytest.raises(RuntimeError, match="camera unplugged"):
        print_slice(driver, PrinterProfile(), tiny_env, 0, actions, log_path=str(tmp_path / "p.mcap"))
    fake = driver.transport
    assert not fake.dispensing and fake.position[2] > tiny_env.sim.config.print_height_mm + 0.5
    log = read_print_log(tmp_path / "p.mcap")
    assert log.complete and log.steps == 5
    assert log.summary["finished"] is False and "RuntimeError: camera unplugged" in log.summary["error"]


def test_print_command_on_the_fake_printer(tmp_path, capsys):
    from diwbench.cli import main

    out = tmp_path / "print.json"
    assert main(["print", "--task", "Outline-Tiny-v0", "--slice", "2", "--port", "fake://", "--no-progress",
                 "--log", str(tmp_path / "p.mcap"), "--json", str(out)]) == 0
    s = json.loads(out.read_text())
    assert s["finished"] and s["steps"] > 0 and s["policy"] == "baseline" and s["resends"] == 0
    assert main(["log", str(tmp_path / "p.mcap"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["metadata"]["source"] == "printer"


def test_the_print_command_logs_every_line_sent_and_every_reply(tmp_path, monkeypatch):
    """The log's G-code transcript (/diw/gcode, `PrintLogWriter.write_gcode`) holds every line
    the printer was sent, in order, a resent line as often as it went out, and its replies."""
    from diwbench.cli import main
    from diwbench.printer.fake import FakeMarlin
    from diwbench.recording import read_print_log
    from diwbench.recording.schema import LOG_LEVELS

    made, from_url = [], FakeMarlin.from_url.__func__
    monkeypatch.setattr(FakeMarlin, "from_url", classmethod(lambda cls, url: made.append(from_url(cls, url)) or made[-1]))
    assert main(["print", "--task", "Outline-Tiny-v0", "--slice", "2", "--port", "fake://?corrupt_lines=3",
                 "--no-progress", "--log", str(tmp_path / "p.mcap")]) == 0
    (fake,) = made
    log = read_print_log(tmp_path / "p.mcap")
    sent = [g["message"] for g in log.gcode if g["name"] == "host"]
    assert sent == fake.received and len(sent) > 20  # M110, the start, every move and switch, the end
    assert fake.resends == 1 and sum(line.startswith("N3 ") for line in sent) == 2
    replies = [g for g in log.gcode if g["name"] == "printer"]
    assert sum(g["message"].startswith("ok") for g in replies) >= len(sent) - 1
    assert any("Resend: 3" in g["message"] for g in replies)
    assert any(g["level"] == LOG_LEVELS["error"] and g["message"].startswith("Error:") for g in replies)
    times = [g["time_s"] for g in log.gcode]
    assert times == sorted(times) and times[0] >= 0.0


@pytest.mark.parametrize("policy, extra, message", [
    ("width-feedback", [], "is closed loop: it reads the camera; give --camera SOURCE"),
    ("constant:9,0", [], "speed must be in [0.2, 2.0] mm/s"),
    ("log:/no/such.mcap", [], "no such file"),
    ("baseline", ["--log", "out.txt"], "--log out.txt: expected a .mcap file name"),
    ("width-feedback", ["--camera", "0"], "the camera needs its calibration (--calibration FILE"),
    ("width-feedback", ["--camera", "virtual", "--calibration", "/no/such.json"], "camera calibration /no/such.json: no such file"),
])
def test_print_command_refuses_what_it_cannot_run(policy, extra, message, capsys):
    from diwbench.cli import main

    assert main(["print", "--task", "Outline-Tiny-v0", "--policy", policy, "--port", "fake://", *extra]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert message in err and "Traceback" not in err


def test_print_command_never_writes_over_a_log_and_refuses_a_bad_step_limit(tmp_path, capsys):
    from diwbench.cli import main

    log = tmp_path / "p.mcap"
    log.write_bytes(b"a recording")
    assert main(["print", "--task", "Outline-Tiny-v0", "--port", "fake://", "--log", str(log), "--no-progress"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "a file exists there already" in err and "nothing was sent" in err and "Traceback" not in err
    assert log.read_bytes() == b"a recording"
    assert main(["print", "--task", "Outline-Tiny-v0", "--port", "fake://", "--log", str(log), "--force",
                 "--max-steps", "3", "--no-progress"]) == 0
    assert log.read_bytes().startswith(b"\x89MCAP")
    with pytest.raises(SystemExit) as exit_:
        main(["print", "--task", "Outline-Tiny-v0", "--port", "fake://", "--max-steps", "-5"])
    assert exit_.value.code == 2 and "expected a whole number >= 1" in capsys.readouterr().err


def test_the_default_log_name_differs_for_prints_in_the_same_second(tmp_path, monkeypatch):
    from diwbench.cli import main

    monkeypatch.chdir(tmp_path)
    for _ in range(2):
        assert main(["print", "--task", "Outline-Tiny-v0", "--port", "fake://", "--max-steps", "2", "--no-progress"]) == 0
    logs = sorted((tmp_path / "logs").iterdir())
    assert len(logs) == 2 and all(p.name.startswith("Outline-Tiny-v0-slice0-") for p in logs)


# every end of a print leaves the printer safe ----------------------------------------------------

def _session(tiny_env, url="fake://", profile=None, reply_timeout_s=10.0, on_line=None, **kwargs):
    """A driver on the stand-in, the path planner's actions and a session (not yet run)."""
    from diwbench.cli.print_cmd import open_loop_actions
    from diwbench.printer.session import PrintSession

    actions, _ = open_loop_actions("baseline", tiny_env)
    profile = profile or PrinterProfile()
    driver = PrinterDriver.open(url, reply_timeout_s=reply_timeout_s, on_line=on_line, boot_wait_s=0,
                                limits_mm=profile.limits_mm)
    return driver, PrintSession(profile, tiny_env, 0, kwargs.pop("actions", actions), **kwargs)


def _left_safe(fake, env):
    fake.close()  # the printer finishes what it had queued
    return not fake.dispensing and fake.position[2] > env.sim.config.print_height_mm + 0.5


def test_a_print_that_ends_at_its_step_limit_switches_the_dispenser_off_and_lifts(tiny_env, tmp_path):
    from diwbench.recording import read_print_log

    driver, session = _session(tiny_env, max_steps=5)
    out = session.run(driver, session.open_log(str(tmp_path / "p.mcap")))
    assert out["steps"] == 5 and not out["finished"] and out["ended_by"] == "step limit"
    assert _left_safe(driver.transport, tiny_env) and out["stop"]["dispenser_off"] and out["stop"]["lifted"]
    assert "step limit (5)" in read_print_log(tmp_path / "p.mcap").summary["error"]


def test_ink_flows_exactly_on_the_print_moves(tiny_env):
    """Marlin's M42 switches at once; the session waits for the queued moves (M400) before each
    switch, so every move with ink is a print move at the print height and every print move has
    ink. The stand-in models M42 as Marlin does: without the waits, ink would flow during the
    travel and stop short, and this test sees it."""
    z = tiny_env.sim.config.print_height_mm

    def moves(profile, url="fake://"):
        driver, session = _session(tiny_env, url=url, profile=profile)
        out = session.run(driver)
        driver.transport.close()
        return out, driver.transport.moves

    out, ms = moves(PrinterProfile())
    inked = [m for m in ms if m.dispensing]
    at_print_height = [m for m in ms if abs(m.z - z) < 1e-3]
    assert len(inked) == out["steps"] and all(abs(m.z - z) < 1e-3 for m in inked)
    # the descents end at the print height without ink: every other move there has it
    assert len(at_print_height) - len(inked) == 2
    # a profile that claims M42 is planned with the moves (it is not): ink during travel
    _, ms = moves(PrinterProfile(dispense_synchronised=True))
    assert any(m.dispensing and m.z > z + 0.5 for m in ms)
    # a planned output (a fan pin, M106/M107) needs no waits
    out, ms = moves(PrinterProfile(dispense_on="M106 S255", dispense_off="M107", dispense_synchronised=True),
                    url="fake://?dispense_on=M106+S255&dispense_off=M107")
    assert len([m for m in ms if m.dispensing]) == out["steps"]


def _stop_signal_mid_print(tiny_env, tmp_path, kill):
    from diwbench.recording import read_print_log

    def actions(t):
        if t == 5:
            kill()
        return np.zeros(2, np.float32)

    driver, session = _session(tiny_env, actions=actions)
    with pytest.raises(KeyboardInterrupt) as err:
        session.run(driver, session.open_log(str(tmp_path / "p.mcap")))
    log = read_print_log(tmp_path / "p.mcap")
    assert _left_safe(driver.transport, tiny_env)
    assert log.complete and log.steps == 5 and "the dispenser was switched off and the nozzle lifted" in log.summary["error"]
    return err.value, log


def test_ctrl_c_mid_print_stops_safely(tiny_env, tmp_path):
    def ctrl_c():
        raise KeyboardInterrupt

    _, log = _stop_signal_mid_print(tiny_env, tmp_path, ctrl_c)
    assert log.summary["error"].startswith("KeyboardInterrupt")


def test_sigterm_mid_print_stops_safely_and_closes_the_log(tiny_env, tmp_path):
    import os
    import signal

    from diwbench.printer.session import PrintInterrupted

    err, log = _stop_signal_mid_print(tiny_env, tmp_path, lambda: os.kill(os.getpid(), signal.SIGTERM))
    assert isinstance(err, PrintInterrupted) and "SIGTERM" in log.summary["error"]
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handler is put back


@pytest.mark.parametrize("second", ["ctrl-c", "sigterm"])
def test_a_second_stop_signal_during_the_safe_stop_sends_m112(tiny_env, tmp_path, second):
    import os
    import signal

    from diwbench.recording import read_print_log

    state = {"stopping": False}

    def on_line(direction, text):  # the safe stop's resync is under way: a second signal
        if state["stopping"] and direction == ">" and "M110" in text:
            state["stopping"] = False
            if second == "ctrl-c":
                raise KeyboardInterrupt
            os.kill(os.getpid(), signal.SIGTERM)

    def actions(t):
        if t == 3:
            state["stopping"] = True
            raise KeyboardInterrupt
        return np.zeros(2, np.float32)

    driver, session = _session(tiny_env, actions=actions, on_line=on_line)
    with pytest.raises(KeyboardInterrupt):
        session.run(driver, session.open_log(str(tmp_path / "p.mcap")))
    fake = driver.transport
    assert "M112" in fake.received and fake.halted and not fake.dispensing
    assert session.outcome["stop"]["emergency_stop"]
    log = read_print_log(tmp_path / "p.mcap")
    assert log.complete and "emergency stop (M112) was sent" in log.summary["error"]


@pytest.mark.parametrize("stale", [None, "Error:a stale failure of an earlier line"])
def test_the_safe_stop_reads_its_own_replies_not_stale_ones(tiny_env, stale):
    """Ctrl-C while the driver waits for a move's ok leaves that ok (and whatever came with it,
    an error say) unread: the stop must drop them, not take them for its own replies (which
    would leave every later reply one behind, or fail the stop)."""
    driver, session = _session(tiny_env)
    fake = driver.transport
    real_readline = fake.readline
    state = {"armed": True}

    def readline():
        if state["armed"] and len(fake.commands) > 12:  # a print move's ok is waiting
            state["armed"] = False
            if stale:
                fake._out.append(f"{stale}\n".encode())  # after the ok it follows
            raise KeyboardInterrupt
        return real_readline()

    fake.readline = readline
    with pytest.raises(KeyboardInterrupt):
        session.run(driver)
    assert session.outcome["stop"]["dispenser_off"] and not session.outcome["stop"]["emergency_stop"]
    assert not fake.dispensing
    assert not fake._out  # every reply was read, each by the command it answers


def test_after_a_lost_line_the_stop_sends_no_print_move_before_the_dispenser_off(tiny_env):
    """A print move is lost on the wire (line 10); the driver times out. The stop restarts the
    numbering instead of answering the firmware's request for line 10 with that move."""
    driver, session = _session(tiny_env, url="fake://?drop_lines=10", reply_timeout_s=0.3)
    fake = driver.transport
    with pytest.raises(PrinterError, match="line 10"):
        session.run(driver)
    assert session.outcome["stop"]["dispenser_off"]
    after = fake.commands[fake.commands.index(PrinterProfile().dispense_on) + 1:]  # line 10 came right after it
    assert after[:2] == ["M114", PrinterProfile().dispense_off] and not any(c.startswith("G1 X") for c in after)


def test_a_printer_that_halts_is_reported_as_not_made_safe(tiny_env, tmp_path):
    from diwbench.recording import read_print_log

    driver, session = _session(tiny_env, url="fake://?halt_after=12")
    with pytest.raises(PrinterError, match="halted"):
        session.run(driver, session.open_log(str(tmp_path / "p.mcap")))
    stop = session.outcome["stop"]
    assert not stop["dispenser_off"] and "halted" in stop["problem"]
    assert "could NOT be confirmed off" in read_print_log(tmp_path / "p.mcap").summary["error"]


def test_a_firmware_without_the_dispenser_command_stops_the_print_naming_the_key(tiny_env):
    driver, session = _session(tiny_env, url="fake://?unknown=M42")
    with pytest.raises(PrinterError, match="does not know 'M42 P4 S255'.*the profile's dispense_on"):
        session.run(driver)


def test_a_print_that_would_leave_the_machine_is_refused_before_anything_is_sent(tiny_env):
    from diwbench.printer.session import PrintSession

    profile = PrinterProfile(bed_origin_mm=(98.0, 10.0, 0.0), machine_max_mm=(100.0, 100.0, 100.0))
    with pytest.raises(ValueError, match=r"would go to x = .*outside the machine's travel \[0, 100\].*bed_origin_mm"):
        PrintSession(profile, tiny_env, 0, lambda t: np.zeros(2))


def test_a_bed_origin_off_the_machine_is_refused_naming_the_key(tmp_path):
    f = tmp_path / "printer.toml"
    f.write_text("bed_origin_mm = [500.0, 10.0, -4.7]\nmachine_max_mm = [300, 300, 200]\n")
    with pytest.raises(ValueError, match=r"printer.toml: bed_origin_mm \[500.0, 10.0, -4.7\] is off the machine: x = 500"):
        load_profile(f)


# the command's end message --------------------------------------------------------------------

def _print_cli(tmp_path, *extra):
    from diwbench.cli import main

    out = tmp_path / "print.json"
    code = main(["print", "--task", "Outline-Tiny-v0", "--slice", "2", "--no-progress", "--log",
                 str(tmp_path / "p.mcap"), "--json", str(out), *extra])
    return code, json.loads(out.read_text())


def test_a_damaged_first_m110_still_prints_and_logs(tmp_path):
    code, s = _print_cli(tmp_path, "--port", "fake://?corrupt_lines=0")
    assert code == 0 and s["finished"] and s["resends"] == 1 and s["log_complete"]
    assert "printed to the route's end" in s["message"] and "the log is" in s["message"]


def test_a_port_that_never_opens_says_so_and_logs_the_attempt(tmp_path, capsys):
    from diwbench.recording import read_print_log

    code, s = _print_cli(tmp_path, "--port", "/dev/no-such-tty")
    err = capsys.readouterr().err
    assert code == 1 and not s["connected"] and "nothing was sent" in s["message"] and "switched off" not in err
    assert "Traceback" not in err
    assert "not connected" in read_print_log(tmp_path / "p.mcap").summary["error"]


def test_a_halt_is_not_reported_as_a_safe_stop(tmp_path, capsys):
    code, s = _print_cli(tmp_path, "--port", "fake://?halt_after=8")
    err = " ".join(capsys.readouterr().err.split())
    assert code == 1 and "could NOT be confirmed off" in s["message"] and "could NOT be confirmed off" in err
    assert "dispenser was switched off" not in err
