"""studies/ablations.py on synthetic submission records: the Table-1 comparison, its pairing
checks and the listed commands."""

from __future__ import annotations

import json
import shlex

import numpy as np
import pytest

from diwbench.benchmark.submission import FORMAT, VERSION
from studies import ablations

DRAWS, SLICES = 3, 12


def _record(name: str, improvement: np.ndarray, reference: np.ndarray, overrides=None) -> dict:
    """A `diwbench evaluate --suite` record, the fields `table` reads: improvement (draws, slices) mm."""
    return {"format": FORMAT, "version": VERSION, "policy": {"spec": f"runs/ablations/{name}/policy.tar.gz"},
            "task": {"id": "Outline-Noisy-v1", "env_overrides": overrides or {}},
            "suite": {"id": "procedural-heldout", "name": "procedural-heldout"}, "draws": list(range(DRAWS)),
            "score": {"score": float(improvement.mean())},
            "slices": [{"id": f"s{i}", "digest": f"{i:016x}", "improvement_mm": improvement[:, i].tolist(),
                        "reference_offset_mm": reference[:, i].tolist(),
                        "policy_offset_mm": (reference - improvement)[:, i].tolist()} for i in range(SLICES)]}


@pytest.fixture
def records(tmp_path):
    rng = np.random.default_rng(1)
    reference = 0.1 + rng.normal(0.0, 0.01, (DRAWS, SLICES))
    full = 0.0097 + rng.normal(0.0, 0.003, (DRAWS, SLICES))
    means = {"full": 0.0, "no-path": -0.0013, "no-target": -0.0025, "no-bed": -0.0040}
    files = {}
    for name, lead in means.items():
        imp = full + lead + (0 if name == "full" else rng.normal(0.0, 0.001, (DRAWS, SLICES)))
        over = {} if name == "full" else {"hide_views": [name[3:]]}
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(_record(name, imp, reference, over)))
        files[name] = str(path)
    return files


def test_the_table_pairs_the_records_and_corrects_for_the_family(records, tmp_path, capsys):
    md = tmp_path / "table.md"
    out = tmp_path / "table.json"
    argv = ["table", "--part", "observation", *[f"{k}={v}" for k, v in records.items()], "--json", str(out),
            "--markdown", str(md)]
    assert ablations.main(argv) == 0
    assert capsys.readouterr().out == md.read_text()  # the markdown on stdout too, the JSON in its file
    table = json.loads(out.read_text())
    assert table["m"] == 3 and table["n"] == SLICES and table["unit"] == "slices" and table["planner_prints_match"]
    rows = {r["name"]: r for r in table["rows"]}
    assert [r["paper"] for r in table["rows"]] == [9.7, 8.4, 7.2, 5.7]
    assert rows["no-bed"]["env_overrides"] == {"hide_views": ["bed"]}
    # the means and the tests, recomputed from the records by hand (per slice: the mean over draws)
    from scipy import stats

    from diwbench.evaluation.stats import holm

    per_slice = {k: np.array([s["improvement_mm"] for s in json.load(open(v))["slices"]]).mean(axis=1)
                 for k, v in records.items()}
    p = []
    for name in ("no-path", "no-target", "no-bed"):
        assert rows[name]["mean_mm"] == pytest.approx(per_slice[name].mean())
        assert rows[name]["std_mm"] == pytest.approx(per_slice[name].std(ddof=1))
        p.append(stats.ttest_rel(per_slice["full"], per_slice[name]).pvalue)
        assert rows[name]["p"] == pytest.approx(p[-1])
    assert [rows[n]["p_holm"] for n in ("no-path", "no-target", "no-bed")] == pytest.approx(holm(p)["p_adjusted"])
    assert rows["no-bed"]["reject"]
    text = md.read_text()
    assert "| configuration | mean (um) |" in text and "| no-bed |" in text and "Holm-corrected over 3" in text
    # per print: 36 paired units
    assert ablations.main(["table", *[f"{k}={v}" for k, v in records.items()], "--unit", "prints", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n"] == DRAWS * SLICES


def test_records_that_do_not_pair_are_refused(records, tmp_path, capsys):
    other = json.load(open(records["no-bed"]))
    other["draws"] = [0, 1, 5]
    (tmp_path / "other.json").write_text(json.dumps(other))
    assert ablations.main(["table", f"full={records['full']}", f"no-bed={tmp_path / 'other.json'}"]) == 2
    assert "differs from" in capsys.readouterr().err
    other = json.load(open(records["no-bed"]))
    other["slices"] = other["slices"][:-1]
    (tmp_path / "short.json").write_text(json.dumps(other))
    with pytest.raises(ValueError, match=r"in its slices: .*\(12 slices vs 11 slices\)"):
        ablations.load_configuration_records({"full": records["full"], "no-bed": str(tmp_path / "short.json")})
    with pytest.raises(ValueError, match="full: 'all' is not one of the configurations"):
        ablations.ablation_table(ablations.load_configuration_records(records), full="all")
    assert ablations.main(["table", f"full={records['full']}", f"full={records['no-bed']}"]) == 2


def test_a_planner_mismatch_is_reported(records, tmp_path):
    other = json.load(open(records["no-bed"]))
    for s in other["slices"]:
        s["reference_offset_mm"] = [v + 0.001 for v in s["reference_offset_mm"]]
    (tmp_path / "other.json").write_text(json.dumps(other))
    table = ablations.ablation_table(ablations.load_configuration_records(
        {"full": records["full"], "no-bed": str(tmp_path / "other.json")}))
    assert not table["planner_prints_match"] and table["planner_prints_max_difference_mm"] == pytest.approx(0.001)
    assert "The planner's prints differ" in ablations.markdown(table)


def test_the_commands_train_export_and_evaluate_each_configuration(capsys):
    rows = ablations.commands("all")
    assert [r["name"] for r in rows] == ["full", "no-path", "no-target", "no-bed", "velocity-only", "displacement-only"]
    by = {r["name"]: r for r in rows}
    from baselines.brax_ppo.cli import parse_args
    from diwbench.registry import parse_override

    for r in rows:
        _, args = parse_args(shlex.split(r["train"])[3:])  # after "python -m baselines.brax_ppo"
        assert args.task == "Outline-Noisy-v1" and args.num_timesteps == 4_000_000 and args.out == r["run"]
        assert set(r["evaluate"]) == {"procedural-heldout", "thingi10k"}
        assert f"--policy {r['bundle']}" in r["evaluate"]["thingi10k"]
        assert r["export"].endswith(f"--out {r['bundle']}")
    assert dict(parse_args(shlex.split(by["no-bed"]["train"])[3:])[1].env) == {"hide_views": ["bed"]}
    assert parse_override(shlex.split(by["no-path"]["train"])[-1]) == ("hide_views", ["path"])
    assert parse_args(shlex.split(by["displacement-only"]["train"])[3:])[1].action_scale == (0.0, 1.0)
    assert parse_args(shlex.split(by["velocity-only"]["train"])[3:])[1].action_scale == (1.0, 0.0)
    assert parse_args(shlex.split(by["full"]["train"])[3:])[1].action_scale is None
    assert [r["name"] for r in ablations.commands("action")] == ["full", "velocity-only", "displacement-only"]
    assert ablations.main(["commands", "--part", "observation", "--suites", "thingi10k"]) == 0
    text = capsys.readouterr().out
    assert "# no-bed:" in text and "--env 'hide_views=[\"bed\"]'" in text and "procedural-heldout" not in text
    with pytest.raises(ValueError, match="part must be one of"):
        ablations.commands("rewards")


@pytest.mark.slow
def test_histograms_of_exemplar_slices(tmp_path):
    """Two tiny slices printed by the planner and a constant-speed controller: per slice both
    distributions, and the figure."""
    out = ablations.exemplar_histograms("Outline-Tiny-v0", "constant:1.6,0", [0, 1], split="all",
                                        png=str(tmp_path / "h.png"), progress=False)
    assert [r["slice_index"] for r in out["slices"]] == [0, 1]
    for r in out["slices"]:
        assert r["planner"]["n"] > 10 and np.isfinite(r["policy"]["std_um"])
        assert r["policy"]["mean_um"] < r["planner"]["mean_um"]  # faster: a narrower bead
    assert (tmp_path / "h.png").stat().st_size > 5_000
    with pytest.raises(ValueError, match="slices must be distinct indices"):
        ablations.exemplar_histograms("Outline-Tiny-v0", "baseline", [9], split="all", progress=False)
