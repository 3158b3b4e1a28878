"""Splits by mesh: disjoint, covering, stable across runs and orderings, part of the identity."""

import json
import os
import random
import subprocess
import sys

import pytest

from diwbench.data import HELD_OUT, TRAIN, SplitSpec, assign_splits, procedural_dataset
from diwbench.data.dataset import SliceDataset
from diwbench.data.specs import SliceSpec
from diwbench.geometry import ParameterError

KEYS = [str(i) for i in range(1, 41)]


def test_disjoint_and_covering():
    a = assign_splits(KEYS, SplitSpec(0.25))
    train = {k for k, v in a.items() if v == TRAIN}
    held = {k for k, v in a.items() if v == HELD_OUT}
    assert not train & held and train | held == set(KEYS)
    assert len(held) == 10


def test_order_independent_and_pinned():
    a = assign_splits(KEYS, SplitSpec(0.25))
    shuffled = KEYS[:]
    random.Random(0).shuffle(shuffled)
    assert assign_splits(shuffled, SplitSpec(0.25)) == a
    # pinned: the rule is sha256-based, so this must never change across versions or machines
    held = sorted((k for k, v in a.items() if v == HELD_OUT), key=int)
    assert held == PINNED_HELD
    assert assign_splits(KEYS, SplitSpec(0.25, salt="other")) != a


@pytest.mark.slow
def test_stable_across_processes():
    code = (
        "import json; from diwbench.data import assign_splits, SplitSpec;"
        f"print(json.dumps(assign_splits({KEYS!r}, SplitSpec(0.25))))"
    )
    out = {}
    for seed in ("1", "2"):
        env = dict(os.environ, PYTHONHASHSEED=seed)
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
        out[seed] = json.loads(res.stdout)
    assert out["1"] == out["2"] == assign_splits(KEYS, SplitSpec(0.25))


def test_rows_of_one_mesh_share_a_split():
    specs = [SliceSpec(key=k, source="mesh", path=f"{k}.stl", cut_height=h) for k in KEYS for h in (0.25, 0.5, 0.75)]
    ds = SliceDataset("t", tuple(specs), SplitSpec(0.3))
    train = {(s.key, s.cut_height) for s in ds.specs_for("train")}
    held = {(s.key, s.cut_height) for s in ds.specs_for("held_out")}
    assert {k for k, _ in train}.isdisjoint({k for k, _ in held})
    assert len(train) + len(held) == len(specs) == len(ds.specs_for("all"))


def test_identity():
    ds = procedural_dataset(24, seed=1)
    i_train, i_held = ds.identity("train"), ds.identity("held_out")
    assert i_train["split_id"].startswith("procedural-v1(n=24,seed=1)/train@")
    assert i_train["split_id"] != i_held["split_id"]
    assert procedural_dataset(24, seed=1).identity("train") == i_train
    assert procedural_dataset(24, seed=2).identity("train")["split_id"] != i_train["split_id"]
    other = procedural_dataset(24, seed=1, split=SplitSpec(0.2, salt="x"))
    assert other.identity("train")["split_id"] != i_train["split_id"]
    assert i_train["n_specs"] + i_held["n_specs"] == 24
    with pytest.raises(ParameterError, match="split"):
        ds.specs_for("test")
    with pytest.raises(ParameterError, match="held_out_fraction"):
        SplitSpec(1.5)


PINNED_HELD = ['6', '8', '19', '25', '28', '29', '31', '35', '36', '37']
