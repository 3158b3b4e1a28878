"""Slice datasets: a named list of SliceSpecs plus a split rule; built into Slices and
SliceBatches, with a report of what was skipped and why.

    ds = procedural_dataset(n=96, seed=0)               # embedded default, no files
    ds = mesh_folder_dataset("meshes/", "slices.csv")   # any mesh folder (+ slice table)
    batch, report = ds.slice_batch("train")             # SliceBatch for jit, BuildReport
    report.identity                                     # record next to results
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from diwbench.data.batch import SliceBatch, stack_slices
from diwbench.data.mesh_folder import mesh_folder_specs
from diwbench.data.procedural import SHAPES
from diwbench.data.specs import SliceSpec, build_slice, procedural_spec
from diwbench.data.splits import ALL, SplitSpec, assign_splits, check_split, split_id
from diwbench.geometry.config import SliceConfig
from diwbench.geometry.errors import ParameterError, SliceError
from diwbench.geometry.pipeline import Slice


def config_digest(config: SliceConfig) -> str:
    """12-hex sha256 of a SliceConfig (its fields as JSON)."""
    return hashlib.sha256(json.dumps(config.to_dict(), sort_keys=True).encode()).hexdigest()[:12]


@dataclasses.dataclass
class BuildReport:
    """What a build produced: identity, counts, skips with reasons, time per stage (s)."""

    identity: dict[str, Any]
    requested: int = 0
    built: int = 0
    skipped: list[tuple[str, str, str]] = dataclasses.field(default_factory=list)  # (name, reason, message)
    stage_seconds: dict[str, float] = dataclasses.field(default_factory=dict)
    seconds: float = 0.0

    @property
    def reasons(self) -> dict[str, int]:
        return dict(collections.Counter(r for _, r, _ in self.skipped))

    def summary(self) -> dict[str, Any]:
        return {
            **self.identity,
            "requested": self.requested,
            "built": self.built,
            "skipped": len(self.skipped),
            "skip_reasons": self.reasons,
            "skips": [{"slice": n, "reason": r, "message": m} for n, r, m in self.skipped],
            "seconds": round(self.seconds, 3),
            "stage_seconds": {k: round(v, 4) for k, v in self.stage_seconds.items()},
        }


@dataclasses.dataclass(frozen=True)
class SliceDataset:
    """A named dataset of slice specs with a split rule (splits are by `SliceSpec.key`)."""

    name: str
    specs: tuple[SliceSpec, ...]
    split_spec: SplitSpec = SplitSpec()

    def assignments(self) -> dict[str, str]:
        """{key: split} for every key of the dataset."""
        return assign_splits((s.key for s in self.specs), self.split_spec)

    def specs_for(self, split: str = "train") -> list[SliceSpec]:
        """The specs of a split ("train", "held_out" or "all"), in dataset order."""
        check_split(split)
        if split == ALL:
            return list(self.specs)
        a = self.assignments()
        return [s for s in self.specs if a[s.key] == split]

    def keys(self, split: str = "train") -> list[str]:
        return sorted({s.key for s in self.specs_for(split)})

    def identity(self, split: str = "train", config: SliceConfig | None = None) -> dict[str, Any]:
        """The split's identity, to record with results: dataset name, split, split_id
        ("<name>/<split>@<hash>"), split rule, key and slice counts, config digest."""
        specs = self.specs_for(split)
        out = {
            "dataset": self.name,
            "split": split,
            "split_id": split_id(self.name, split, self.split_spec, [s.name for s in specs]),
            "split_rule": self.split_spec.to_dict(),
            "n_keys": len({s.key for s in specs}),
            "n_specs": len(specs),
        }
        if config is not None:
            out["slice_config"] = config_digest(config)
        return out

    def build(
        self,
        split: str = "train",
        config: SliceConfig | None = None,
        on_error: str = "skip",
        progress: Callable[[int, int, str], None] | None = None,
    ) -> tuple[list[Slice], BuildReport]:
        """Slice every spec of the split. on_error "skip": a SliceError becomes a counted skip
        with its reason; "raise": it propagates."""
        if on_error not in ("skip", "raise"):
            raise ParameterError(f"on_error: expected 'skip' or 'raise', got {on_error!r}")
        cfg = config or SliceConfig()
        specs = self.specs_for(split)
        report = BuildReport(identity=self.identity(split, cfg), requested=len(specs))
        slices: list[Slice] = []
        cache: dict = {}
        last_path = None
        t0 = time.perf_counter()
        for i, spec in enumerate(specs):
            if progress is not None:
                progress(i, len(specs), spec.name)
            if spec.path != last_path:  # specs of one mesh are adjacent in tables; keep one mesh
                cache.clear()
                last_path = spec.path
            try:
                sl = build_slice(spec, cfg, cache)
            except SliceError as exc:
                if on_error == "raise":
                    raise
                report.skipped.append((spec.name, exc.reason, str(exc)))
                continue
            for k, v in sl.timings.items():
                report.stage_seconds[k] = report.stage_seconds.get(k, 0.0) + v
            slices.append(sl)
        report.built = len(slices)
        report.seconds = time.perf_counter() - t0
        return slices, report

    def slice_batch(
        self,
        split: str = "train",
        config: SliceConfig | None = None,
        max_segments: int | None = None,
        on_error: str = "skip",
    ) -> tuple[SliceBatch, BuildReport]:
        """Build the split and stack it into a SliceBatch (dataset_id = the split_id)."""
        slices, report = self.build(split, config, on_error)
        batch = stack_slices(slices, max_segments=max_segments, dataset_id=report.identity["split_id"])
        report.identity["max_segments"] = batch.max_segments
        return batch, report


def procedural_specs(
    n: int = 96,
    seed: int = 0,
    shapes: Sequence[str] | None = None,
    difficulty: tuple[float, float] = (0.0, 1.0),
    rotate: bool = True,
) -> list[SliceSpec]:
    """n procedural SliceSpecs, cycling through `shapes` (default: all families), each with its
    own seed, a difficulty drawn uniformly from `difficulty`, and (if rotate) a random in-plane
    rotation (the plain square stays axis-aligned). Deterministic in (n, seed, shapes)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError(f"n: expected a positive number of shapes, got {n!r}")
    shapes = list(shapes or SHAPES)
    lo, hi = difficulty
    if not 0.0 <= lo <= hi <= 1.0:
        raise ParameterError(f"difficulty: expected 0 <= lo <= hi <= 1, got {difficulty!r}")
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        shape = shapes[i % len(shapes)]
        s = int(rng.integers(0, 2**31 - 1))
        d = float(rng.uniform(lo, hi))
        rot = float(rng.uniform(0.0, 360.0)) if rotate and not shape.startswith("square") else 0.0
        out.append(procedural_spec(shape, seed=s, difficulty=round(d, 4), rotation_deg=round(rot, 3)))
    return out


def procedural_dataset(
    n: int = 96,
    seed: int = 0,
    shapes: Sequence[str] | None = None,
    split: SplitSpec = SplitSpec(),
    difficulty: tuple[float, float] = (0.0, 1.0),
) -> SliceDataset:
    """The embedded default dataset (no files): n procedural shapes, see procedural_specs.
    Its name encodes its parameters, e.g. "procedural-v1(n=96,seed=0)"."""
    specs = procedural_specs(n, seed, shapes, difficulty)
    extra = "" if shapes is None else ",shapes=" + "+".join(shapes)
    extra += "" if tuple(difficulty) == (0.0, 1.0) else f",difficulty={difficulty[0]:g}-{difficulty[1]:g}"
    return SliceDataset(f"procedural-v1(n={n},seed={seed}{extra})", tuple(specs), split)


def mesh_folder_dataset(
    root: str | os.PathLike,
    table: str | os.PathLike | None = None,
    name: str | None = None,
    split: SplitSpec = SplitSpec(),
    default_height: float = 0.5,
    default_scale: float | None = 0.6,
) -> SliceDataset:
    """A dataset of a mesh folder (Thingi10K, ABC or flat) and optional slice table."""
    specs = mesh_folder_specs(root, table, default_height, default_scale)
    if name is None:
        name = f"meshes:{Path(root).name}" + (f"+{Path(table).stem}" if table else "")
    return SliceDataset(name, tuple(specs), split)
