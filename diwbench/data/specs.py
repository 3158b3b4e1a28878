"""What one slice of a dataset is (`SliceSpec`) and how it is built into a `Slice`."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import trimesh
from shapely import affinity

from diwbench.data.procedural import make_shape, parse_shape_spec
from diwbench.geometry.config import SliceConfig
from diwbench.geometry.errors import MeshLoadError, ParameterError
from diwbench.geometry.mesh_io import load_mesh, normalise_mesh
from diwbench.geometry.pipeline import Slice, slice_mesh, slice_region
from diwbench.geometry.slicing import check_height, check_scale, place_on_bed


@dataclasses.dataclass(frozen=True)
class SliceSpec:
    """One slice to build. Lengths mm, angles degrees.

    key: the split unit (mesh id, or procedural instance "gear:12#7"); a key is in one split.
    source: "procedural" (shape, seed, difficulty) or "mesh" (path, cut_height).
    slice_scale: fraction of the bed side spanned by the slice's larger side (None: native
      size for shapes; meshes keep the 22 mm volume scale).
    rotation_deg: (rx, ry, rz); for shapes only rz (in-plane) is used.
    origin: where the spec came from, for error messages (e.g. "table.csv row 12").
    """

    key: str
    source: str
    shape: str | None = None
    seed: int | None = None
    difficulty: float | None = None
    path: str | None = None
    cut_height: float = 0.5
    slice_scale: float | None = None
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    origin: str = ""

    @property
    def name(self) -> str:
        if self.source == "mesh":
            scale = "native" if self.slice_scale is None else f"{self.slice_scale:g}"
            return f"{self.key}@h{self.cut_height:g},s{scale}"
        return self.key

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


def procedural_spec(shape: str, seed: int | None = None, difficulty: float | None = None,
                    slice_scale: float | None = None, rotation_deg: float = 0.0) -> SliceSpec:
    """A SliceSpec of one procedural shape (key NAME[:ARG]#SEED, or NAME[:ARG] when seed is None)."""
    parse_shape_spec(shape)
    key = shape if seed is None else f"{shape}#{seed}"
    return SliceSpec(key=key, source="procedural", shape=shape, seed=seed, difficulty=difficulty,
                     slice_scale=slice_scale, rotation_deg=(0.0, 0.0, float(rotation_deg)))


def build_slice(spec: SliceSpec, config: SliceConfig | None = None, mesh_cache: dict | None = None) -> Slice:
    """Build one Slice from its spec. Raises a SliceError (naming the spec) on bad input.

    mesh_cache: optional dict reused across calls, {(path, rotation): normalised mesh}.
    """
    cfg = config or SliceConfig()
    meta = {"key": spec.key, **spec.to_dict()}
    if spec.source == "procedural":
        t = time.perf_counter()
        region = make_shape(spec.shape, spec.seed, spec.difficulty, cfg.bead_width_mm)
        if spec.rotation_deg[2]:
            region = affinity.rotate(region, spec.rotation_deg[2], origin=(0, 0))
        timings = {"load": time.perf_counter() - t, "section": 0.0}
        t = time.perf_counter()
        placed = place_on_bed(region, cfg.bed_size_mm, spec.slice_scale, cfg.simplify_tol_mm, name=spec.name)
        timings["place"] = time.perf_counter() - t
        return slice_region(placed, cfg, name=spec.name, meta=meta, timings=timings)
    if spec.source == "mesh":
        where = f"{spec.origin}: " if spec.origin else ""
        if spec.path is None:
            raise MeshLoadError(f"{where}mesh {spec.key}: no mesh file with this id")
        check_height(spec.cut_height, f"{where}cut_height")
        check_scale(spec.slice_scale, f"{where}slice_scale")
        t = time.perf_counter()
        ck = (spec.path, tuple(spec.rotation_deg), cfg.mesh_volume_mm)
        mesh: trimesh.Trimesh | None = None if mesh_cache is None else mesh_cache.get(ck)
        if mesh is None:
            mesh = normalise_mesh(load_mesh(spec.path), cfg.mesh_volume_mm, spec.rotation_deg, name=spec.path)
            if mesh_cache is not None:
                mesh_cache[ck] = mesh
        load_s = time.perf_counter() - t
        out = slice_mesh(mesh, spec.cut_height, spec.slice_scale, None, cfg, name=f"{where}{spec.path}", normalised=True)
        out.name = spec.name
        out.timings["load"] = load_s
        out.meta.update(meta)
        return out
    raise ParameterError(f"source: expected 'procedural' or 'mesh', got {spec.source!r}")
