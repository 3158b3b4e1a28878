"""Errors of the slicing pipeline: each names the input (file, shape or field) and what was expected.

All derive from `SliceError`, itself a `ValueError`, so callers may catch either. Inside a
dataset build a `SliceError` becomes a skip whose reason (the class's `reason` tag and the
message) is counted in the build report.
"""

from __future__ import annotations


class SliceError(ValueError):
    """Base class: a mesh, shape or parameter could not be turned into a printable slice."""

    reason = "slice-error"


class ParameterError(SliceError):
    """A parameter (height, scale, rotation, bead width, ...) is outside its documented range."""

    reason = "bad-parameter"


class MeshLoadError(SliceError):
    """The mesh file is missing, unreadable, or not a triangle mesh trimesh can read."""

    reason = "mesh-load"


class EmptySliceError(SliceError):
    """The plane at the requested height does not cut the mesh (no cross-section)."""

    reason = "empty-slice"


class OpenSliceError(SliceError):
    """The cross-section does not close into polygons (the mesh is open at that height)."""

    reason = "open-slice"


class DegenerateGeometryError(SliceError):
    """The geometry has no area (flat mesh, zero-area polygons, collapsed rings)."""

    reason = "degenerate"


class SliceTooSmallError(SliceError):
    """The slice is too small or too thin to print with the configured bead width."""

    reason = "too-small"


class BedFitError(SliceError):
    """The placed slice does not fit on the bed [0, L] x [0, L]."""

    reason = "bed-fit"


class SegmentOverflowError(SliceError):
    """A slice's path has more segments than the batch's fixed `max_segments`."""

    reason = "too-many-segments"
