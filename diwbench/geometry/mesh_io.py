"""Mesh loading (STL / OBJ / PLY / OFF via trimesh), rotation and normalisation. Units mm.

Mesh files carry arbitrary units and scales; `normalise_mesh` centres a mesh on its bounding
box and scales it uniformly so its largest extent is `size_mm` (the paper's 22 mm volume).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from diwbench.geometry.errors import DegenerateGeometryError, MeshLoadError, ParameterError

MESH_EXTENSIONS = (".stl", ".obj", ".ply", ".off")
"""File suffixes read as meshes (case-insensitive)."""


def load_mesh(path: str | os.PathLike) -> trimesh.Trimesh:
    """Read one triangle mesh; a multi-body scene is concatenated into one mesh.

    Vertices are not merged (process=False): the slicer merges cut points itself, and this
    halves the load time of large STL files.

    Raises MeshLoadError (naming the file) when it is missing, unreadable, not a mesh, or has
    no triangles.
    """
    path = Path(path)
    if not path.exists():
        raise MeshLoadError(f"{path}: no such file")
    if not path.is_file():
        raise MeshLoadError(f"{path}: not a file")
    if path.suffix.lower() not in MESH_EXTENSIONS:
        raise MeshLoadError(f"{path}: not a mesh file (expected one of {', '.join(MESH_EXTENSIONS)})")
    if not os.access(path, os.R_OK):
        raise MeshLoadError(f"{path}: not readable (permission denied)")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise MeshLoadError(f"{path}: could not be read as a mesh ({type(exc).__name__}: {exc})") from None
    if isinstance(loaded, trimesh.Scene):  # pragma: no cover - force="mesh" concatenates
        loaded = loaded.to_mesh()
    if not isinstance(loaded, trimesh.Trimesh) or len(getattr(loaded, "faces", ())) == 0:
        raise MeshLoadError(f"{path}: not a triangle mesh (no faces found)")
    if not np.all(np.isfinite(loaded.vertices)):
        raise MeshLoadError(f"{path}: mesh has non-finite vertex coordinates")
    return loaded


def rotation_matrix(rotation_deg: Sequence[float] | np.ndarray | None) -> np.ndarray:
    """4x4 homogeneous rotation from (rx, ry, rz) degrees about the fixed x, y, z axes (applied
    in that order), or from a 3x3 / 4x4 rotation matrix; None is the identity."""
    if rotation_deg is None:
        return np.eye(4)
    arr = np.asarray(rotation_deg, dtype=np.float64)
    if arr.shape == (3,):
        if not np.all(np.isfinite(arr)):
            raise ParameterError(f"rotation: expected finite angles in degrees, got {tuple(arr)}")
        return trimesh.transformations.euler_matrix(*np.radians(arr), axes="sxyz")
    if arr.shape in ((3, 3), (4, 4)):
        rot = arr[:3, :3]
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or not math.isclose(np.linalg.det(rot), 1.0, abs_tol=1e-6):
            raise ParameterError("rotation: the matrix is not a proper rotation (orthonormal, det 1)")
        out = np.eye(4)
        out[:3, :3] = rot
        return out
    raise ParameterError(f"rotation: expected 3 angles (deg) or a 3x3/4x4 matrix, got shape {arr.shape}")


def normalise_mesh(
    mesh: trimesh.Trimesh,
    size_mm: float = 22.0,
    rotation_deg: Sequence[float] | np.ndarray | None = None,
    name: str = "mesh",
) -> trimesh.Trimesh:
    """A rotated copy of `mesh`, centred on its bounding box at the origin, scaled uniformly so
    that its largest extent is `size_mm`. Raises DegenerateGeometryError for a flat or empty mesh."""
    rot = rotation_matrix(rotation_deg)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.allclose(rot, np.eye(4)):
        vertices = vertices @ rot[:3, :3].T
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    extent = float(np.max(hi - lo))
    if not math.isfinite(extent) or extent <= 0.0:
        raise DegenerateGeometryError(f"{name}: the mesh has zero extent")
    if float(hi[2] - lo[2]) <= 1e-9 * extent:
        raise DegenerateGeometryError(f"{name}: the mesh is flat along z (no thickness to slice)")
    vertices = (vertices - (lo + hi) / 2.0) * (size_mm / extent)
    return trimesh.Trimesh(vertices=vertices, faces=np.asarray(mesh.faces), process=False)
