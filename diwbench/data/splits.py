"""Deterministic train / held-out splits by mesh, and the split's identity.

Each key (mesh id, or procedural instance) gets the rank of sha256(f"{salt}:{key}"); the
round(held_out_fraction * n) keys of lowest rank (at least one when the fraction is > 0 and
n >= 2) are held out, the rest train. All slices of a key share its split, so a mesh never
appears in both. Splits depend only on the set of keys, the fraction and the salt: not on
order, machine or run.

Identity: `split_id(...)` = "<dataset name>/<split>@<12 hex>", the hex being a sha256 over the
dataset name, split rule, and the sorted slice names of that split. Record it (and
`identity()` of the dataset) next to every result.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Iterable

from diwbench.geometry.errors import ParameterError

TRAIN = "train"
HELD_OUT = "held_out"
ALL = "all"
SPLITS = (TRAIN, HELD_OUT, ALL)
SPLIT_NAMES = {TRAIN: TRAIN, HELD_OUT: HELD_OUT, "heldout": HELD_OUT, "held-out": HELD_OUT, "test": HELD_OUT, ALL: ALL}
"""Every name a command or a task spec accepts for a split, and the split it means: the one
table of split names and aliases."""


@dataclasses.dataclass(frozen=True)
class SplitSpec:
    """Split rule: fraction of keys held out, and the salt of the hash."""

    held_out_fraction: float = 0.2
    salt: str = "diwbench-split-v1"

    def __post_init__(self) -> None:
        f = self.held_out_fraction
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0.0 <= f < 1.0:
            raise ParameterError(f"held_out_fraction: expected a fraction in [0, 1), got {f!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def key_rank(key: str, salt: str) -> int:
    """A key's hash rank: int of sha256(f"{salt}:{key}")."""
    return int.from_bytes(hashlib.sha256(f"{salt}:{key}".encode()).digest()[:8], "big")


def assign_splits(keys: Iterable[str], spec: SplitSpec = SplitSpec()) -> dict[str, str]:
    """{key: "train" | "held_out"} for the distinct keys."""
    uniq = sorted(set(keys))
    n = len(uniq)
    n_out = int(round(spec.held_out_fraction * n))
    if spec.held_out_fraction > 0 and n >= 2:
        n_out = min(max(n_out, 1), n - 1)
    ranked = sorted(uniq, key=lambda k: (key_rank(k, spec.salt), k))
    held = set(ranked[:n_out])
    return {k: (HELD_OUT if k in held else TRAIN) for k in uniq}


def check_split(split: str) -> str:
    if split not in SPLITS:
        raise ParameterError(f"split: expected one of {', '.join(SPLITS)}, got {split!r}")
    return split


def canonical_split(name: str) -> str:
    """The split ("train", "held_out" or "all") that `name` or one of its aliases (`SPLIT_NAMES`:
    heldout, held-out, test) means; ParameterError (a ValueError) listing the names otherwise."""
    if not isinstance(name, str) or name not in SPLIT_NAMES:
        raise ParameterError(f"split: expected one of {', '.join(SPLIT_NAMES)}, got {name!r}")
    return SPLIT_NAMES[name]


def split_digest(dataset_name: str, split: str, spec: SplitSpec, names: Iterable[str]) -> str:
    """12-hex sha256 of the dataset name, split rule and sorted slice names."""
    blob = json.dumps({"dataset": dataset_name, "split": split, "rule": spec.to_dict(), "slices": sorted(names)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def split_id(dataset_name: str, split: str, spec: SplitSpec, names: Iterable[str]) -> str:
    """'<dataset>/<split>@<digest>'."""
    return f"{dataset_name}/{split}@{split_digest(dataset_name, split, spec, names)}"
