"""diwbench.recording: the MCAP print log (write, read, survive a crash), a simulated print
logged and replayed, and the `diwbench log` / `diwbench replay` / `run --log` commands."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from diwbench.recording import PrintLogError, PrintLogWriter, read_print_log, view_to_uint8

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _write(path, n=6, summary=True, **meta):
    rng = np.random.default_rng(1)
    views = rng.integers(0, 256, (n, 12, 10, 3), dtype=np.uint8)
    with PrintLogWriter(path, source="simulation", task="Outline-Tiny-v0", slice=2, seed=7,
                        env_overrides={"noise": 0.5}, **meta) as log:
        for t in range(n):
            log.write_step(step=t, time_s=0.25 * (t + 1), action=[0.1 * t - 0.3, -0.5], speed_mm_s=0.5 + 0.1 * t,
                           offset_mm=-0.1575, nozzle_mm=[1.0 + t, 2.0, 0.254], done=t == n - 1,
                           flow_factor=1.0 + 0.01 * t, reward=0.001 * t, view=views[t])
        if summary:
            log.write_summary(steps=n, finished=True, average_offset_mm=0.09, under_mm=0.04, over_mm=0.05)
    return views


def test_round_trip_keeps_every_field(tmp_path):
    path = tmp_path / "sub" / "print.mcap"
    views = _write(path, n=6)
    log = read_print_log(path)
    assert log.complete and log.truncated is None and log.steps == 6
    assert log.metadata["source"] == "simulation" and log.metadata["task"] == "Outline-Tiny-v0"
    assert log.metadata["slice"] == 2 and log.metadata["seed"] == 7 and log.metadata["env_overrides"] == {"noise": 0.5}
    assert log.metadata["format_version"] == "1" and log.metadata["units"]["length"] == "mm"
    np.testing.assert_array_equal(log.views, views)  # PNG is lossless
    np.testing.assert_allclose(log.time_s, 0.25 * np.arange(1, 7))
    np.testing.assert_allclose(log.action[:, 0], 0.1 * np.arange(6) - 0.3)
    np.testing.assert_allclose(log.nozzle_mm[:, 0], 1.0 + np.arange(6))
    np.testing.assert_allclose(log.flow_factor, 1.0 + 0.01 * np.arange(6))
    assert log.done.tolist() == [False] * 5 + [True]
    assert log.summary["average_offset_mm"] == 0.09 and log.summary["finished"] is True
    assert log.action.dtype == np.float64 and log.views.dtype == np.uint8


def test_unknown_flow_and_reward_read_as_nan(tmp_path):
    with PrintLogWriter(tmp_path / "p.mcap", source="printer", task="Outline-v0", slice=0) as log:
        log.write_step(step=0, time_s=0.1, action=[0, 0], speed_mm_s=1.1, offset_mm=0, nozzle_mm=[0, 0, 0.25],
                       done=False)
    log = read_print_log(tmp_path / "p.mcap")
    assert log.source == "printer" and log.views is None and log.summary is None
    assert np.isnan(log.flow_factor).all() and np.isnan(log.reward).all()
    assert not log.describe()["has_flow_factor"]


def test_a_killed_writer_leaves_every_written_step_readable(tmp_path):
    """The writer flushes each step as it is written: a process that dies without closing the
    file (os._exit: no footer, no summary) loses nothing it wrote."""
    path = tmp_path / "killed.mcap"
    code = (f"import numpy as np, os\nfrom diwbench.recording import PrintLogWriter\n"
            f"w = PrintLogWriter({str(path)!r}, source='printer', task='Outline-v0', slice=0)\n"
            f"for t in range(9):\n"
            f"    w.write_step(step=t, time_s=0.1 * (t + 1), action=[0, 0], speed_mm_s=1, offset_mm=0,\n"
            f"                 nozzle_mm=[t, 0, 0.25], done=False, view=np.full((8, 8, 3), t, np.uint8))\n"
            f"os._exit(3)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 3, r.stderr
    log = read_print_log(path)
    assert not log.complete and log.summary is None
    assert log.steps == 9 and log.views[8].max() == 8
    np.testing.assert_allclose(log.nozzle_mm[:, 0], np.arange(9))


def test_a_file_cut_anywhere_reads_a_prefix_of_whole_steps(tmp_path):
    path = tmp_path / "full.mcap"
    _write(path, n=8)
    data = path.read_bytes()
    seen = set()
    for cut in np.linspace(600, len(data) - 1, 25).astype(int):
        part = tmp_path / "cut.mcap"
        part.write_bytes(data[:cut])
        log = read_print_log(part)
        assert not log.complete
        assert log.truncated is not None or log.summary is not None
        assert 0 <= log.steps <= 8
        np.testing.assert_allclose(log.nozzle_mm[:, 0], 1.0 + np.arange(log.steps))
        if log.views is not None:
            assert log.views.shape[0] == log.steps
        seen.add(log.steps)
    assert len(seen) >= 5  # the cuts fall between many different steps


def test_an_exception_in_the_block_closes_the_file_with_the_error(tmp_path):
    path = tmp_path / "err.mcap"
    with pytest.raises(RuntimeError, match="nozzle jam"):
        with PrintLogWriter(path, source="printer", task="Outline-v0", slice=0) as log:
            log.write_step(step=0, time_s=0.1, action=[0, 0], speed_mm_s=1, offset_mm=0, nozzle_mm=[0, 0, 0.25],
                           done=False)
            raise RuntimeError("nozzle jam")
    log = read_print_log(path)
    assert log.complete and log.steps == 1
    assert log.summary["finished"] is False and "RuntimeError: nozzle jam" in log.summary["error"]


@pytest.mark.parametrize("kwargs, message", [
    ({"step": 1}, "step must be 0"),
    ({"time_s": float("nan")}, "time_s must be finite"),
    ({"time_s": -1.0}, "time_s must be >= 0"),
    ({"action": [0.0]}, "action must be 2 finite numbers"),
    ({"nozzle_mm": [0, 0, float("inf")]}, "nozzle_mm must be 3 finite numbers"),
    ({"speed_mm_s": "fast"}, "speed_mm_s must be a number"),
    ({"view": np.zeros((8, 8, 3), np.float32)}, "view must be (H, W, 3) uint8"),
])
def test_bad_steps_are_refused_by_name(tmp_path, kwargs, message):
    step = dict(step=0, time_s=0.1, action=[0, 0], speed_mm_s=1.0, offset_mm=0.0, nozzle_mm=[0, 0, 0.25], done=False)
    step.update(kwargs)
    with PrintLogWriter(tmp_path / "bad.mcap", source="printer") as log:
        with pytest.raises(ValueError) as err:
            log.write_step(**step)
    assert message in str(err.value)


def test_bad_writer_arguments_are_refused(tmp_path):
    with pytest.raises(ValueError, match="source must be one of"):
        PrintLogWriter(tmp_path / "a.mcap", source="camera")
    with PrintLogWriter(tmp_path / "b.mcap", source="printer") as log:
        with pytest.raises(ValueError, match="unknown metrics"):
            log.write_summary(steps=0, finished=False, offset=1.0)


def test_files_that_are_not_print_logs_are_named(tmp_path):
    with pytest.raises(PrintLogError, match="no such file"):
        read_print_log(tmp_path / "none.mcap")
    (tmp_path / "text.mcap").write_text("hello")
    with pytest.raises(PrintLogError, match="text.mcap: not an MCAP file"):
        read_print_log(tmp_path / "text.mcap")
    from mcap.writer import Writer

    with open(tmp_path / "other.mcap", "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        w.finish()
    with pytest.raises(PrintLogError, match="other.mcap: not a diwbench print log"):
        read_print_log(tmp_path / "other.mcap")
    with open(tmp_path / "future.mcap", "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        w.add_metadata("diwbench.print", {"format_version": "99", "source": "printer"})
        w.finish()
    with pytest.raises(PrintLogError, match="format_version '99'"):
        read_print_log(tmp_path / "future.mcap")


def test_view_to_uint8_rounds_and_clips():
    v = np.array([[[0.0, 0.5, 1.0], [-0.2, 1.3, 0.002]]], np.float16)
    np.testing.assert_array_equal(view_to_uint8(v), [[[0, 128, 255], [0, 255, 1]]])


def test_the_example_log_in_logs_reads(capsys):
    from diwbench.cli import main

    path = os.path.join(REPO, "logs", "outline-tiny-noisy-slice0-s3.mcap")
    assert main(["log", path, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["complete"] and info["has_views"] and info["has_flow_factor"]
    assert info["metadata"]["task"] == "Outline-Tiny-Noisy-v0" and info["steps"] == info["summary"]["steps"] > 0


def test_log_command_reports_a_cut_file(tmp_path, capsys):
    from diwbench.cli import main

    _write(tmp_path / "full.mcap", n=4)
    data = (tmp_path / "full.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    assert main(["log", str(tmp_path / "cut.mcap")]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "no MCAP footer" in err
    assert main(["log", str(tmp_path / "none.mcap")]) == 2
    assert "no such file" in " ".join(capsys.readouterr().err.split())


# a simulated print, logged and replayed ------------------------------------------------------

@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    """Outline-Tiny-Noisy-v0 slice 0 by the planner, seed 3, logged through `diwbench run --log`."""
    from diwbench.cli import main

    folder = tmp_path_factory.mktemp("sim_log")
    path = folder / "print.mcap"
    assert main(["run", "--task", "Outline-Tiny-Noisy-v0", "--slice", "0", "--seed", "3", "--log", str(path),
                 "--json", str(folder / "run.json")]) == 0
    return path, json.loads((folder / "run.json").read_text())


@pytest.mark.slow
def test_run_log_holds_the_print(sim_log):
    path, summary = sim_log
    log = read_print_log(path)
    assert log.complete and log.steps == summary["steps"] == summary["log_steps"]
    assert log.summary["average_offset_mm"] == pytest.approx(summary["average_offset_mm"])
    assert log.views.shape == (log.steps, 84, 84, 3)
    assert np.all(np.diff(log.time_s) > 0) and log.done[-1] and not log.done[:-1].any()
    assert np.all((log.speed_mm_s >= 0.2) & (log.speed_mm_s <= 2.0))
    assert log.metadata["seed"] == 3 and log.metadata["episode_key"] == "fold_in(PRNGKey(seed), slice)"
    from diwbench.recording.reader import read_heightfields

    times, grids = read_heightfields(path)  # the deposit at the end, in the env's bed cells
    assert log.heightfields == len(times) >= 1 and times[-1] == pytest.approx(log.time_s[-1])
    assert grids.shape[1:] == (160, 160) and 0.1 < grids[-1].max() < 1.0


def _run_interrupted(tmp_path, after_chunks: int, how: str):
    """`diwbench run --log` of Outline-Tiny-v0 in a fresh process whose log stops after
    `after_chunks` chunks of steps: by os._exit ("kill", nothing closes the file) or by SIGTERM."""
    path = tmp_path / "run.mcap"
    stop = "os._exit(9)" if how == "kill" else "os.kill(os.getpid(), signal.SIGTERM)"
    code = ("import os, signal, sys\n"
            "from diwbench.cli import main\n"
            "from diwbench.recording import simulated\n"
            "orig = simulated.SimulatedLog.on_steps\n"
            "calls = []\n"
            "def on_steps(self, first, fields, state):\n"
            "    orig(self, first, fields, state)\n"
            "    calls.append(first)\n"
            f"    if len(calls) == {after_chunks}:\n"
            f"        {stop}\n"
            "simulated.SimulatedLog.on_steps = on_steps\n"
            f"sys.exit(main(['run', '--task', 'Outline-Tiny-v0', '--slice', '0', '--log', {str(path)!r}]))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=600)
    return r, path


@pytest.mark.slow
def test_run_log_written_as_it_goes_survives_a_kill(tmp_path):
    from diwbench.recording.recover import recover_mcap

    r, path = _run_interrupted(tmp_path, 2, "kill")
    assert r.returncode == 9, r.stderr
    log = read_print_log(path)
    assert not log.complete and log.summary is None
    chunk = log.steps // 2
    assert log.steps == 2 * chunk and chunk >= 2 and log.views.shape[0] == log.steps
    recover_mcap(path, tmp_path / "rec.mcap")
    rec = read_print_log(tmp_path / "rec.mcap")
    assert rec.steps == log.steps and np.array_equal(rec.nozzle_mm, log.nozzle_mm)


@pytest.mark.slow
def test_run_stopped_by_sigterm_closes_its_log_with_a_summary(tmp_path):
    r, path = _run_interrupted(tmp_path, 1, "sigterm")
    assert r.returncode == 143, r.stderr
    err = " ".join(r.stderr.split())
    assert "terminated by SIGTERM" in err and "Traceback" not in err and str(path) in err
    log = read_print_log(path)
    assert log.complete and log.steps > 0 and log.summary["finished"] is False
    assert "terminated by SIGTERM" in log.summary["error"] and log.summary["steps"] == log.steps


@pytest.mark.slow
def test_replay_reproduces_a_simulated_log_and_finds_a_changed_command(sim_log, tmp_path):
    import diwbench
    from diwbench.recording.replay import replay_log, replay_summary

    path, _ = sim_log
    log = read_print_log(path)
    env = diwbench.make(log.metadata["task"], **log.metadata["env_overrides"])
    rep = replay_log(log, env=env)
    s = replay_summary(rep)
    assert s["first_divergence_step"] is None
    assert s["max_nozzle_err_mm"] < 1e-5 and s["max_view_diff"] < 1e-3 and s["max_flow_diff"] < 1e-6
    assert rep["metrics"]["average_offset_mm"] == pytest.approx(log.summary["average_offset_mm"], abs=1e-5)
    # the same log with one command changed from step k on: the replay diverges there, not before
    k = log.steps // 2
    log.action[k:, 1] = 1.0  # the full sideways offset
    rep = replay_log(log, env=env)
    assert rep["first_divergence_step"] == k
    assert rep["nozzle_err_mm"][:k].max() < 1e-5 and rep["nozzle_err_mm"][k] > 0.2


@pytest.mark.slow
def test_replay_command_writes_json_and_png(sim_log, tmp_path):
    from diwbench.cli import main

    path, _ = sim_log
    out = tmp_path / "replay.json"
    assert main(["replay", str(path), "--json", str(out), "--png", str(tmp_path / "replay.png")]) == 0
    s = json.loads(out.read_text())
    assert s["first_divergence_step"] is None and s["steps"] > 0 and s["noise"] == "seed"
    assert (tmp_path / "replay.png").stat().st_size > 20_000


def test_replay_refuses_a_log_without_its_task(tmp_path, capsys):
    from diwbench.cli import main

    with PrintLogWriter(tmp_path / "p.mcap", source="printer") as log:
        log.write_step(step=0, time_s=0.1, action=[0, 0], speed_mm_s=1, offset_mm=0, nozzle_mm=[0, 0, 0.25], done=True)
    assert main(["replay", str(tmp_path / "p.mcap")]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "replay needs the metadata ['task', 'slice']" in err and "Traceback" not in err


# nothing lost, nothing false ------------------------------------------------------------------

def test_a_step_refused_for_its_view_leaves_nothing_behind(tmp_path):
    """The view is checked before anything of the step is written: after the refusal the same
    step can be written again, and the file reads (an orphan step would make it unreadable)."""
    step = dict(time_s=0.1, action=[0, 0], speed_mm_s=1.0, offset_mm=0.0, nozzle_mm=[0, 0, 0.25], done=False)
    with PrintLogWriter(tmp_path / "p.mcap", source="simulation") as log:
        log.write_step(step=0, view=np.zeros((4, 4, 3), np.uint8), **step)
        with pytest.raises(ValueError, match="view must be"):
            log.write_step(step=1, view=np.zeros((4, 4), np.uint8), **step)
        log.write_step(step=1, view=np.ones((4, 4, 3), np.uint8), **step)
    log = read_print_log(tmp_path / "p.mcap")
    assert log.steps == 2 and log.views.shape == (2, 4, 4, 3) and log.views[1].max() == 1


@pytest.mark.parametrize("kwargs, message", [
    ({"done": None}, "done must be true or false"),
    ({"speed_mm_s": None}, "speed_mm_s must be a number"),
    ({"offset_mm": float("nan")}, "offset_mm must be finite"),
    ({"speed_mm_s": True}, "speed_mm_s must be a number"),
    ({"step": 0.0}, "step must be 0"),
    ({"action": "ab"}, "action must be 2 finite numbers"),
])
def test_null_nan_and_wrong_types_in_required_fields_are_refused(tmp_path, kwargs, message):
    step = dict(step=0, time_s=0.1, action=[0, 0], speed_mm_s=1.0, offset_mm=0.0, nozzle_mm=[0, 0, 0.25], done=False)
    step.update(kwargs)
    with PrintLogWriter(tmp_path / "bad.mcap", source="printer") as log:
        with pytest.raises(ValueError) as err:
            log.write_step(**step)
    assert message in str(err.value)
    assert read_print_log(tmp_path / "bad.mcap").steps == 0


def test_unknown_optional_values_may_be_nan_and_are_written_as_null(tmp_path):
    with PrintLogWriter(tmp_path / "p.mcap", source="printer") as log:
        log.write_step(step=0, time_s=0.1, action=[0, 0], speed_mm_s=1, offset_mm=0, nozzle_mm=[0, 0, 0.25],
                       done=False, flow_factor=float("nan"), reward=None)
    assert b"NaN" not in (tmp_path / "p.mcap").read_bytes()  # strict JSON: other readers reject NaN
    assert np.isnan(read_print_log(tmp_path / "p.mcap").flow_factor).all()


def _raw_log(path, step_json: bytes):
    """A print log written without the writer's checks, holding one step message as given."""
    from mcap.writer import Writer

    from diwbench.recording import schema as S

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        w.add_metadata(S.METADATA_NAME, {"format_version": S.FORMAT_VERSION, "source": "printer"})
        sid = w.register_schema(S.STEP_SCHEMA_NAME, S.SCHEMA_ENCODING, S.schema_bytes(S.STEP_SCHEMA))
        cid = w.register_channel(S.STEP_TOPIC, S.MESSAGE_ENCODING, sid)
        w.add_message(cid, log_time=1, data=step_json, publish_time=1, sequence=0)
        w.finish()


@pytest.mark.parametrize("field, value", [
    ("speed_mm_s", "null"), ("time_s", "NaN"), ("offset_mm", "Infinity"), ("nozzle_mm", "[0, null, 0.25]"),
    ("action", "[NaN, 0]"), ("done", "null"), ("speed_mm_s", '"fast"'),
])
def test_a_log_with_null_or_nan_in_a_required_field_is_refused_naming_it(tmp_path, field, value):
    fields = {"step": "0", "time_s": "0.1", "action": "[0, 0]", "speed_mm_s": "1", "offset_mm": "0",
              "nozzle_mm": "[0, 0, 0.25]", "done": "false"}
    fields[field] = value
    text = "{" + ",".join(f'"{k}":{v}' for k, v in fields.items()) + "}"
    _raw_log(tmp_path / "raw.mcap", text.encode())
    with pytest.raises(PrintLogError, match=f"raw.mcap: /diw/step message 0: required field '{field}'"):
        read_print_log(tmp_path / "raw.mcap")


def test_a_log_is_never_written_over(tmp_path):
    from diwbench.recording.writer import LogExistsError

    path = tmp_path / "p.mcap"
    _write(path, n=2)
    before = path.read_bytes()
    with pytest.raises(LogExistsError, match="p.mcap: a file exists there already"):
        PrintLogWriter(path, source="printer")
    assert path.read_bytes() == before
    with PrintLogWriter(path, source="printer", overwrite=True) as log:
        log.write_summary(steps=0, finished=False)
    assert read_print_log(path).steps == 0
    with pytest.raises(LogExistsError, match="is a folder"):
        PrintLogWriter(tmp_path, source="printer", overwrite=True)


def test_default_log_names_differ_within_one_second(tmp_path, monkeypatch):
    import datetime

    from diwbench.recording import writer

    names = set()
    for _ in range(30):
        path = writer.default_log_path("Outline-v0-slice3", tmp_path)
        PrintLogWriter(path, source="printer").close()
        names.add(path)
    assert len(names) == 30
    # a clock that stands still (or a coarse one): a counter keeps the names apart
    fixed = datetime.datetime(2026, 1, 2, 3, 4, 5, 6, tzinfo=datetime.timezone.utc)

    class Frozen(datetime.datetime):
        @classmethod
        def now(cls, tz=None):
            return fixed

    monkeypatch.setattr(writer.datetime, "datetime", Frozen)
    frozen = [writer.default_log_path("a b/c", tmp_path) for _ in range(1)]
    open(frozen[0], "wb").close()
    second = writer.default_log_path("a b/c", tmp_path)
    assert frozen[0].name == "a_b_c-20260102T030405.000006Z.mcap" and second.name.endswith("Z-2.mcap")


def test_run_refuses_to_write_a_log_over_a_file(tmp_path, capsys):
    from diwbench.cli import main

    path = tmp_path / "mine.mcap"
    path.write_bytes(b"a recording of mine")
    rc = main(["run", "--task", "Outline-Tiny-v0", "--slice", "0", "--log", str(path)])
    err = " ".join(capsys.readouterr().err.split())
    assert rc == 2 and "a file exists there already" in err and "--force" in err and "Traceback" not in err
    assert path.read_bytes() == b"a recording of mine"
