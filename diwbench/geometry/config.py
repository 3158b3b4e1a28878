"""Slicing configuration (host side, plain Python): bead, bed, raster and path options. Units mm."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from diwbench.geometry.errors import ParameterError

JOINS = ("miter", "round")

DEFAULT_BED_SIZE_MM = 18.0
DEFAULT_RESOLUTION = 512
MAX_RESOLUTION = 4096
"""The largest image side (pixels): the slicer's rasters hold a few float64 copies of the image,
about 1 GB at 4096 x 4096."""
MAX_BEADS_ACROSS = 2000
"""The most bead widths the bed may span (the path planner's work grows with their square)."""
DEFAULT_BEAD_WIDTH_MM = 0.6
PRINT_STEP_MM = 0.315
PRINT_HEIGHT_MM = 0.254
LIFT_MM = 1.0
MESH_VOLUME_MM = 22.0


@dataclasses.dataclass(frozen=True)
class SliceConfig:
    """Everything that turns a target shape into a path and images (all lengths mm).

    bead_width_mm: deposited bead width w; the outline runs w/2 inside the boundary and infill
      lines are w apart.
    bed_size_mm, resolution: bed side L and image side R (pixels); see `diwbench.geometry.raster`.
    join: pyclipper join type of the offsets, "miter" (sharp corners, cut off beyond
      `miter_limit` * offset) or "round" (arcs within `arc_tolerance_mm`).
    infill_angle_deg: direction of the infill lines, degrees counter-clockwise from +x.
    infill_inset_mm: distance from the outline path to the infill clip boundary; None = w,
      so the infill beads start where the outline bead ends (no overlap, no gap).
    min_infill_run_mm: infill pieces shorter than this are not printed (None = w / 4).
    max_connector_mm: longest zig-zag connector between two infill lines (None = 2.5 w);
      beyond it the run ends and a travel move starts the next one.
    travel_crossing_penalty_mm: cost (mm of extra travel) of crossing one printed segment
      when choosing the order of pieces.
    simplify_tol_mm: tolerance of the polygon simplification after placement on the bed.
    mesh_volume_mm: meshes are first scaled so that their largest extent is this (the paper's
      22 mm volume), then the slice is scaled to `slice_scale` of the bed.
    path_image_width_mm: width of the drawn print path in the path image (None = w: the bead
      footprint).
    print_height_mm, lift_mm: nozzle height above the plate while printing, and the lift of a
      travel move (nozzle up, move, nozzle down).
    """

    bead_width_mm: float = DEFAULT_BEAD_WIDTH_MM
    bed_size_mm: float = DEFAULT_BED_SIZE_MM
    resolution: int = DEFAULT_RESOLUTION
    join: str = "miter"
    miter_limit: float = 2.0
    arc_tolerance_mm: float = 0.005
    infill_angle_deg: float = 0.0
    infill_inset_mm: float | None = None
    min_infill_run_mm: float | None = None
    max_connector_mm: float | None = None
    travel_crossing_penalty_mm: float = 10.0
    simplify_tol_mm: float = 0.01
    mesh_volume_mm: float = MESH_VOLUME_MM
    path_image_width_mm: float | None = None
    print_height_mm: float = PRINT_HEIGHT_MM
    lift_mm: float = LIFT_MM

    def __post_init__(self) -> None:
        for name in ("bead_width_mm", "bed_size_mm", "miter_limit", "arc_tolerance_mm", "mesh_volume_mm"):
            _positive(name, getattr(self, name))
        for name in ("infill_inset_mm", "min_infill_run_mm", "max_connector_mm", "path_image_width_mm"):
            value = getattr(self, name)
            if value is not None:
                _positive(name, value, allow_zero=name in ("infill_inset_mm", "min_infill_run_mm"))
        for name in ("travel_crossing_penalty_mm", "simplify_tol_mm", "print_height_mm", "lift_mm"):
            _positive(name, getattr(self, name), allow_zero=True)
        if (not isinstance(self.resolution, int) or isinstance(self.resolution, bool)
                or not 8 <= self.resolution <= MAX_RESOLUTION):
            raise ParameterError(f"resolution: expected an integer from 8 to {MAX_RESOLUTION} pixels, "
                                 f"got {self.resolution!r}")
        if self.bed_size_mm / self.bead_width_mm > MAX_BEADS_ACROSS:
            raise ParameterError(f"bead_width_mm: expected at least 1/{MAX_BEADS_ACROSS} of the bed "
                                 f"({self.bed_size_mm / MAX_BEADS_ACROSS:.3g} mm on a {self.bed_size_mm:g} mm bed), "
                                 f"got {self.bead_width_mm!r}")
        if self.join not in JOINS:
            raise ParameterError(f"join: expected one of {', '.join(JOINS)}, got {self.join!r}")
        if not math.isfinite(self.infill_angle_deg):
            raise ParameterError(f"infill_angle_deg: expected a finite angle, got {self.infill_angle_deg!r}")
        if self.miter_limit < 1.0:
            raise ParameterError(f"miter_limit: expected >= 1, got {self.miter_limit!r}")

    @property
    def pixel_mm(self) -> float:
        """Side of one pixel, mm."""
        return self.bed_size_mm / self.resolution

    @property
    def infill_inset(self) -> float:
        return self.bead_width_mm if self.infill_inset_mm is None else self.infill_inset_mm

    @property
    def min_infill_run(self) -> float:
        return 0.25 * self.bead_width_mm if self.min_infill_run_mm is None else self.min_infill_run_mm

    @property
    def max_connector(self) -> float:
        return 2.5 * self.bead_width_mm if self.max_connector_mm is None else self.max_connector_mm

    @property
    def path_image_width(self) -> float:
        return self.bead_width_mm if self.path_image_width_mm is None else self.path_image_width_mm

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _positive(name: str, value: Any, allow_zero: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value >= 0 if allow_zero else value > 0)
    if not ok:
        what = "a finite number >= 0" if allow_zero else "a finite number > 0"
        raise ParameterError(f"{name}: expected {what}, got {value!r}")
