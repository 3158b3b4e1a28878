"""Mesh-folder datasets: a directory of mesh files plus a slice table. Units mm.

Slice table: CSV with a header containing `mesh` (file id), `cut_height` (fraction of the
z-extent, [0, 1]) and `slice_scale` (fraction of the bed spanned by the slice's larger side,
(0, 1]); other columns (e.g. `mesh_file_present`) are ignored. This is the format of the
paper's `paper_slices.csv`. Without a table, every mesh file gives one slice at
`default_height`, `default_scale`.

File ids: a mesh file is found under the folder (recursively) by its id, so that flat
folders (`12.stl`), Thingi10K downloads (`raw_meshes/12.stl`, `12.obj`) and ABC downloads
(`00000012/00000012_<hash>_trimesh_000.obj`) all work. A file's ids are its stem, the part of
its stem before the first `_`, and its folder's name when that is all digits; digit-only ids
are compared without leading zeros ("00000012" == "12").
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

from diwbench.data.specs import SliceSpec
from diwbench.geometry.errors import ParameterError
from diwbench.geometry.mesh_io import MESH_EXTENSIONS

TABLE_COLUMNS = ("mesh", "cut_height", "slice_scale")


def normalise_id(text: str) -> str:
    """'00000012' -> '12'; other ids unchanged (stripped)."""
    text = str(text).strip()
    return str(int(text)) if text.isdigit() else text


def file_ids(path: Path) -> list[str]:
    """The ids under which a mesh file can be named in a slice table (see module doc)."""
    ids = [path.stem]
    head = path.stem.split("_", 1)[0]
    if head != path.stem:
        ids.append(head)
    if path.parent.name.isdigit():
        ids.append(path.parent.name)
    return list(dict.fromkeys(normalise_id(i) for i in ids))


def index_mesh_files(root: str | os.PathLike) -> dict[str, Path]:
    """{id: path} of every mesh file under `root` (first file in sorted order wins an id)."""
    root = Path(root)
    if not root.is_dir():
        raise ParameterError(f"{root}: mesh folder not found (expected a directory of mesh files)")
    index: dict[str, Path] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        for fn in sorted(filenames):
            p = Path(dirpath) / fn
            if p.suffix.lower() in MESH_EXTENSIONS:
                for i in file_ids(p):
                    index.setdefault(i, p)
    return index


def _number(value: str, field: str, where: str, allow_empty: bool = False) -> float | None:
    value = (value or "").strip()
    if not value:
        if allow_empty:
            return None
        raise ParameterError(f"{where}: field {field!r} is empty (expected a number)")
    try:
        out = float(value)
    except ValueError:
        raise ParameterError(f"{where}: field {field!r} = {value!r} is not a number") from None
    if not math.isfinite(out):
        raise ParameterError(f"{where}: field {field!r} = {value!r} is not finite")
    return out


def read_slice_table(path: str | os.PathLike) -> list[dict]:
    """Rows of a slice table as dicts {mesh, cut_height, slice_scale, row}; validates the header
    and each number (ParameterError naming the file, row and field). `row` is the 1-based line
    number in the file (header = line 1)."""
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"{path}: slice table not found")
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            header = [h.strip() for h in (reader.fieldnames or [])]
            missing = [c for c in TABLE_COLUMNS if c not in header]
            if missing:
                raise ParameterError(f"{path}: slice table lacks column(s) {', '.join(missing)} (expected columns {', '.join(TABLE_COLUMNS)})")
            rows = []
            for n, raw in enumerate(reader, start=2):
                raw = {(k or "").strip(): v for k, v in raw.items()}
                where = f"{path} line {n}"
                mesh = (raw.get("mesh") or "").strip()
                if not mesh:
                    raise ParameterError(f"{where}: field 'mesh' is empty (expected a mesh file id)")
                rows.append({
                    "mesh": mesh,
                    "cut_height": _number(raw.get("cut_height"), "cut_height", where),
                    "slice_scale": _number(raw.get("slice_scale"), "slice_scale", where, allow_empty=True),
                    "row": n,
                })
    except UnicodeDecodeError:
        raise ParameterError(f"{path}: slice table is not a text CSV file") from None
    return rows


def mesh_folder_specs(
    root: str | os.PathLike,
    table: str | os.PathLike | None = None,
    default_height: float = 0.5,
    default_scale: float | None = 0.6,
) -> list[SliceSpec]:
    """SliceSpecs of a mesh folder (and its slice table, if given). Rows whose mesh has no file
    become specs with `path=None`; building them is a skip ("mesh-load") in the build report."""
    index = index_mesh_files(root)
    specs: list[SliceSpec] = []
    if table is None:
        seen: set[Path] = set()
        for key, p in sorted(index.items(), key=lambda kv: str(kv[1])):
            if p in seen:
                continue
            seen.add(p)
            specs.append(SliceSpec(key=file_ids(p)[0], source="mesh", path=str(p), cut_height=default_height,
                                   slice_scale=default_scale, origin=str(p)))
        return specs
    for row in read_slice_table(table):
        key = normalise_id(row["mesh"])
        p = index.get(key)
        specs.append(SliceSpec(key=key, source="mesh", path=None if p is None else str(p), cut_height=row["cut_height"],
                               slice_scale=row["slice_scale"],
                               origin=f"{Path(table).name} line {row['row']}" + ("" if p else f" (folder {root})")))
    return specs
