"""Benchmark suites: frozen, hashed sets of held-out slices that the leaderboard scores on.

A suite is a manifest file (TOML) shipped in `diwbench/benchmark/suites/`: its name and
version, where its slices come from (`source`), the slice settings they were built with, and
one entry per slice: its id, what to build it from (mesh id, cut height and scale, or a
procedural shape with its seed), the task families it serves and the content digest of the
built slice (`diwbench.data.digest`). Rows of the source that do not build are listed under
`unbuilt` with the reason. The suite's `content_hash` digests every slice digest in order.

    suite = load_suite("thingi10k")
    batch, check = build_suite(suite, SliceConfig(), data_dir=None)   # SliceBatch, digests checked
    check["content_hash"] == suite.content_hash                      # else the slicer or a mesh changed

Sources:
  "paper"       the paper's Thingi10K and CAD meshes (`paper_stls/`, in $DIWBENCH_SHARED_DATA,
                ../shared/data or the folder passed as `data_dir`);
  "mesh-folder" any folder of mesh files (Thingi10K or ABC downloads; `data_dir`);
  "procedural"  the embedded CAD-like generator (no files).

`freeze_suite` writes a manifest; `diwbench suites` lists, checks and freezes them.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import re
import tomllib
from pathlib import Path
from typing import Any, Callable

from diwbench.data.dataset import SliceDataset
from diwbench.data.digest import batch_digests, content_digest
from diwbench.data.specs import SliceSpec
from diwbench.geometry.config import SliceConfig

SUITES_DIR = Path(__file__).resolve().parent / "suites"
SOURCES = ("paper", "mesh-folder", "procedural")
FAMILIES = ("outline", "infill")
CONFIG_FIELDS = ("bed_size_mm", "resolution", "bead_width_mm", "print_height_mm")


class SuiteError(ValueError):
    """A suite that cannot be read, built or used; the message names the suite and what is wrong."""


@dataclasses.dataclass(frozen=True)
class SuiteSlice:
    """One slice of a suite: `id` (unique in the suite), how to build it, its task families and
    its frozen digest."""

    id: str
    spec: SliceSpec
    digest: str
    families: tuple[str, ...] = FAMILIES

    def to_toml(self) -> dict[str, Any]:
        s = self.spec
        out: dict[str, Any] = {"id": self.id, "key": s.key}
        if s.source == "mesh":
            out.update(mesh=s.key, cut_height=s.cut_height, scale=s.slice_scale)
        else:
            out.update(shape=s.shape, seed=s.seed, difficulty=s.difficulty, rotation_deg=s.rotation_deg[2])
            if s.slice_scale is not None:
                out["scale"] = s.slice_scale
        out.update(families=list(self.families), digest=self.digest)
        return {k: v for k, v in out.items() if v is not None}


@dataclasses.dataclass(frozen=True)
class Suite:
    """A suite manifest (module doc). `path`: the file it was read from."""

    name: str
    version: int
    description: str
    source: str
    slice_config: dict[str, Any]
    slices: tuple[SuiteSlice, ...]
    content_hash: str
    unbuilt: tuple[dict[str, str], ...] = ()
    frozen: str = ""
    held_out: bool = True
    path: str = ""

    @property
    def id(self) -> str:
        """'<name>-v<version>@<content hash>': what a result records."""
        return f"{self.name}-v{self.version}@{self.content_hash}"

    def slices_for(self, family: str) -> list[SuiteSlice]:
        if family not in FAMILIES:
            raise SuiteError(f"suite {self.name}: task family must be one of {list(FAMILIES)}, got {family!r}")
        return [s for s in self.slices if family in s.families]

    def config(self) -> SliceConfig:
        return SliceConfig(**self.slice_config)

    def summary(self) -> dict[str, Any]:
        return {"name": self.name, "version": self.version, "id": self.id, "description": self.description,
                "source": self.source, "slices": len(self.slices), "unbuilt": len(self.unbuilt),
                "content_hash": self.content_hash, "held_out": self.held_out, "frozen": self.frozen,
                "slice_config": self.slice_config, "manifest": self.path}


def suite_names() -> list[str]:
    """The suites shipped with the package."""
    return sorted(p.stem for p in SUITES_DIR.glob("*.toml"))


def load_suite(name_or_path: str | os.PathLike) -> Suite:
    """A shipped suite by name, or a manifest file by path; SuiteError naming the file and the
    field when it is not a valid manifest."""
    p = Path(name_or_path)
    if not (p.suffix == ".toml" and p.is_file()):
        if str(name_or_path) not in suite_names():
            raise SuiteError(f"unknown suite {str(name_or_path)!r}; the shipped suites: {', '.join(suite_names())} "
                             "(or give a manifest .toml file)")
        p = SUITES_DIR / f"{name_or_path}.toml"
    try:
        raw = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise SuiteError(f"{p}: not a valid TOML manifest ({err})") from None
    return _parse(raw, str(p))


def _need(raw: dict, key: str, kind, where: str):
    if key not in raw:
        raise SuiteError(f"{where}: missing field {key!r}")
    value = raw[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise SuiteError(f"{where}: field {key!r} must be {getattr(kind, '__name__', kind)}, got {value!r}")
    return value


def _parse(raw: dict, where: str) -> Suite:
    source = _need(raw, "source", str, where)
    if source not in SOURCES:
        raise SuiteError(f"{where}: source must be one of {list(SOURCES)}, got {source!r}")
    cfg = dict(_need(raw, "slice_config", dict, where))
    bad = sorted(set(cfg) - set(CONFIG_FIELDS))
    if bad:
        raise SuiteError(f"{where}: slice_config has unknown fields {bad}; allowed: {list(CONFIG_FIELDS)}")
    slices, ids = [], set()
    for i, row in enumerate(_need(raw, "slices", list, where)):
        w = f"{where} slices[{i}]"
        sid = _need(row, "id", str, w)
        if sid in ids:
            raise SuiteError(f"{w}: slice id {sid!r} appears twice")
        ids.add(sid)
        families = tuple(row.get("families", FAMILIES))
        if not families or any(f not in FAMILIES for f in families):
            raise SuiteError(f"{w}: families must name some of {list(FAMILIES)}, got {list(families)}")
        if source == "procedural":
            spec = SliceSpec(key=_need(row, "key", str, w), source="procedural", shape=_need(row, "shape", str, w),
                             seed=_need(row, "seed", int, w), difficulty=float(_need(row, "difficulty", (int, float), w)),
                             slice_scale=row.get("scale"),
                             rotation_deg=(0.0, 0.0, float(_need(row, "rotation_deg", (int, float), w))), origin=w)
        else:
            spec = SliceSpec(key=str(_need(row, "mesh", str, w)), source="mesh", path=None,
                             cut_height=float(_need(row, "cut_height", (int, float), w)),
                             slice_scale=None if row.get("scale") is None else float(row["scale"]), origin=w)
        slices.append(SuiteSlice(sid, spec, _need(row, "digest", str, w), families))
    if not slices:
        raise SuiteError(f"{where}: a suite needs at least one slice")
    return Suite(name=_need(raw, "name", str, where), version=_need(raw, "version", int, where),
                 description=str(raw.get("description", "")), source=source, slice_config=cfg,
                 slices=tuple(slices), content_hash=_need(raw, "content_hash", str, where),
                 unbuilt=tuple(dict(u) for u in raw.get("unbuilt", [])), frozen=str(raw.get("frozen", "")),
                 held_out=bool(raw.get("held_out", True)), path=where)


def mesh_root(source: str, data_dir: str | os.PathLike | None, name: str) -> Path:
    """The folder of a suite's mesh files; SuiteError saying where they are expected and how to
    get them when it is absent."""
    from diwbench.data.paper import shared_data_dir

    if source == "paper":
        base = Path(data_dir) if data_dir is not None else shared_data_dir()
        root = None if base is None else (base / "paper_stls" if (base / "paper_stls").is_dir() else base)
        if root is None or not root.is_dir():
            raise SuiteError(
                f"suite {name}: the paper's meshes were not found: expected a folder paper_stls/ of <id>.stl files in "
                f"$DIWBENCH_SHARED_DATA or ../shared/data beside the repository, or pass --data DIR. They are the "
                f"Thingi10K models and CAD parts of Piovarci et al. 2022 (its public repository); any Thingi10K "
                f"download (https://ten-thousand-models.appspot.com) holding those ids works too.")
        return root
    if data_dir is None or not Path(data_dir).is_dir():
        raise SuiteError(f"suite {name}: a mesh-folder suite needs its folder of meshes: pass --data DIR "
                         f"(got {data_dir!r})")
    return Path(data_dir)


def resolve_specs(suite: Suite, data_dir: str | os.PathLike | None = None,
                  family: str | None = None) -> list[tuple[SuiteSlice, SliceSpec]]:
    """Each slice of the suite (of one task family, if given) with a SliceSpec that can be built:
    mesh paths found in the suite's mesh folder (a missing mesh file keeps path None, which
    builds as a 'mesh-load' skip)."""
    rows = suite.slices if family is None else suite.slices_for(family)
    if suite.source == "procedural":
        return [(s, s.spec) for s in rows]
    from diwbench.data.mesh_folder import index_mesh_files, normalise_id

    index = index_mesh_files(mesh_root(suite.source, data_dir, suite.name))
    out = []
    for s in rows:
        p = index.get(normalise_id(s.spec.key))
        out.append((s, dataclasses.replace(s.spec, path=None if p is None else str(p))))
    return out


def build_suite(suite: Suite, config: SliceConfig | None = None, data_dir: str | os.PathLike | None = None,
                family: str | None = None, progress: Callable[[int, int, str], None] | None = None):
    """(SliceBatch of the suite's slices, check): every slice built with `config` (default the
    suite's own settings). SuiteError if a slice does not build, or if the settings differ from
    the suite's (its digests would not apply). `check` holds the digests found, those that
    differ from the manifest's ({id: (frozen, found)}), the content hash found and whether it
    is the frozen one."""
    config = config or suite.config()
    differs = {k: (suite.slice_config[k], getattr(config, k)) for k in suite.slice_config
               if abs(float(getattr(config, k)) - float(suite.slice_config[k])) > 1e-9}
    if differs:
        raise SuiteError(f"suite {suite.name}: it was frozen with slice settings {suite.slice_config}; this task "
                         f"slices with other values {differs} (frozen, task): its slices would not be the suite's")
    rows = suite.slices if family is None else suite.slices_for(family)
    cache = _cache_path(suite, config, family)
    batch = _load_cached(cache, suite, rows)
    if batch is None:
        pairs = resolve_specs(suite, data_dir, family)
        ds = SliceDataset(suite.name, tuple(spec for _, spec in pairs))
        slices, report = ds.build("all", config, progress=progress)
        if report.skipped:
            name, reason, message = report.skipped[0]
            raise SuiteError(f"suite {suite.name}: {len(report.skipped)} of its slices did not build, first {name} "
                             f"({reason}: {message})")
        from diwbench.data.batch import stack_slices

        batch = stack_slices(slices, dataset_id=suite.id).replace(names=tuple(s.id for s, _ in pairs))
        _save_cached(cache, batch)
    pairs = [(s, s.spec) for s in rows]
    digests = batch_digests(batch)
    mismatched = {s.id: (s.digest, d) for (s, _), d in zip(pairs, digests) if s.digest != d}
    found = content_digest(digests, suite.name)
    whole = len(pairs) == len(suite.slices)  # a family's part of a suite has no frozen hash of its own
    check = {"suite": suite.id, "family": family, "n_slices": len(digests), "digests": digests,
             "mismatched": mismatched, "content_hash": found,
             "matches_manifest": not mismatched and (not whole or found == suite.content_hash)}
    return batch, check


BATCH_FIELDS = ("seg_start", "seg_end", "seg_kind", "seg_role", "seg_valid", "n_segments", "target", "path_image",
                "outline_length", "target_area", "printed_length", "travel_length", "n_islands", "n_holes")


def _cache_path(suite: Suite, config: SliceConfig, family: str | None) -> Path:
    """Where a suite's built slices are kept between runs: the user cache (`diwbench.user_files`),
    keyed by what the slices are built from (every slice's spec and digest) and the settings."""
    import hashlib
    import json

    from diwbench.data.dataset import config_digest
    from diwbench.user_files import user_cache_dir

    rows = suite.slices if family is None else suite.slices_for(family)
    key = hashlib.sha256(json.dumps([r.to_toml() for r in rows], sort_keys=True).encode()).hexdigest()[:16]
    return user_cache_dir() / "suites" / f"{suite.name}-v{suite.version}-{key}-{config_digest(config)}.npz"


def _save_cached(path: Path, batch) -> None:
    import numpy as np

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
        np.savez_compressed(tmp, names=np.array(batch.names), **{f: np.asarray(getattr(batch, f)) for f in BATCH_FIELDS},
                            static=np.array([batch.bed_size_mm, batch.resolution, batch.bead_width_mm]))
        os.replace(tmp, path)
    except OSError:  # a read-only cache costs a rebuild next time, nothing else
        pass


def _load_cached(path: Path, suite: Suite, rows):
    """The cached SliceBatch if it exists and its slices' digests (recomputed from its arrays) are
    the manifest's; None otherwise (then the slices are built again)."""
    import numpy as np

    from diwbench.data.batch import SliceBatch

    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            bed, res, width = z["static"].tolist()
            batch = SliceBatch(**{f: z[f] for f in BATCH_FIELDS}, bed_size_mm=float(bed), resolution=int(res),
                               bead_width_mm=float(width), names=tuple(str(n) for n in z["names"]), dataset_id=suite.id)
    except (OSError, KeyError, ValueError):
        return None
    if list(batch.names) != [s.id for s in rows] or batch_digests(batch) != [s.digest for s in rows]:
        return None
    import jax.numpy as jnp

    return batch.replace(**{f: jnp.asarray(getattr(batch, f)) for f in BATCH_FIELDS})


def freeze_suite(name: str, source: str, specs: list[SliceSpec], config: SliceConfig, out: str | os.PathLike,
                 description: str = "", version: int = 1, families: tuple[str, ...] = FAMILIES,
                 progress: Callable[[int, int, str], None] | None = None) -> Suite:
    """Build every spec, and write the manifest of those that build (the others under `unbuilt`,
    with the reason) to `out`; returns the suite as written."""
    if source not in SOURCES:
        raise SuiteError(f"source must be one of {list(SOURCES)}, got {source!r}")
    slices = []
    unbuilt = []
    ds = SliceDataset(name, tuple(specs))
    built, report = ds.build("all", config, progress=progress)
    skipped = {n: (r, m) for n, r, m in report.skipped}
    from diwbench.data.digest import digest_of_slice

    by_name = {sl.name: sl for sl in built}
    for spec in specs:
        if spec.name in skipped:
            reason, message = skipped[spec.name]
            unbuilt.append({"id": spec.name, "reason": reason, "message": re.sub(r" \(folder [^)]*\)", "", message)})
        else:
            slices.append(SuiteSlice(spec.name, spec, digest_of_slice(by_name[spec.name]), families))
    cfg = {k: getattr(config, k) for k in CONFIG_FIELDS}
    suite = Suite(name=name, version=version, description=description, source=source, slice_config=cfg,
                  slices=tuple(slices), content_hash=content_digest([s.digest for s in slices], name),
                  unbuilt=tuple(unbuilt), frozen=datetime.date.today().isoformat(), path=str(out))
    Path(out).write_text(_to_toml(suite))
    return suite


def _to_toml(suite: Suite) -> str:
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'

    lines = [f"# Benchmark suite {suite.name} (diwbench/benchmark/suites.py): frozen held-out slices.",
             "# Written by `diwbench suites freeze`; each digest is of the built slice (diwbench/data/digest.py).",
             f"name = {value(suite.name)}", f"version = {suite.version}", f"description = {value(suite.description)}",
             f"source = {value(suite.source)}", f"held_out = {value(suite.held_out)}",
             f"frozen = {value(suite.frozen)}", f"content_hash = {value(suite.content_hash)}",
             f"slice_config = {value(suite.slice_config)}", ""]
    for s in suite.slices:
        lines.append("[[slices]]")
        lines += [f"{k} = {value(v)}" for k, v in s.to_toml().items()]
        lines.append("")
    for u in suite.unbuilt:
        lines.append("[[unbuilt]]")
        lines += [f"{k} = {value(v)}" for k, v in u.items()]
        lines.append("")
    return "\n".join(lines)


ABC_DEFAULT = {"n": 48, "seed": 2022}
"""The shipped `abc` suite: the embedded CAD-like generator (`diwbench.data.procedural`), a seed
the training set does not use."""

RECIPES: dict[str, tuple[str, str]] = {
    "thingi10k": ("paper", "the paper's slice table (paper_slices.csv) of its Thingi10K models and CAD parts; "
                           "every row whose mesh is present builds and is held out (policies train on "
                           "procedural slices)"),
    "abc": ("procedural", "CAD-like slices of the embedded procedural generator (n=48, seed 2022; "
                          "training uses seed 0), the offline stand-in for ABC meshes: a folder of ABC "
                          "meshes freezes into the same format (`diwbench suites freeze NAME --from-folder DIR`)"),
    "procedural-heldout": ("procedural", "the held-out split of the procedural dataset the tasks train on "
                                         "(n=96, seed 0: 19 slices)"),
}
"""How each shipped suite is made (`diwbench suites freeze NAME`): its source and description."""


def recipe_specs(name: str, data_dir: str | os.PathLike | None = None) -> tuple[str, str, list[SliceSpec]]:
    """(source, description, specs) of a shipped suite's recipe."""
    from diwbench.data.dataset import procedural_dataset, procedural_specs

    if name not in RECIPES:
        raise SuiteError(f"no recipe for suite {name!r}; the recipes: {', '.join(RECIPES)} (or --from-folder DIR)")
    source, description = RECIPES[name]
    if name == "thingi10k":
        from diwbench.data.mesh_folder import mesh_folder_specs

        root = mesh_root("paper", data_dir, name)
        table = root.parent / "paper_slices.csv"
        if not table.is_file():
            raise SuiteError(f"suite {name}: no paper_slices.csv beside {root}")
        return source, description, mesh_folder_specs(root, table)
    if name == "abc":
        return source, description, procedural_specs(**ABC_DEFAULT)
    return source, description, procedural_dataset(n=96, seed=0).specs_for("held_out")


def folder_specs(folder: str | os.PathLike, table: str | os.PathLike | None = None,
                 height: float = 0.5, scale: float = 0.6) -> list[SliceSpec]:
    """SliceSpecs of a user's mesh folder (e.g. an unpacked ABC chunk) for a `mesh-folder`
    suite: one slice per mesh at `height` and `scale`, or the rows of a slice table."""
    from diwbench.data.mesh_folder import mesh_folder_specs

    return mesh_folder_specs(folder, table, default_height=height, default_scale=scale)
