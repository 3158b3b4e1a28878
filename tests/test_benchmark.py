"""The benchmark protocol (diwbench/benchmark): suite manifests and their digests, the score's
statistics on numbers with known answers, a submission end to end through a user's
`module:factory` controller (the example of docs/leaderboard.md), the leaderboard's ranking,
and the training guard."""

from __future__ import annotations

import copy
import dataclasses
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from diwbench.benchmark.guard import held_out_slices, refuse_held_out
from diwbench.benchmark.suites import SuiteError, build_suite, freeze_suite, load_suite, suite_names
from diwbench.data.dataset import procedural_dataset, procedural_specs
from diwbench.evaluation import deposition
from diwbench.evaluation.stats import bootstrap_ci, iqm, suite_score
from diwbench.geometry.config import SliceConfig

ROOT = Path(__file__).resolve().parents[1]
TINY_CONFIG = SliceConfig(bed_size_mm=6.0, resolution=160)  # the Tiny tasks' bed


# suites -----------------------------------------------------------------------------------------

def test_the_shipped_suites_load_with_their_hashes():
    assert suite_names() == ["abc", "procedural-heldout", "thingi10k"]
    t = load_suite("thingi10k")
    assert t.source == "paper" and len(t.slices) == 114 and len(t.unbuilt) == 22
    assert all(u["reason"] == "mesh-load" for u in t.unbuilt)
    assert len(load_suite("procedural-heldout").slices) == 19 and len(load_suite("abc").slices) == 48
    assert all(re.fullmatch(r"[0-9a-f]{16}", s.digest) for s in t.slices)


def test_built_slices_are_cached_and_a_cache_that_lies_is_not_used(tmp_path, monkeypatch):
    from diwbench.benchmark import suites

    monkeypatch.setenv("DIWBENCH_CACHE", str(tmp_path))
    suite = load_suite("procedural-heldout")
    first, _ = build_suite(suite)
    cached = list((tmp_path / "suites").glob("*.npz"))
    assert len(cached) == 1
    assert suites._load_cached(cached[0], suite, suite.slices) is not None
    data = dict(np.load(cached[0]))
    data["target"][2] = ~data["target"][2]  # a damaged cache
    np.savez_compressed(cached[0], **data)
    assert suites._load_cached(cached[0], suite, suite.slices) is None
    again, check = build_suite(suite)  # built anew, digests right
    assert check["matches_manifest"]


def test_a_suite_builds_to_its_frozen_digests_and_a_changed_slice_shows():
    suite = load_suite("procedural-heldout")
    batch, check = build_suite(suite)
    assert check["matches_manifest"] and check["content_hash"] == suite.content_hash and batch.n_slices == 19
    # the same suite with one slice turned by a degree: that slice's digest, and the hash, differ
    rows = list(suite.slices)
    s0 = rows[3]
    turned = dataclasses.replace(s0.spec, rotation_deg=(0.0, 0.0, s0.spec.rotation_deg[2] + 1.0))
    rows[3] = dataclasses.replace(s0, spec=turned)
    changed = dataclasses.replace(suite, slices=tuple(rows))
    _, check = build_suite(changed)
    assert list(check["mismatched"]) == [s0.id] and not check["matches_manifest"]
    assert check["content_hash"] != suite.content_hash


def test_a_suite_refuses_a_task_with_other_slice_settings():
    with pytest.raises(SuiteError, match="other values"):
        build_suite(load_suite("abc"), TINY_CONFIG)


@pytest.mark.slow
def test_the_thingi10k_suite_builds_to_its_digests_where_the_meshes_are():
    from diwbench.data.paper import shared_data_dir

    if shared_data_dir() is None:
        pytest.skip("../shared/data (the paper's meshes) is absent")
    _, check = build_suite(load_suite("thingi10k"))
    assert check["matches_manifest"], check["mismatched"]


def test_missing_meshes_say_where_they_are_expected(tmp_path, monkeypatch):
    monkeypatch.setenv("DIWBENCH_CACHE", str(tmp_path / "cache"))  # no slices built before
    with pytest.raises(SuiteError, match="paper_stls/ of <id>.stl files"):
        build_suite(load_suite("thingi10k"), data_dir=tmp_path / "nowhere")


@pytest.mark.parametrize("change, message", [
    (lambda t: t.replace('source = "procedural"', 'source = "ftp"'), "source must be one of"),
    (lambda t: t.replace('digest = ', 'digestx = ', 1), "missing field 'digest'"),
    (lambda t: t.replace("slice_config = {", "slice_config = { colour = 1, ", 1), "unknown fields"),
    (lambda t: t + "\n[[slices]]\n", "missing field 'id'"),
    (lambda t: t.replace("[[slices]]", "[[slices", 1), "not a valid TOML manifest"),
])
def test_bad_manifests_name_the_field(tmp_path, change, message):
    good = (ROOT / "diwbench/benchmark/suites/procedural-heldout.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(change(good))
    with pytest.raises(SuiteError, match=message):
        load_suite(bad)
    with pytest.raises(SuiteError, match="unknown suite 'nope'"):
        load_suite("nope")


def test_freeze_then_load_round_trips(tmp_path):
    specs = procedural_specs(n=3, seed=5, shapes=["square:2.5", "ring:0.8"])
    suite = freeze_suite("tiny", "procedural", specs, TINY_CONFIG, tmp_path / "tiny.toml")
    again = load_suite(tmp_path / "tiny.toml")
    assert again.content_hash == suite.content_hash and [s.id for s in again.slices] == [s.id for s in suite.slices]
    assert [u["reason"] for u in again.unbuilt] == ["bed-fit"]  # the 10 mm ring does not fit the 6 mm bed
    _, check = build_suite(again)
    assert check["matches_manifest"]


# statistics -------------------------------------------------------------------------------------

def test_suite_score_on_known_numbers():
    ref = np.array([[0.10, 0.20, 0.30, 0.40], [0.12, 0.22, 0.28, 0.44]])
    pol = ref - np.array([[0.01, 0.02, -0.01, 0.03], [0.01, 0.00, -0.01, 0.05]])
    s = suite_score(ref, pol)
    per_slice = np.array([0.01, 0.01, -0.01, 0.04])
    assert s["score"] == pytest.approx(per_slice.mean()) and s["per_slice_improvement"] == pytest.approx(per_slice)
    assert s["fraction_slices_improved"] == 0.75 and s["fraction_prints_improved"] == 5 / 8
    assert s["slices_improved_per_draw"] == [3, 2]
    t = stats.ttest_rel(ref.mean(0), pol.mean(0), alternative="greater")
    assert s["t_test_slices"]["p_one_sided"] == pytest.approx(t.pvalue)
    assert s["iqm"] == pytest.approx(0.01)  # the middle half of (-0.01, 0.01, 0.01, 0.04)
    lo, hi = s["score_ci95"]
    assert lo < s["score"] < hi


def test_iqm_and_bootstrap_on_known_answers():
    assert iqm(np.arange(1, 9)) == pytest.approx(4.5)
    assert iqm([5.0, -100.0, 5.0, 100.0]) == pytest.approx(5.0)  # the tails are cut
    assert bootstrap_ci(np.full(10, 3.0)) == (3.0, 3.0)
    x = np.random.default_rng(1).normal(2.0, 1.0, 400)
    lo, hi = bootstrap_ci(x, seed=3)
    assert lo < 2.0 < hi and hi - lo == pytest.approx(2 * 1.96 / np.sqrt(400), rel=0.2)
    assert bootstrap_ci(x, seed=3) == (lo, hi)  # seeded
    with pytest.raises(ValueError, match="one shape"):
        suite_score(np.zeros((2, 3)), np.zeros((3, 2)))


def test_the_reproduce_command_reads_back_through_the_shell():
    """An --env value the shell would change (a JSON list: its quotes and brackets) is quoted."""
    import shlex

    from diwbench.benchmark.submission import reproduce_command
    from diwbench.registry import parse_override

    cmd = reproduce_command(["baseline"], "Outline-Noisy-v1", "abc", [0, 1, 2, 3, 4],
                            {"hide_views": ["bed", "path"], "observe_action": True})
    words = shlex.split(cmd)
    assert words[:4] == ["diwbench", "evaluate", "--policy", "baseline"]
    envs = [parse_override(words[i + 1]) for i, w in enumerate(words) if w == "--env"]
    assert envs == [("hide_views", ["bed", "path"]), ("observe_action", True)]
    assert "--env observe_action=true" in cmd  # plain values stay unquoted


def test_deposition_errors_of_a_known_bead_and_their_spread():
    # a straight path along x at y = 3 mm; a target band 0.6 mm wide; the deposit 0.08 mm wider on the
    # left half, 0.08 mm narrower on the right half (whole pixel rows of 0.02 mm)
    n, bed = 300, 6.0
    cell = bed / n
    yc = (np.arange(n) + 0.5) * cell
    xc = yc.copy()
    target = np.abs(yc[:, None] - 3.0) <= 0.30
    target = np.broadcast_to(target, (n, n)) & (xc[None, :] > 1.0) & (xc[None, :] < 5.0)
    half = np.where(xc[None, :] < 3.0, 0.34, 0.26)
    covered = (np.abs(yc[:, None] - 3.0) <= half) & (xc[None, :] > 1.0) & (xc[None, :] < 5.0)
    samples = deposition.path_samples([[1.0, 3.0]], [[5.0, 3.0]], [0], 1)
    err = deposition.local_width_error_um(covered, target, samples, bed)
    left, right = err[samples[:, 0] < 2.8], err[samples[:, 0] > 3.2]
    assert np.allclose(left, 80.0, rtol=0.1) and np.allclose(right, -80.0, rtol=0.1)
    d = deposition.distribution(err)
    assert d["mean_um"] == pytest.approx(0.0, abs=5) and d["std_um"] == pytest.approx(80.0, rel=0.1)
    assert d["under_share"] == pytest.approx(0.5, abs=0.1)
    skewed = deposition.distribution(np.random.default_rng(0).exponential(50.0, 20000))
    assert skewed["std_um"] == pytest.approx(50.0, rel=0.05) and skewed["skewness"] == pytest.approx(2.0, rel=0.1)
    assert sum(skewed["counts"]) == 20000


def test_deposition_distribution_of_a_known_sample():
    # e = [0, 0, 0, 0, 10] um: mean 2, sample std sqrt(80 / 4) = sqrt(20); m2 = 16, m3 = 96, so
    # g1 = 96 / 16^1.5 = 1.5 and the bias-corrected G1 = g1 sqrt(n (n - 1)) / (n - 2) = sqrt(5)
    d = deposition.distribution([0.0, 0.0, 0.0, 0.0, 10.0])
    assert d["n"] == 5 and d["mean_um"] == pytest.approx(2.0)
    assert d["std_um"] == pytest.approx(np.sqrt(20.0)) and d["skewness"] == pytest.approx(np.sqrt(5.0))
    assert d["under_share"] == 0.0 and d["over_share"] == pytest.approx(0.2)
    edges = np.asarray(d["bin_edges_um"])
    assert np.asarray(d["counts"])[np.searchsorted(edges, [0.0, 10.0], side="right") - 1].tolist() == [4, 1]
    mirrored = deposition.distribution([-10.0, 0.0, 0.0, 0.0, 0.0, 900.0, np.nan])  # NaN dropped, 900 to the end bin
    assert mirrored["n"] == 6 and mirrored["counts"][-1] == 1 and mirrored["under_share"] == pytest.approx(1 / 6)
    assert np.isnan(deposition.distribution([3.0, 3.0, 3.0])["skewness"])  # no spread: undefined


# a submission end to end ------------------------------------------------------------------------

def _docs_example(tmp_path) -> str:
    """The user's controller of docs/leaderboard.md, written as a module; its import name."""
    text = (ROOT / "docs" / "leaderboard.md").read_text()
    m = re.search(r"<!-- example: (\w+)\.py -->\s*```python\n(.*?)```", text, re.DOTALL)
    assert m, "docs/leaderboard.md has no example controller block"
    name, code = m.group(1), m.group(2)
    assert len(code.strip().splitlines()) <= 25
    (tmp_path / f"{name}.py").write_text(code)
    return name


@pytest.fixture(scope="module")
def tiny_record(tmp_path_factory):
    from diwbench.benchmark.submission import evaluate_group, evaluate_on_suite

    tmp = tmp_path_factory.mktemp("submission")
    name = _docs_example(tmp)
    sys.path.insert(0, str(tmp))
    try:
        freeze_suite("tiny", "procedural", procedural_specs(n=2, seed=5, shapes=["square:2.5", "square:2"]),
                     TINY_CONFIG, tmp / "tiny.toml")
        record, constant = evaluate_group([f"{name}:make_policy", "constant:1.3,0"], "Outline-Tiny-Noisy-v0",
                                          str(tmp / "tiny.toml"), draws=(0, 1), progress=False)
        baseline = evaluate_on_suite("baseline", "Outline-Tiny-Noisy-v0", str(tmp / "tiny.toml"), draws=(0, 1),
                                     progress=False)
    finally:
        sys.path.remove(str(tmp))
    return record, baseline, constant


@pytest.mark.slow
def test_a_users_controller_is_scored_on_a_suite(tiny_record):
    record, _, constant = tiny_record
    assert record["format"] == "diwbench-submission" and record["policy"]["policy"] == "factory"
    assert len(record["policy"]["digest"]) == 64 and record["suite"]["matches_manifest"]
    assert record["suite"]["complete"] and record["draws"] == [0, 1] and record["task"]["env_overrides"] == {
        "observe_bead": True}
    assert record["command"].startswith("diwbench evaluate --policy")
    s = record["score"]
    assert s["n_slices"] == 2 and s["n_draws"] == 2 and np.isfinite(s["score"])
    assert all(len(sl["improvement_mm"]) == 2 for sl in record["slices"])
    assert record["deposition"]["policy"]["n"] > 0 and record["code"]["diwbench"]
    json.dumps(record)  # JSON-ready
    # a group shares one batch: the planner's prints are the same in both records
    assert [s["reference_offset_mm"] for s in record["slices"]] == [s["reference_offset_mm"] for s in constant["slices"]]
    assert constant["policy"]["policy"] == "constant" and "--policy constant:1.3,0" in record["command"]


@pytest.mark.slow
def test_the_planner_against_itself_scores_exactly_zero(tiny_record):
    """Both halves of the batch print the same slices under the same draws: the pairing is exact."""
    _, baseline, _ = tiny_record
    assert all(d == 0.0 for sl in baseline["slices"] for d in sl["improvement_mm"])
    assert baseline["score"]["score"] == 0.0


@pytest.mark.slow
def test_the_leaderboard_ranks_records_and_writes_its_pages(tiny_record, tmp_path):
    from diwbench.cli import main

    record, baseline, _ = tiny_record
    worse = copy.deepcopy(record)
    worse["policy"]["spec"] = "worse"
    worse["score"].update(score=-0.05, score_ci95=[-0.06, -0.04])
    cut = copy.deepcopy(record)
    cut["policy"]["spec"] = "cut"
    cut["suite"]["matches_manifest"] = False
    paths = []
    for i, r in enumerate([worse, baseline, record, cut]):
        paths.append(str(tmp_path / f"r{i}.json"))
        Path(paths[-1]).write_text(json.dumps(r))
    md, page = tmp_path / "lb.md", tmp_path / "lb.html"
    assert main(["leaderboard", *paths, "--md", str(md), "--html", str(page), "--json", str(tmp_path / "lb.json")]) == 0
    board = json.loads((tmp_path / "lb.json").read_text())
    order = [e["spec"] for e in board["boards"][0]["entries"]]
    expected = sorted([record, baseline, worse], key=lambda r: -r["score"]["score"])
    assert order == [r["policy"]["spec"] for r in expected] and "cut" not in order
    assert any("cut" in n for n in board["left_out"])
    text = md.read_text()
    assert "| 1 |" in text and "data:image/png;base64," in page.read_text()
    assert "path planner (reference)" in text and "path planner (reference)" in page.read_text()
    for r in (record, worse):  # controllers scored in one batch share a command: it is listed once
        r["command"] = "diwbench evaluate --policy a --policy b"
    from diwbench.benchmark.leaderboard import rank, to_markdown
    one = to_markdown(rank([record, worse])[0])
    assert one.count("diwbench evaluate --policy a --policy b") == 1
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["leaderboard", str(bad)]) == 2


# no tuning on the test set ----------------------------------------------------------------------

def test_training_refuses_held_out_slices():
    held, _ = procedural_dataset(n=96, seed=0).slice_batch("held_out", SliceConfig())
    found = held_out_slices(held)
    assert len(found) == 19 and {suite for _, suite, _ in found} == {load_suite("procedural-heldout").id}
    train, _ = procedural_dataset(n=96, seed=0).slice_batch("train", SliceConfig())
    assert held_out_slices(train) == []

    class Env:
        slices = held

    with pytest.raises(ValueError, match="training refused: 19 of the env's 19 slices"):
        refuse_held_out(Env())


def test_the_ppo_command_refuses_a_held_out_split(capsys):
    from baselines.brax_ppo.cli import main

    assert main(["--task", "Outline-Noisy-v0", "--env", "split=heldout", "--num-timesteps", "64", "--no-progress"]) == 2
    assert "held-out suite(s) procedural-heldout" in capsys.readouterr().err
