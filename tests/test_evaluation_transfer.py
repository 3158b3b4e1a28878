"""The transfer table of the materials and reward studies (diwbench.evaluation.transfer,
studies/materials.py, studies/rewards.py): the three inks' tasks, which overrides a policy
brings to another ink, the markdown, and (slow) a 3 x 3 table of built-in controllers on the
CPU-sized inks' tasks."""

from __future__ import annotations

import json

import numpy as np
import pytest

import diwbench
from diwbench.evaluation.transfer import MATERIAL_TASKS, column_label, markdown, policy_overrides
from diwbench.registry import spec

TINY = "Outline-Tiny-Noisy-v0"
INKS = ("low", "medium", "high")


@pytest.mark.parametrize("family", sorted(MATERIAL_TASKS))
def test_the_three_inks_tasks_differ_in_their_ink_alone(family):
    specs = [spec(t) for t in MATERIAL_TASKS[family]]
    assert [s.get("material", "medium") for s in specs] == list(INKS)
    assert all(s["task"] == family.split("-")[0] and s["noise"] > 0 for s in specs)
    if family != "outline-tiny":  # the leaderboard's tasks
        assert all(s["noise"] == 1.72 and s["score"] == "average_offset_mm" for s in specs)
    rest = [{k: v for k, v in s.items() if k not in ("id", "description", "material")} for s in specs]
    assert rest[0] == rest[1] == rest[2]


def test_a_checkpoint_brings_its_observation_options_to_another_ink_but_not_its_ink_or_reward(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    trained = {"material": "low", "reward": "delayed", "observe_action": True, "action_history": 4, "split": "train"}
    (run / "config.json").write_text(json.dumps({"hyperparameters": {"env_overrides": trained}}))
    kept, dropped = policy_overrides(str(run))
    assert kept == {"observe_action": True, "action_history": 4}
    assert dropped == {"material": "low", "reward": "delayed"}
    assert policy_overrides("width-integral") == ({"observe_action": True}, {})
    assert policy_overrides("baseline") == ({}, {})
    assert column_label("T-v0", {"material": "low"}) == "T-v0 material=low" and column_label("T-v0", None) == "T-v0"


def _cell(p_off, ref_off, under, over, score):
    a = {"mean_policy": p_off, "mean_reference": ref_off, "score": ref_off - p_off,
         "t_test_slices": {"p_one_sided": 0.03}}
    return {"average_offset": a, "under_mm": {"policy": under}, "over_mm": {"policy": over},
            "whole_bed_score": {"policy": score}, "finished": 1.0}


def test_the_markdown_has_a_row_per_policy_and_a_column_per_task():
    ref = {"mean": {"average_offset_mm": 0.2, "under_mm": 0.1, "over_mm": 0.1}}
    table = {"columns": [{"label": "A", "family": "outline", "reference": ref},
                         {"label": "B", "family": "outline", "reference": ref}],
             "policies": [{"name": "runs/x", "trained_on": "A"}, {"name": "baseline"}],
             "cells": [[_cell(0.15, 0.2, 0.05, 0.1, 3.0), _cell(0.3, 0.2, 0.25, 0.05, 1.0)],
                       [_cell(0.2, 0.2, 0.1, 0.1, 2.0), _cell(0.2, 0.2, 0.1, 0.1, 2.0)]],
             "n_slices": 4, "draws": [0, 1], "split": "held_out"}
    text = markdown(table)
    rows = [r for r in text.splitlines() if r.startswith("|")]
    assert rows[0] == "| policy | A | B |" and len(rows) == 5
    assert rows[2].startswith("| path planner (each task's own) | 0.2000; under 0.1000 / over 0.1000")
    assert "| `runs/x` (trained on A) | 0.1500 (+0.0500, p 0.03); under 0.0500 / over 0.1000 |" in text
    assert "0.3000 (-0.1000, p 0.03); under 0.2500 / over 0.0500" in text
    assert "4 slices x 2 flow-noise draws of the held_out split" in text


def test_the_study_commands_refuse_bad_columns(capsys):
    from studies import materials, rewards

    assert materials.main(["--policy", "baseline", "--task", "A-v0", "--task", "B-v0", "--materials", "low"]) == 2
    assert "give exactly one --task" in capsys.readouterr().err
    assert rewards.main(["--policy", "baseline", "--task", "Nope-v9"]) == 2
    assert "unknown task id 'Nope-v9'" in capsys.readouterr().err


def test_the_materials_columns_are_the_inks_tasks_or_one_task_with_each_ink():
    from studies import materials

    def cols(*argv):
        return materials.columns(materials.build_parser().parse_args(["--policy", "baseline", *argv]))

    assert cols() == (list(MATERIAL_TASKS["outline"]), None)
    assert cols("--family", "outline-tiny") == (list(MATERIAL_TASKS["outline-tiny"]), None)
    assert cols("--task", "A-v0", "--task", "B-v0") == (["A-v0", "B-v0"], None)
    assert cols("--task", "A-v0", "--materials", "low,high") == (["A-v0"] * 2, [{"material": "low"}, {"material": "high"}])
    assert [spec(t).get("material", "medium") for t in MATERIAL_TASKS["outline-tiny"]] == list(INKS)


@pytest.fixture
def tiny_ink_calibrations(tmp_path, monkeypatch):
    """Planner calibrations for the tiny low and high inks' tasks (the shipped file has the
    medium ink's): stand-ins at the medium ink's speed, enough for the planner and the
    width-feedback law to print (what is tested is the table, not the calibration)."""
    from diwbench.control import calibration

    monkeypatch.delenv(calibration.ENV_VAR, raising=False)
    speed = calibration.speed_for(diwbench.make(TINY))
    records = {}
    for task in (MATERIAL_TASKS["outline-tiny"][0], MATERIAL_TASKS["outline-tiny"][2]):
        records[task] = {"task_id": task, "speed_mm_s": speed, "signature": calibration.signature(diwbench.make(task))}
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(records))
    monkeypatch.setenv(calibration.ENV_VAR, str(path))
    return speed


@pytest.mark.slow
def test_a_three_by_three_table_of_built_in_controllers_on_the_three_inks(tiny_ink_calibrations, tmp_path, capsys):
    from studies import materials

    out, md = tmp_path / "t.json", tmp_path / "t.md"
    policies = ["baseline", "width-feedback", "constant:2.0,0"]
    argv = [a for p in policies for a in ("--policy", p)]
    assert materials.main([*argv, "--family", "outline-tiny", "--split", "all", "--slices", "1",
                           "--json", str(out), "--md", str(md), "--no-progress"]) == 0
    table = json.loads(out.read_text())
    assert [c["material"] for c in table["columns"]] == list(INKS)
    assert [c["label"] for c in table["columns"]] == list(MATERIAL_TASKS["outline-tiny"])
    assert [p["name"] for p in table["policies"]] == policies and len(table["cells"]) == 3
    assert all(len(row) == 3 for row in table["cells"]) and table["n_slices"] == 1
    for j in range(3):
        ref = table["columns"][j]["reference"]["mean"]
        same, _, fast = (table["cells"][i][j] for i in range(3))
        # the planner against itself: the same prints (paired keys), so a score of exactly 0
        assert same["average_offset"]["score"] == 0.0 and same["average_offset"]["mean_policy"] == ref["average_offset_mm"]
        # 2 mm/s on every ink lays a thinner bead than each ink's planner: more under-deposition
        assert fast["under_mm"]["policy"] > fast["under_mm"]["reference"] + 0.02
        assert fast["finished"] == 1.0
        for c in (same, fast):
            assert np.isfinite(c["whole_bed_score"]["policy"]) and c["dropped_overrides"] == {}
    # the inks differ: the same constant command spreads differently on each
    unders = [table["cells"][2][j]["under_mm"]["policy"] for j in range(3)]
    assert len(set(unders)) == 3
    text = md.read_text()
    assert text in capsys.readouterr().out and text.count("\n| ") == 5  # header rule, planner, 3 policies
