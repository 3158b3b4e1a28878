"""The slicing pipeline: target region on the bed -> path, images, outline length, thin
features. Host side (numpy / shapely), run before training. Units mm.

Stages (timed in `Slice.timings`, seconds): load (read or generate), section (mesh cut),
place (scale and centre on the bed), paths (offsets, infill, travel), thin (thin features),
raster (target and path images).
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any, Sequence

import numpy as np
import trimesh
from shapely.geometry import MultiPolygon

from diwbench.geometry.config import SliceConfig
from diwbench.geometry.errors import DegenerateGeometryError, SliceTooSmallError
from diwbench.geometry.mesh_io import load_mesh, normalise_mesh
from diwbench.geometry.orientation import orient_region
from diwbench.geometry.paths import PathPlan, PrintPath, plan_path
from diwbench.geometry.raster import rasterize, rasterize_path
from diwbench.geometry.slicing import check_height, check_scale, place_on_bed, section_mesh
from diwbench.geometry.thin_features import ThinFeature, find_thin_features


@dataclasses.dataclass
class Slice:
    """One sliced layer on the bed (all lengths mm, images (R, R) bool indexed [iy, ix]).

    region: the target, oriented MultiPolygon (outers CCW, holes CW).
    plan: path plus the outline region (region offset by -w/2) and infill clip region.
    target_image: filled target; path_image: print segments drawn `path_image_width` wide.
    outline_length_mm: l, the length of the target's boundary (outer rings and holes).
    """

    name: str
    region: MultiPolygon
    plan: PathPlan
    target_image: np.ndarray
    path_image: np.ndarray
    outline_length_mm: float
    target_area_mm2: float
    thin_features: list[ThinFeature]
    config: SliceConfig
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    timings: dict[str, float] = dataclasses.field(default_factory=dict)

    @property
    def path(self) -> PrintPath:
        return self.plan.path

    @property
    def islands(self) -> int:
        return len(self.region.geoms)

    @property
    def holes(self) -> int:
        return sum(len(p.interiors) for p in self.region.geoms)

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary (the fields of `diwbench slice --json`)."""
        return {
            "name": self.name,
            "outline_length_mm": round(self.outline_length_mm, 6),
            "target_area_mm2": round(self.target_area_mm2, 6),
            "printed_length_mm": round(self.path.printed_length, 6),
            "travel_length_mm": round(self.path.travel_length, 6),
            "islands": self.islands,
            "holes": self.holes,
            "segments": len(self.path),
            "thin_features": [f.to_dict() for f in self.thin_features],
            "bounds_mm": [round(v, 4) for v in self.region.bounds],
            "bead_width_mm": self.config.bead_width_mm,
            "bed_size_mm": self.config.bed_size_mm,
            "resolution": self.config.resolution,
            "join": self.config.join,
            **{k: v for k, v in self.meta.items() if k not in ("name",)},
        }


def slice_region(
    region: MultiPolygon,
    config: SliceConfig | None = None,
    name: str = "slice",
    meta: dict[str, Any] | None = None,
    timings: dict[str, float] | None = None,
) -> Slice:
    """Path, images and thin features of a target `region` already placed on the bed.

    Raises DegenerateGeometryError for an empty region, SliceTooSmallError when nothing
    survives the inward offset by w/2 or the target covers no pixel centre.
    """
    cfg = config or SliceConfig()
    timings = dict(timings or {})
    region = orient_region(region, min_area=1e-12)
    if region.is_empty:
        raise DegenerateGeometryError(f"{name}: the target region is empty")
    t = time.perf_counter()
    plan = plan_path(region, cfg)
    timings["paths"] = time.perf_counter() - t
    if plan.outline_region.is_empty or len(plan.path) == 0:
        raise SliceTooSmallError(
            f"{name}: nothing is printable with a {cfg.bead_width_mm:g} mm bead: the slice "
            f"({region.area:.3g} mm^2) is thinner than the bead everywhere"
        )
    t = time.perf_counter()
    thin = find_thin_features(region, cfg.bead_width_mm, arc_tolerance_mm=cfg.arc_tolerance_mm)
    timings["thin"] = time.perf_counter() - t
    t = time.perf_counter()
    target = rasterize(region, cfg.bed_size_mm, cfg.resolution)
    path_img = rasterize_path(plan.path, cfg.path_image_width, cfg.bed_size_mm, cfg.resolution)
    timings["raster"] = time.perf_counter() - t
    if not target.any():
        raise SliceTooSmallError(f"{name}: the target covers no pixel at {cfg.resolution} px over {cfg.bed_size_mm:g} mm")
    return Slice(
        name=name,
        region=region,
        plan=plan,
        target_image=target,
        path_image=path_img,
        outline_length_mm=float(region.length),
        target_area_mm2=float(region.area),
        thin_features=thin,
        config=cfg,
        meta=dict(meta or {}),
        timings=timings,
    )


def slice_mesh(
    mesh: trimesh.Trimesh | str | os.PathLike,
    cut_height: float = 0.5,
    slice_scale: float | None = 0.6,
    rotation_deg: Sequence[float] | np.ndarray | None = None,
    config: SliceConfig | None = None,
    name: str | None = None,
    normalised: bool = False,
) -> Slice:
    """Slice a mesh (object or file path): rotate, normalise to the `mesh_volume_mm` cube, cut
    at `cut_height` (fraction of the z-extent), scale to `slice_scale` of the bed (None: keep
    the volume's scale), centre on the bed, plan the path and rasterise.

    `normalised=True` skips rotation and normalisation (mesh already from `normalise_mesh`).
    """
    cfg = config or SliceConfig()
    timings: dict[str, float] = {}
    cut_height = check_height(cut_height)
    slice_scale = check_scale(slice_scale)
    t = time.perf_counter()
    if isinstance(mesh, (str, os.PathLike)):
        name = name or str(mesh)
        mesh = load_mesh(mesh)
    name = name or "mesh"
    if not normalised:
        mesh = normalise_mesh(mesh, cfg.mesh_volume_mm, rotation_deg, name=name)
    timings["load"] = time.perf_counter() - t
    t = time.perf_counter()
    region, notes = section_mesh(mesh, cut_height, name=name)
    timings["section"] = time.perf_counter() - t
    t = time.perf_counter()
    placed = place_on_bed(region, cfg.bed_size_mm, slice_scale, cfg.simplify_tol_mm, name=name)
    timings["place"] = time.perf_counter() - t
    meta = {
        "source": "mesh",
        "cut_height": cut_height,
        "slice_scale": slice_scale,
        "rotation_deg": None if rotation_deg is None else np.asarray(rotation_deg).tolist(),
        "notes": notes,
    }
    return slice_region(placed, cfg, name=name, meta=meta, timings=timings)
