"""The mismatch tool's blind test: an independent printer model (its own motion, ink and camera,
never the simulator's), cases drawn from a seed with sealed answers, and the scorer; a small
version of `diwbench bench mismatch` run end to end."""

import ast
import json
from pathlib import Path

import numpy as np
import pytest

from diwbench.mismatch.blind import cases as cases_lib
from diwbench.mismatch.blind.printer import BlindPrinter, Truth

ROOT = Path(__file__).resolve().parents[1]
SIMULATOR = ("diwbench.sim", "diwbench.envs.print_env", "diwbench.envs.effects", "diwbench.envs.observation",
             "diwbench.mismatch.replay", "diwbench.mismatch.render", "mujoco")


def test_the_printer_model_imports_nothing_of_the_simulator():
    """Its motion, ink and camera are its own: the module imports none of the simulator's, the
    env's step, effects or view (the task's plan, diwbench.envs.route, and the log writer it may)."""
    for name in ("printer.py", "cases.py"):
        tree = ast.parse((ROOT / "diwbench" / "mismatch" / "blind" / name).read_text())
        mods = [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]
        mods += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        assert not [m for m in mods if m.startswith(SIMULATOR)], (name, mods)


def test_the_composition_covers_the_issue(tmp_path):
    comp = cases_lib.composition("full")
    cats = [c[0] for c in comp]
    assert len(comp) >= 40 and cats.count("null") >= 5 and {c[2] for c in comp} == {"outline", "infill"}
    from diwbench.mismatch.library import LIBRARY

    assert {c[1][0] for c in comp if c[0] == "single"} == set(LIBRARY)
    assert cats.count("pair") >= 5 and {c[1][0] for c in comp if c[0] == "outside"} == set(cases_lib.OUTSIDE)
    a, b = cases_lib.draw_cases(5), cases_lib.draw_cases(5)
    assert [c.answer() for c in a] == [c.answer() for c in b]  # a seed draws the same cases
    assert [c.answer() for c in a] != [c.answer() for c in cases_lib.draw_cases(6)]
    assert len({c.case_id for c in a}) == len(a)
    with pytest.raises(ValueError, match="composition must be 'full' or 'quick'"):
        cases_lib.composition("all")


@pytest.fixture(scope="module")
def printed(tmp_path_factory):
    out = tmp_path_factory.mktemp("blind")
    cases = cases_lib.draw_cases(3, "quick")
    paths = cases_lib.write_cases(cases, out / "logs", out / "sealed" / "answers.json")
    return out, cases, paths


def test_answers_are_sealed_apart_from_the_logs(printed):
    from diwbench.recording import read_print_log

    out, cases, paths = printed
    assert sorted(p.name for p in (out / "logs").iterdir()) == sorted([f"{c.case_id}.mcap" for c in cases] +
                                                                        [cases_lib.SEALS_FILE])
    answers = cases_lib.open_answers(out / "sealed" / "answers.json", out / "logs")
    assert {k: v["category"] for k, v in answers.items()} == {c.case_id: c.category for c in cases}
    log = read_print_log(paths[0])
    assert log.source == "printer" and not np.isfinite(log.flow_factor).any()
    text = json.dumps(log.metadata)
    for c in cases:  # nothing in a log tells its answer
        assert c.category not in text and all(e not in text for e in c.effects)
    sealed = json.loads((out / "sealed" / "answers.json").read_text())
    case_id = cases[1].case_id
    sealed[case_id]["answer"]["params"] = {"flow_gain": 1.0}
    (out / "sealed" / "tampered.json").write_text(json.dumps(sealed))
    with pytest.raises(ValueError, match=f"the answer of {case_id} does not match its seal"):
        cases_lib.open_answers(out / "sealed" / "tampered.json", out / "logs")
    with pytest.raises(ValueError, match="must not lie in the logs folder"):
        cases_lib.write_cases(cases[:1], out / "logs", out / "logs" / "answers.json")


def test_a_fresh_run_prints_its_cases_anew_over_an_earlier_one(tmp_path):
    """write_cases (`diwbench bench mismatch` without --resume) replaces an earlier run's logs in
    its folder, the benchmark's own outputs; a printer model's log is otherwise never written over."""
    from diwbench.recording import LogExistsError, read_print_log

    cases = cases_lib.draw_cases(3, "quick")[:1]
    first = cases_lib.write_cases(cases, tmp_path / "logs", tmp_path / "sealed" / "answers.json")
    assert cases_lib.write_cases(cases, tmp_path / "logs", tmp_path / "sealed" / "answers.json") == first
    assert read_print_log(first[0]).complete
    assert set(cases_lib.open_answers(tmp_path / "sealed" / "answers.json", tmp_path / "logs")) == {cases[0].case_id}
    c = cases[0]
    with pytest.raises(LogExistsError):
        BlindPrinter(c.task).write(first[0], slice_index=c.slice_index, actions=c.actions, truth=c.truth, seed=c.seed)


def test_the_printer_prints_without_the_simulator(monkeypatch):
    """A print with the simulator's move, substep and the env's step and view made to fail runs
    all the same, on the env's clock (same acceleration limit, same plan)."""
    from diwbench.envs import observation
    from diwbench.envs.print_env import PrintEnv
    from diwbench.sim.simulator import Simulator

    def fail(*a, **k):
        raise AssertionError("the printer model called the simulator")

    printer = BlindPrinter("Outline-Tiny-v0")
    for obj, name in ((Simulator, "move"), (Simulator, "substep"), (PrintEnv, "_step"), (PrintEnv, "step")):
        monkeypatch.setattr(obj, name, fail)
    monkeypatch.setattr(observation, "insitu_view", fail)
    a = np.array([[2.0 * (1.2159 - 0.2) / 1.8 - 1.0, 0.0]] * 60)
    res = printer.print(0, a, Truth(), seed=0)
    assert 20 <= len(res["time_s"]) <= 30 and res["done"][-1]
    assert res["time_s"][0] == pytest.approx(0.7937, abs=2e-3)  # from rest over 0.315 mm at 1 mm/s^2
    assert res["view"].shape[1:] == (84, 84, 3) and res["view"].dtype == np.uint8


def test_the_printers_effects_do_what_they_say():
    printer = BlindPrinter("Infill-Tiny-v0")
    a = np.array([[0.1, 0.0]] * 120)
    vol = {}
    for name, truth in (("nominal", Truth()), ("gain", Truth({"flow_gain": 1.3})), ("lag", Truth({"pressure_lag_s": 1.0})),
                        ("bias", Truth({"camera_bias": 0.1})), ("evaporation", Truth({"evaporation_per_s": 0.05}))):
        res = printer.print(1, a, truth, seed=4)
        vol[name] = res["height_mm"].sum() * printer.cell ** 2
        vol[name + "_view"] = res["view"]
    assert vol["gain"] / vol["nominal"] == pytest.approx(1.3, rel=0.02)
    assert 0.6 < vol["lag"] / vol["nominal"] < 0.97 and vol["evaporation"] < 0.8 * vol["nominal"]
    assert vol["bias_view"][0, 0, 0, 0] == 26 and vol["nominal_view"][0, 0, 0, 0] == 0  # the empty bed reads the bias
    backlash = BlindPrinter("Outline-Tiny-v0").print(0, a, Truth({"backlash_mm": 0.1}), seed=4)
    plain = BlindPrinter("Outline-Tiny-v0").print(0, a, Truth(), seed=4)
    assert np.abs(backlash["view"][..., 0].astype(int) - plain["view"][..., 0]).sum() > 0
    np.testing.assert_array_equal(backlash["nozzle_mm"], plain["nozzle_mm"])  # the log holds the command


def test_the_scorer_counts_what_it_should():
    from diwbench.mismatch.blind.score import score

    answers = {
        "c0": {"category": "null", "effects": [], "params": {}, "outside": {}, "task": "t"},
        "c1": {"category": "single", "effects": ["flow_gain"], "params": {"flow_gain": 1.3}, "outside": {}, "task": "t"},
        "c2": {"category": "pair", "effects": ["ooze", "pressure_lag"], "params": {"ooze_mm3": 0.05, "pressure_lag_s": 1.0},
               "outside": {}, "task": "t"},
        "c3": {"category": "outside", "effects": ["clog"], "params": {}, "outside": {"clog_step": 5}, "task": "t"},
    }
    results = {
        "c0": {"verdict": "none", "named": [], "wall_s": 1.0},
        "c1": {"verdict": "named", "named": ["flow_gain"], "model": {"params": {"flow_gain": 1.25}, "ci": {"flow_gain": 0.02}},
               "wall_s": 2.0},
        "c2": {"verdict": "named", "named": ["pressure_lag"], "model": {"params": {"pressure_lag_s": 1.0}, "ci": {}},
               "wall_s": 3.0},
        "c3": {"verdict": "named", "named": ["flow_drift"], "wall_s": 4.0},
    }
    s = score(answers, results)
    assert s["null"]["false_discoveries"] == 0 and s["library"]["right_name"] == 1 and s["library"]["cases"] == 2
    p = s["per_case"][1]["params"][0]
    assert p["relative_error"] == pytest.approx(0.05 / 0.3) and not p["within_tolerance"] and not p["inside_interval"]
    assert s["outside"]["named"] == 1 and not s["targets_met"]["outside_never_named"]
    assert s["confusion"]["outside"] == {"flow_drift": 1} and s["confusion"]["ooze + pressure_lag"] == {"pressure_lag": 1}
    assert s["wall_s"]["total"] == 10.0
    assert s["errors"]["count"] == 0 and s["targets_met"]["no_errors"]


def test_a_case_the_tool_failed_on_is_counted_and_shown(tmp_path, capsys):
    """A case whose run raised is an error, counted and named in the score and its tables (no
    target is met by a run that did not happen: parameters of no right name are not 'met')."""
    from diwbench.mismatch.blind.score import main, score, to_markdown

    answers = {"c0": {"category": "null", "effects": [], "params": {}, "outside": {}, "task": "Outline-Tiny-v0"},
               "c1": {"category": "single", "effects": ["flow_gain"], "params": {"flow_gain": 1.3}, "outside": {},
                      "task": "Infill-Tiny-v0"}}
    s = score(answers, {"c0": {"verdict": "none", "named": [], "wall_s": 1.0}, "c1": {"error": "TypeError: boom"}})
    assert s["errors"] == {"count": 1, "cases": ["c1"]} and not s["targets_met"]["no_errors"]
    assert s["per_case"][1]["verdict"] == "error" and not s["targets_met"]["parameters"]
    md = to_markdown(s)
    assert "| every case run | 1 failed: c1 | no |" in md and "| c1 | infill | flow_gain | error |  |  |" in md
    (tmp_path / "score.json").write_text(json.dumps(s))
    assert main([str(tmp_path / "score.json")]) == 0 and "| truth \\ verdict | none | error |" in capsys.readouterr().out
    (tmp_path / "bad.json").write_text("{}")
    assert main([str(tmp_path / "bad.json")]) == 2 and "not a score" in capsys.readouterr().err


@pytest.mark.slow
def test_the_small_blind_benchmark(tmp_path, capsys):
    """`diwbench bench mismatch --cases quick`: a print with no effect, one with a flow gain on
    infill and one with vignetting (outside the library), from their sealed logs: no false
    discovery, the gain named and fitted, the vignetting not named."""
    from diwbench.cli import main

    assert main(["bench", "mismatch", "--cases", "quick", "--references", "0", "--out", str(tmp_path / "b"), "--no-progress",
                 "--json", str(tmp_path / "score.json")]) == 0
    s = json.loads((tmp_path / "score.json").read_text())
    assert s["cases"] == 3 and s["null"]["false_discoveries"] == 0 and s["outside"]["named"] == 0
    assert s["library"]["right_name"] == 1, s["per_case"]
    params = [p for c in s["per_case"] for p in c.get("params", [])]
    assert params and all(p["within_tolerance"] or p["inside_interval"] for p in params), params
    assert set(s["confusion"]) == {"none", "flow_gain", "outside"}
    # --resume keeps what was done: no case is run again
    assert main(["bench", "mismatch", "--cases", "quick", "--references", "0", "--out", str(tmp_path / "b"), "--no-progress", "--resume",
                 "--json", str(tmp_path / "again.json")]) == 0
    again = json.loads((tmp_path / "again.json").read_text())
    assert [c["verdict"] for c in again["per_case"]] == [c["verdict"] for c in s["per_case"]]
    assert again["generation_s"] < 1.0
    # ... and does not mix in results of other tool options: refused, naming the stamp
    capsys.readouterr()
    assert main(["bench", "mismatch", "--cases", "quick", "--references", "0", "--out", str(tmp_path / "b"), "--no-progress", "--resume",
                 "--floor-factor", "2"]) == 2
    assert "tool options" in capsys.readouterr().err
