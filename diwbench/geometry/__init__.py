"""Geometry: meshes -> slices -> print paths and bed images (host side: numpy, trimesh,
shapely, pyclipper). Units mm. See docs/slicing.md.

Main entry points:
  slice_mesh(mesh_or_path, cut_height, slice_scale, rotation_deg, config) -> Slice
  slice_region(region_on_bed, config) -> Slice
  SliceConfig: bead width, bed size, resolution, join type, infill options
"""

from diwbench.geometry.config import SliceConfig
from diwbench.geometry.errors import (
    BedFitError,
    DegenerateGeometryError,
    EmptySliceError,
    MeshLoadError,
    OpenSliceError,
    ParameterError,
    SegmentOverflowError,
    SliceError,
    SliceTooSmallError,
)
from diwbench.geometry.mesh_io import load_mesh, normalise_mesh, rotation_matrix
from diwbench.geometry.orientation import check_orientation, is_ccw, orient_region, signed_area
from diwbench.geometry.paths import (
    ROLE_INFILL,
    ROLE_OUTLINE,
    ROLE_TRAVEL,
    SEG_PRINT,
    SEG_TRAVEL,
    PathPlan,
    PrintPath,
    Segment,
    plan_path,
)
from diwbench.geometry.pipeline import Slice, slice_mesh, slice_region
from diwbench.geometry.raster import pixel_centres, rasterize, rasterize_path
from diwbench.geometry.slicing import place_on_bed, section_mesh
from diwbench.geometry.thin_features import ThinFeature, find_thin_features

__all__ = [
    "BedFitError", "DegenerateGeometryError", "EmptySliceError", "MeshLoadError", "OpenSliceError",
    "ParameterError", "SegmentOverflowError", "SliceError", "SliceTooSmallError", "SliceConfig",
    "load_mesh", "normalise_mesh", "rotation_matrix", "check_orientation", "is_ccw", "orient_region",
    "signed_area", "ROLE_INFILL", "ROLE_OUTLINE", "ROLE_TRAVEL", "SEG_PRINT", "SEG_TRAVEL", "PathPlan",
    "PrintPath", "Segment", "plan_path", "Slice", "slice_mesh", "slice_region", "pixel_centres",
    "rasterize", "rasterize_path", "place_on_bed", "section_mesh", "ThinFeature", "find_thin_features",
]
