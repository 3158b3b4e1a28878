"""The camera in the print loop (diwbench.printer.closed_loop, the session's closed loop), the
virtual printer (sim://, diwbench.printer.simulated), and the whole chain end to end: the
virtual printer behind a pseudo-terminal, the virtual camera calibrated from its own frames, a
closed-loop controller, the log replayed and opened in the mismatch tool."""

import json
import time

import jax.numpy as jnp
import numpy as np
import pytest

import diwbench
from diwbench.camera.observe import CameraObserver
from diwbench.camera.virtual import StaticBed, calibrate_virtual, virtual_camera_from_url
from diwbench.printer import PrinterDriver, PrinterProfile
from diwbench.printer.closed_loop import CameraLoop, ControlFault, LoopRules
from diwbench.printer.session import PrintSession
from diwbench.recording import read_print_log

TASK = "Outline-Tiny-v0"


@pytest.fixture(scope="module")
def env():
    return diwbench.make(TASK)


@pytest.fixture(scope="module")
def static_cal(env):
    """A virtual camera over a bed without a simulator, calibrated (fast: no plant)."""
    cfg = env.sim.config
    bed = StaticBed(cfg.bed_size_mm, cfg.bed_cells)
    cam = virtual_camera_from_url("virtual://?width=320&height=240", bed)
    cal, _ = calibrate_virtual(cam, bed)
    return bed, cal


def _ink_policy(obs, key):
    """Fast where the view shows ink, slow where it shows none: the command follows the frame."""
    ink = jnp.mean(obs["pixels/view"][..., 0], axis=(1, 2))
    return jnp.stack([jnp.where(ink > 0.01, 0.8, -0.8), jnp.zeros_like(ink)], axis=1)


def _loop(env, bed, cal, policy=_ink_policy, camera_url="virtual://?width=320&height=240", camera=None, **rules):
    cam = camera or virtual_camera_from_url(camera_url, bed)
    rules = {"max_frame_age_s": 2.0, "max_stale": 100, "max_missed": 100000, **rules}
    return CameraLoop(env, 0, cam, CameraObserver(env, cal), policy, rules=LoopRules(**rules)), cam


def _left_safe(fake, env):
    fake.close()
    return not fake.dispensing and fake.position[2] > env.sim.config.print_height_mm + 0.5


def test_each_step_is_decided_from_a_fresh_frame_and_logged(env, static_cal, tmp_path):
    bed, cal = static_cal
    feeds = {}
    for name, heights in (("empty", None), ("inked", 0.2)):
        if heights:
            bed.place_patch((0, 0, 6, 6), heights)
        try:
            loop, _ = _loop(env, bed, cal)
            driver = PrinterDriver.open("fake://", boot_wait_s=0)
            session = PrintSession(PrinterProfile(), env, 0, None, camera=loop, max_steps=6)
            out = session.run(driver, session.open_log(str(tmp_path / f"{name}.mcap")))
        finally:
            bed.clear()
        feeds[name] = [m.feed_mm_s for m in driver.transport.moves if m.dispensing]
        assert out["steps"] == 6 and _left_safe(driver.transport, env)
    # the policy's speed follows what the camera saw: 0.38 mm/s on a bare bed, 1.82 mm/s on ink
    assert np.allclose(feeds["empty"], 0.38, atol=0.01) and np.allclose(feeds["inked"], 1.82, atol=0.01)
    log = read_print_log(tmp_path / "inked.mcap")
    assert log.views is not None and log.views.shape == (6, 84, 84, 3) and log.views[:, :, :, 0].mean() > 0.5 * 255
    assert log.camera_frames == 6 and len(log.control) == 6
    c = log.control
    assert [r["step"] for r in c] == list(range(6)) and [r["frame_index"] for r in c] == sorted(r["frame_index"] for r in c)
    assert all(set(r["stages_ms"]) == {"frame_wait", "rectify", "ink", "observe", "policy", "command"} for r in c)
    assert all(r["frame_time_s"] <= r["time_s"] and not r["stale"] for r in c)
    assert all(r["reported_mm"] is not None for r in c)
    np.testing.assert_allclose([r["action"] for r in c], log.action, atol=1e-6)
    meta = log.metadata
    assert meta["camera_calibration"]["format"] == "diwbench.camera_calibration/1" and meta["control_rules"]["rate_hz"] == 8.0


def test_a_stalled_camera_holds_the_last_action_then_stops_the_print_safely(env, static_cal, tmp_path):
    bed, cal = static_cal
    loop, _ = _loop(env, bed, cal, camera_url="virtual://?width=320&height=240&freeze_after=3",
                    max_frame_age_s=0.3, max_stale=2)  # a fresh frame under load stays well inside 0.3 s
    driver = PrinterDriver.open("fake://", boot_wait_s=0)
    session = PrintSession(PrinterProfile(), env, 0, None, camera=loop)
    with pytest.raises(ControlFault, match="the camera has stalled"):
        session.run(driver, session.open_log(str(tmp_path / "p.mcap")))
    assert _left_safe(driver.transport, env) and session.outcome["stop"]["dispenser_off"]
    log = read_print_log(tmp_path / "p.mcap")
    assert log.complete and "the camera has stalled" in log.summary["error"]
    assert "the dispenser was switched off and the nozzle lifted" in log.summary["error"]
    held = [r for r in log.control if r["stale"]]
    assert len(held) == 2 and all(r["stages_ms"]["policy"] == 0.0 for r in held)
    # a held step repeats the action before it
    i = held[0]["step"]
    np.testing.assert_allclose(log.action[i], log.action[i - 1])
    assert any("the last action was held" in e["message"] for e in log.events)


def test_a_lost_camera_stops_the_print_safely(env, static_cal, tmp_path):
    bed, cal = static_cal
    loop, _ = _loop(env, bed, cal, camera_url="virtual://?width=320&height=240&lost_after=4")
    driver = PrinterDriver.open("fake://", boot_wait_s=0)
    session = PrintSession(PrinterProfile(), env, 0, None, camera=loop)
    with pytest.raises(ControlFault, match="the camera was lost"):
        session.run(driver, session.open_log(str(tmp_path / "p.mcap")))
    assert _left_safe(driver.transport, env)
    log = read_print_log(tmp_path / "p.mcap")
    assert log.complete and log.steps == 4 and log.views.shape[0] == 4  # the last step keeps the view before it
    assert "ControlFault: the camera was lost" in log.summary["error"]
    assert any("view is the last one the camera gave" in e["message"] for e in log.events)


class _SlowCamera:
    """A camera whose frames arrive `delay_s` after they are asked for (fresh, but late)."""

    def __init__(self, inner, delay_s):
        self.inner, self.delay_s, self.name = inner, delay_s, "slow camera"

    def read(self):
        time.sleep(self.delay_s)
        return self.inner.read()

    def close(self):
        pass


def test_commands_that_miss_their_deadline_are_counted_then_stop_the_print(env, static_cal, tmp_path):
    bed, cal = static_cal
    inner = virtual_camera_from_url("virtual://?width=320&height=240", bed)
    loop, _ = _loop(env, bed, cal, camera=_SlowCamera(inner, 0.5), max_missed=2)
    driver = PrinterDriver.open("fake://", boot_wait_s=0)
    session = PrintSession(PrinterProfile(), env, 0, None, camera=loop)
    with pytest.raises(ControlFault, match="3 commands in a row went out after the printer's queued moves"):
        session.run(driver, session.open_log(str(tmp_path / "p.mcap")))
    assert _left_safe(driver.transport, env)
    log = read_print_log(tmp_path / "p.mcap")
    missed = [r["deadline_missed"] for r in log.control]
    assert missed[0] is False and missed[-3:] == [True, True, True]  # the first step starts at rest: no deadline
    assert loop.missed_deadlines == 3


class _InterruptingCamera:
    def __init__(self, inner, at):
        self.inner, self.at, self.n, self.name = inner, at, 0, "camera"

    def read(self):
        self.n += 1
        if self.n == self.at:
            raise KeyboardInterrupt
        return self.inner.read()

    def close(self):
        pass


def test_ctrl_c_in_the_closed_loop_stops_safely(env, static_cal, tmp_path):
    bed, cal = static_cal
    inner = virtual_camera_from_url("virtual://?width=320&height=240", bed)
    loop, _ = _loop(env, bed, cal, camera=_InterruptingCamera(inner, 5))
    driver = PrinterDriver.open("fake://", boot_wait_s=0)
    session = PrintSession(PrinterProfile(), env, 0, None, camera=loop)
    with pytest.raises(KeyboardInterrupt):
        session.run(driver, session.open_log(str(tmp_path / "p.mcap")))
    assert _left_safe(driver.transport, env)
    log = read_print_log(tmp_path / "p.mcap")
    assert log.complete and "KeyboardInterrupt" in log.summary["error"]


def test_loop_rules_are_checked():
    for kwargs, message in [({"rate_hz": 0}, "control rate must be in"), ({"max_stale": -1}, "max_stale must be"),
                            ({"max_frame_age_s": 0}, "max_frame_age_s must be > 0")]:
        with pytest.raises(ValueError, match=message):
            LoopRules(**kwargs)


def test_a_closed_loop_needs_a_policy_or_actions(env):
    with pytest.raises(ValueError, match="needs open-loop actions or a camera loop with a policy"):
        PrintSession(PrinterProfile(), env, 0, None)


# the virtual printer ----------------------------------------------------------------------------------

@pytest.mark.parametrize("url, message", [
    ("sim://", "needs the task whose simulator is the plant"),
    ("sim://?task=Outline-Tiny-v0&gravity=2", "option 'gravity' is unknown"),
    ("sim://?task=Outline-Tiny-v0&flow=lots", "flow='lots': not a float"),
    ("sim://?task=Outline-Tiny-v0&bed_origin=1,2", "bed_origin must be x,y,z"),
    ("sim://?task=No-Such-v0", "sim:// task 'No-Such-v0'"),
    ("sim://?task=Outline-Tiny-v0&halt_after=x", "halt_after='x'"),
])
def test_bad_virtual_printer_urls_are_named(url, message):
    from diwbench.printer.simulated import SimulatedPrinter

    with pytest.raises(ValueError, match=message):
        SimulatedPrinter.from_url(url)


@pytest.mark.slow  # compiles the tiny task's simulator move
def test_the_virtual_printer_lays_ink_where_the_dispenser_was_on(env):
    from diwbench.printer.simulated import SimulatedPrinter

    printer = SimulatedPrinter(env, bed_origin=(10.0, 20.0, 0.0))
    driver = PrinterDriver(printer)
    driver.reset_line_numbers()
    z = env.sim.config.print_height_mm
    driver.move_to((11.0, 22.0, z + 1), 10.0)  # travel, lifted: no ink
    driver.move_to((11.0, 22.0, z), 10.0)
    driver.wait_for_moves()
    assert printer.plant.deposit_mm().max() == 0.0
    driver.send("M42 P4 S255")
    for x in (11.3, 11.6, 11.9, 12.2):
        driver.move_to((x, 22.0, z), 1.0)
    driver.wait_for_moves()
    driver.send("M42 P4 S0")
    driver.move_to((12.2, 22.0, z + 1), 10.0)
    driver.send("G4 P2000")  # let it settle
    h = printer.plant.deposit_mm()
    cell = env.sim.config.cell_mm
    ys, xs = np.nonzero(h > env.coverage_threshold_mm)
    # the bead lies on the bed frame's line y = 2 from x = 1 to 2.2 (printer minus bed_origin), spread
    # by the ink's own flow (a bead's width, 0.3 mm or so)
    assert abs(ys.mean() * cell + cell / 2 - 2.0) < 0.1 and xs.min() * cell > 0.5 and xs.max() * cell < 2.6
    assert len(printer.plant.flow_log) == 4 and printer.plant.moves == 8
    # a printing move the next continues ends at its feed (as the env's steps); the last at rest
    assert printer.plant.nozzle_mm[2] == pytest.approx(z + 1, abs=1e-4)


def _calibrated_virtual_printer(env, url_options=""):
    from diwbench.printer.simulated import SimulatedPrinter

    printer = SimulatedPrinter.from_url(f"sim://?task={TASK}{url_options}") if url_options else SimulatedPrinter(env, task=TASK)
    camera = virtual_camera_from_url("virtual://", printer.plant)
    cal, _ = calibrate_virtual(camera, printer.plant)
    return printer, camera, cal


@pytest.mark.slow
def test_end_to_end_the_virtual_printer_prints_as_the_env_does(env, tmp_path, capsys):
    """Virtual printer on a pseudo-terminal + virtual camera calibrated from its own frames +
    the width-feedback law in closed loop prints slice 0 of Outline-Tiny-v0; the printed
    result is the env's for the same law within the stated tolerance (average offset within
    0.02 mm, mean speed within 0.15 mm/s, each step's speed within 0.5 mm/s after the first
    two, whose views differ most: the virtual printer runs a move once the next is queued, so
    the frame for step t + 1 shows the bead up to step t - 1; and the camera reads the bead's
    width to about a cell, which the width feedback answers with its speed), and the log
    replays and opens in `diwbench mismatch`."""
    import jax

    from diwbench.cli import main
    from diwbench.control.spec import parse_policy
    from diwbench.evaluation.rollout import print_slices
    from diwbench.printer.virtual_port import VirtualPort

    printer, camera, cal = _calibrated_virtual_printer(env)
    assert cal.reprojection_px < 0.5
    policy_fn, _ = parse_policy("width-feedback", env)
    loop = CameraLoop(env, 0, camera, CameraObserver(env, cal), policy_fn,
                      rules=LoopRules(max_frame_age_s=2.0, max_stale=1000, max_missed=100000))
    log_path = str(tmp_path / "virtual.mcap")
    with VirtualPort(printer) as port:  # a real serial device: the driver opens it through pyserial
        driver = PrinterDriver.open(port.path, boot_wait_s=0)
        try:
            session = PrintSession(PrinterProfile(), env, 0, None, camera=loop, policy_name="width-feedback")
            out = session.run(driver, session.open_log(log_path, env_overrides={}))
        finally:
            driver.close()
    assert out["finished"] and out["stop"]["dispenser_off"] and not printer.dispensing
    printer.plant.settle(env.final_settle_s)
    printed = printer.plant.metrics(0)
    res = print_slices(env, policy_fn, [0], jax.random.PRNGKey(0))
    log = read_print_log(log_path)
    assert log.steps == int(res["steps"][0])
    env_speed = np.asarray(res["speed_mm_s"][0][:log.steps])
    seen = (f"average offset {printed['average_offset_mm']:.4f} mm (env {float(res['average_offset_mm'][0]):.4f}); "
            f"mean speed {log.speed_mm_s.mean():.3f} mm/s (env {env_speed.mean():.3f}); speeds {log.speed_mm_s.round(2)} "
            f"(env {env_speed.round(2)})")
    assert abs(printed["average_offset_mm"] - float(res["average_offset_mm"][0])) < 0.02, seen
    assert abs(log.speed_mm_s.mean() - env_speed.mean()) < 0.15, seen
    assert np.abs(log.speed_mm_s[2:] - env_speed[2:]).max() < 0.5, seen
    # the log: views, frames, the control records, the calibration; replays and opens in the mismatch tool
    assert log.views.shape == (log.steps, 84, 84, 3) and log.camera_frames == log.steps and len(log.control) == log.steps
    assert main(["replay", log_path, "--noise", "off", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["max_nozzle_err_mm"] < 1e-3 and rep["max_view_diff"] < 0.1
    assert main(["mismatch", log_path, "--effects", "flow_gain", "--pairs", "0", "--iterations", "1",
                 "--chance", "2", "--no-progress", "--json"]) == 0
    mis = json.loads(capsys.readouterr().out)
    assert mis["steps"] == [log.steps] and mis["located"]["recordings"][0]["steps"] == log.steps
    assert mis["verdict"] in ("none", "named", "unexplained") and mis["settings"]["floor_factor"] == 30.0


@pytest.mark.slow
def test_a_virtual_printer_that_halts_mid_print_is_reported_honestly(tmp_path, capsys):
    """Fault injection from the virtual printer's URL through the print command: the firmware
    halts (kill) at its 40th command; the command says the dispenser could not be confirmed
    off, closes the log with the reason, and exits 1."""
    from diwbench.cli import main

    cal = tmp_path / "cam.json"
    assert main(["camera", "calibrate", "--task", TASK, "--virtual", "virtual://?width=320&height=240",
                 "--out", str(cal)]) == 0
    code = main(["print", "--task", TASK, "--port", f"sim://?task={TASK}&halt_after=40", "--camera",
                 "virtual://?width=320&height=240", "--calibration", str(cal), "--policy", "width-feedback",
                 "--max-frame-age-ms", "2000", "--max-missed", "1000", "--log", str(tmp_path / "p.mcap"),
                 "--no-progress", "--json", str(tmp_path / "out.json")])
    out = json.loads((tmp_path / "out.json").read_text())
    assert code == 1 and out["connected"] and not out["finished"]
    assert "halted" in out["error"] and "could NOT be confirmed off" in out["message"]
    log = read_print_log(tmp_path / "p.mcap")
    assert log.complete and "halted" in log.summary["error"] and log.gcode
    assert any(g["name"] == "host" for g in log.gcode) and any("kill() called" in g["message"] for g in log.gcode)
    assert log.steps == len(log.control) and log.views.shape[0] == log.steps


@pytest.mark.slow  # compiles the default policy network
def test_the_latency_benchmark_reports_each_stage(tmp_path):
    """`diwbench bench closed-loop` times every stage of a step and the chain end to end; the
    chain is no shorter than its stages and the default network is the baseline's architecture."""
    from diwbench.cli import main

    out = tmp_path / "bench.json"
    assert main(["bench", "closed-loop", "--task", TASK, "--steps", "20", "--warmup", "2",
                 "--camera-url", "virtual://?width=320&height=240", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    stages = d["stages"]
    assert set(stages) == {"rectify", "ink", "observe", "policy", "command", "total"}
    parts = sum(stages[k]["mean_ms"] for k in ("rectify", "ink", "observe", "policy", "command"))
    assert parts <= stages["total"]["mean_ms"] * 1.001 + 0.01 and stages["policy"]["mean_ms"] > 0
    assert d["frame_to_command_p99_ms"] == stages["total"]["p99_ms"] and d["target_p99_ms"] == 50.0
    assert d["camera"] == {"url": "virtual://?width=320&height=240", "width": 320, "height": 240}


def test_the_default_policy_network_is_the_baselines_architecture(env):
    """The benchmark's network has the baseline's layers (a mutation of a layer size shows here)."""
    import jax

    from diwbench.bench.closed_loop import default_policy_network

    fn = default_policy_network(env)
    obs = {k: np.zeros((1, *v), np.float32) for k, v in env.observation_size.items()}
    jaxpr = jax.make_jaxpr(fn)(obs, jax.random.PRNGKey(0))
    convs = [e for e in jaxpr.jaxpr.eqns if e.primitive.name == "conv_general_dilated"]
    assert [tuple(c.outvars[0].aval.shape[1:]) for c in convs] in ([(32, 20, 20), (64, 9, 9), (64, 7, 7)],
                                                                   [(20, 20, 32), (9, 9, 64), (7, 7, 64)])
    dots = [e for e in jaxpr.jaxpr.eqns if e.primitive.name == "dot_general"]
    assert dots[0].outvars[0].aval.shape[-1] == 512


def test_the_example_log_of_the_virtual_printer_opens_as_foxglove_reads_it():
    """logs/'s closed-loop example: labelled a virtual printer's, small, whole, and every
    message holds to its registered schema and, for a Foxglove type, to Foxglove's own (the
    camera frames and bed images are foxglove.CompressedImage); its frames decode."""
    from pathlib import Path

    import cv2
    import jsonschema
    from mcap.reader import make_reader

    path = Path(__file__).parent.parent / "logs" / "virtual-printer-outline-tiny-slice0-width-feedback.mcap"
    assert path.stat().st_size < 300_000
    log = read_print_log(path)
    assert log.complete and log.source == "printer" and log.summary["finished"]
    assert "virtual printer" in log.metadata["virtual_printer"]["note"] and log.metadata["profile"]["port"].startswith("sim://")
    assert log.views.shape == (log.steps, 84, 84, 3) and len(log.control) == log.steps and log.gcode
    official = {n: json.loads((Path(__file__).parent / "data" / "foxglove_schemas" / f"{n}.json").read_text())
                for n in ("CompressedImage", "FrameTransform", "Log")}
    seen = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            msg = json.loads(message.data)
            jsonschema.validate(msg, json.loads(schema.data))
            if schema.name.startswith("foxglove."):
                jsonschema.Draft202012Validator(official[schema.name.split(".", 1)[1]]).validate(msg)
            if channel.topic in ("/camera/image", "/camera/bed"):
                import base64

                img = cv2.imdecode(np.frombuffer(base64.b64decode(msg["data"]), np.uint8), cv2.IMREAD_COLOR)
                assert img is not None and img.shape[2] == 3
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    assert seen["/camera/image"] == seen["/camera/bed"] == log.camera_frames > 0
    assert seen["/diw/control"] == seen["/diw/view"] == log.steps


def test_an_open_loop_print_with_a_camera_logs_what_it_saw(env, static_cal, tmp_path):
    """The path planner's actions, the camera only watching: the commands are the planner's,
    and the log gets the frames and the views a printer log had none of."""
    from diwbench.cli.print_cmd import open_loop_actions

    bed, cal = static_cal
    actions, info = open_loop_actions("baseline", env)
    loop = CameraLoop(env, 0, virtual_camera_from_url("virtual://?width=320&height=240", bed), CameraObserver(env, cal),
                      None, rules=LoopRules(max_frame_age_s=2.0))
    driver = PrinterDriver.open("fake://", boot_wait_s=0)
    session = PrintSession(PrinterProfile(), env, 0, actions, camera=loop, max_steps=5)
    session.run(driver, session.open_log(str(tmp_path / "p.mcap")))
    feeds = [m.feed_mm_s for m in driver.transport.moves if m.dispensing]
    assert np.allclose(feeds, info["speed_mm_s"], atol=0.01)
    log = read_print_log(tmp_path / "p.mcap")
    assert log.views.shape == (5, 84, 84, 3) and log.camera_frames == 5
    assert log.metadata["control_rules"]["closed_loop"] is False
