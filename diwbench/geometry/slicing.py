"""Cross-sections of meshes, and placement of a slice on the bed. Units mm.

`section_mesh` cuts a (normalised) mesh with the plane z = zmin + h (zmax - zmin):
trimesh's `intersections.mesh_plane` gives the cut segments; their end points are merged
within a small tolerance, noded, polygonised (shapely) and kept by the even-odd rule, so
nested rings become holes and islands in holes come out right. Small gaps of open meshes are
bridged; a cross-section that still does not close raises OpenSliceError.

Shells that overlap (a model made of several closed bodies pushed into each other, common in
CAD exports and Thingi10K) would come out as their XOR under the even-odd rule, the overlap a
hole. A mesh of several closed shells is therefore also cut shell by shell: a shell with
outward normals (positive volume) adds its section, one with inward normals (a cavity)
removes it, and where solid shells overlap the slice is their union, with a note that says so
and how much area the overlap holds.

`place_on_bed` scales a slice so its larger bounding-box side spans `slice_scale` x L and
centres it on the bed centre (L/2, L/2).
"""

from __future__ import annotations

import math

import numpy as np
import shapely
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from shapely import affinity
from shapely.geometry import MultiPolygon

from diwbench.geometry.errors import (
    BedFitError,
    DegenerateGeometryError,
    EmptySliceError,
    OpenSliceError,
    ParameterError,
)
from diwbench.geometry.orientation import orient_region

HEIGHT_MARGIN = 1e-3
"""Heights are clamped to [HEIGHT_MARGIN, 1 - HEIGHT_MARGIN] of the z-extent, so that h = 0 or 1
cuts just inside a flat bottom or top face instead of on its plane (where a cut is undefined)."""

MERGE_TOL = 1e-7
"""Cut end points closer than this fraction of the mesh extent are one point."""

GAP_TOL = 2e-3
"""Open chains whose ends are closer than this fraction of the mesh extent are bridged."""

OPEN_FRACTION_MAX = 0.01
"""Open (dangling) cut length up to this fraction of the total is dropped (with a note);
beyond it the slice is an OpenSliceError."""


def check_height(cut_height: float, field: str = "cut_height") -> float:
    """Validate a height fraction in [0, 1]."""
    if isinstance(cut_height, bool) or not isinstance(cut_height, (int, float)) or not math.isfinite(cut_height):
        raise ParameterError(f"{field}: expected a fraction of the z-extent in [0, 1], got {cut_height!r}")
    if not 0.0 <= cut_height <= 1.0:
        raise ParameterError(f"{field}: expected a fraction of the z-extent in [0, 1], got {cut_height}")
    return float(cut_height)


def check_scale(slice_scale: float | None, field: str = "slice_scale") -> float | None:
    """Validate a slice scale in (0, 1] (fraction of the bed side spanned by the slice)."""
    if slice_scale is None:
        return None
    if isinstance(slice_scale, bool) or not isinstance(slice_scale, (int, float)) or not math.isfinite(slice_scale):
        raise ParameterError(f"{field}: expected a fraction of the bed in (0, 1], got {slice_scale!r}")
    if not 0.0 < slice_scale <= 1.0:
        raise ParameterError(f"{field}: expected a fraction of the bed in (0, 1], got {slice_scale}")
    return float(slice_scale)


def _merge_points(points: np.ndarray, tol: float) -> np.ndarray:
    """Label of each point after merging points within `tol` (connected components)."""
    tree = cKDTree(points)
    pairs = tree.query_pairs(tol, output_type="ndarray")
    n = len(points)
    if len(pairs) == 0:
        return np.arange(n)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return labels


def _even_odd_faces(faces: list, segs: np.ndarray) -> list:
    """Faces whose interior point has an odd crossing count of a +x ray with the segments."""
    keep = []
    a, b = segs[:, 0], segs[:, 1]
    for face in faces:
        p = face.representative_point()
        px, py = p.x, p.y
        straddle = (a[:, 1] > py) != (b[:, 1] > py)
        if not np.any(straddle):
            continue
        sa, sb = a[straddle], b[straddle]
        t = (py - sa[:, 1]) / (sb[:, 1] - sa[:, 1])
        x = sa[:, 0] + t * (sb[:, 0] - sa[:, 0])
        if int(np.count_nonzero(x > px)) % 2 == 1:
            keep.append(face)
    return keep


def section_mesh(mesh: trimesh.Trimesh, cut_height: float, name: str = "mesh") -> tuple[MultiPolygon, list[str]]:
    """Cross-section of `mesh` at height fraction `cut_height`, in the mesh's x-y frame.

    Returns (oriented MultiPolygon, notes). Raises EmptySliceError, OpenSliceError or
    DegenerateGeometryError naming `name` and the height.
    """
    cut_height = check_height(cut_height)
    notes: list[str] = []
    lo, hi = mesh.bounds
    extent = float(np.max(hi - lo))
    dz = float(hi[2] - lo[2])
    if dz <= 0.0:
        raise DegenerateGeometryError(f"{name}: the mesh is flat along z")
    h = min(max(cut_height, HEIGHT_MARGIN), 1.0 - HEIGHT_MARGIN)
    z = float(lo[2] + h * dz)
    # keep the plane off vertices: cuts through vertices and coplanar faces are ill-defined
    vz = np.asarray(mesh.vertices[:, 2])
    tol_z = 1e-7 * extent
    for attempt in range(8):
        if not np.any(np.abs(vz - z) < tol_z):
            break
        z += (attempt + 1) * 7.3e-7 * extent * (-1.0) ** attempt
    where = f"{name} at cut_height {cut_height:g}"
    region = _section_at(mesh, z, where, extent, notes)
    return _union_of_overlapping_shells(mesh, z, where, extent, region, notes), notes


OVERLAP_AREA_TOL = 1e-6
"""Overlaps of solid shells smaller than this fraction of extent^2 are ignored (round-off)."""


def _union_of_overlapping_shells(mesh: trimesh.Trimesh, z: float, where: str, extent: float, region: MultiPolygon,
                                 notes: list[str]) -> MultiPolygon:
    """`region` (the even-odd section) unless the mesh is several closed shells of which solid
    ones overlap at z: then the solids' union less the cavities', and a note."""
    merged = mesh.copy()
    merged.merge_vertices()
    bodies = [b for b in merged.split(only_watertight=False) if b.bounds[0][2] < z < b.bounds[1][2]]
    if len(bodies) < 2 or not all(b.is_watertight for b in bodies):
        return region
    solids, cavities = [], []
    inside_out = all(b.volume < 0 for b in bodies)  # every normal inward: the whole mesh is inside out
    for b in bodies:
        try:
            part = _section_at(b, z, where, extent, [])
        except (EmptySliceError, DegenerateGeometryError, OpenSliceError):
            continue
        (solids if inside_out or b.volume > 0 else cavities).append(part)
    if len(solids) < 2:
        return region
    overlap = sum(p.area for p in solids) - shapely.union_all(solids).area
    if overlap <= OVERLAP_AREA_TOL * extent * extent:
        return region
    union = shapely.union_all(solids)
    if cavities:
        union = union.difference(shapely.union_all(cavities))
    union = orient_region(union, min_area=1e-10 * extent * extent)
    if union.is_empty:
        return region
    notes.append(f"{len(solids)} shells overlap in this cross-section ({overlap:.3g} mm^2 of overlap): sliced as "
                 f"their union (the even-odd rule would have left the overlap empty)")
    return union


def _section_at(mesh: trimesh.Trimesh, z: float, where: str, extent: float, notes: list[str]) -> MultiPolygon:
    """The even-odd cross-section of `mesh` with the plane at height z (mesh units)."""
    lines = trimesh.intersections.mesh_plane(mesh, plane_normal=[0.0, 0.0, 1.0], plane_origin=[0.0, 0.0, z])
    if len(lines) == 0:
        raise EmptySliceError(f"{where}: the plane does not cut the mesh (empty cross-section)")
    pts = np.asarray(lines, dtype=np.float64)[:, :, :2].reshape(-1, 2)
    labels = _merge_points(pts, MERGE_TOL * extent)
    # representative coordinate of each merged point: the first occurrence
    uniq, first = np.unique(labels, return_index=True)
    coord = np.zeros((labels.max() + 1, 2))
    coord[uniq] = pts[first]
    edges = labels.reshape(-1, 2)
    edges = edges[edges[:, 0] != edges[:, 1]]
    if len(edges) == 0:
        raise DegenerateGeometryError(f"{where}: the cross-section collapses to points")
    # duplicated segments (non-manifold walls) cancel under even-odd: keep odd multiplicities
    key = np.sort(edges, axis=1)
    key, counts = np.unique(key, axis=0, return_counts=True)
    edges = key[counts % 2 == 1]
    if len(edges) == 0:
        raise DegenerateGeometryError(f"{where}: the cross-section's segments cancel out")
    # bridge small gaps between open chain ends (degree-1 points)
    degree = np.bincount(edges.ravel(), minlength=len(coord))
    ends = np.flatnonzero(degree % 2 == 1)
    if len(ends):
        tree = cKDTree(coord[ends])
        dist, idx = tree.query(coord[ends], k=2)
        used: set[int] = set()
        bridges = []
        for i in np.argsort(dist[:, 1]):
            j = int(idx[i, 1])
            if dist[i, 1] > GAP_TOL * extent or i in used or j in used:
                continue
            if int(idx[j, 1]) != i:  # mutual nearest only
                continue
            used.update((int(i), j))
            bridges.append((ends[i], ends[j]))
        if bridges:
            edges = np.vstack([edges, np.asarray(bridges)])
            notes.append(f"bridged {len(bridges)} gap(s) of up to {GAP_TOL * extent:.3g} mm in the cross-section")
    segs = coord[edges]  # (n, 2, 2)
    total = float(np.sum(np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)))
    noded = shapely.node(shapely.multilinestrings(segs))
    faces, cuts, dangles, invalid = shapely.polygonize_full(shapely.get_parts(noded))
    open_len = float(shapely.length(cuts) + shapely.length(dangles) + shapely.length(invalid))
    if total <= 0.0:
        raise DegenerateGeometryError(f"{where}: the cross-section has zero length")
    if open_len > OPEN_FRACTION_MAX * total:
        raise OpenSliceError(
            f"{where}: the cross-section does not close ({100 * open_len / total:.1f}% of its "
            f"{total:.3g} mm of cut is open; the mesh is not watertight there)"
        )
    if open_len > 0.0:
        notes.append(f"dropped {open_len:.3g} mm of open cut ({100 * open_len / total:.2f}%)")
    kept = _even_odd_faces(list(shapely.get_parts(faces)), segs)
    if not kept:
        raise DegenerateGeometryError(f"{where}: the cross-section encloses no area")
    region = orient_region(shapely.union_all(kept), min_area=1e-10 * extent * extent)
    if region.is_empty or region.area <= 1e-8 * extent * extent:
        raise DegenerateGeometryError(f"{where}: the cross-section has (near) zero area")
    return region


def place_on_bed(
    region: MultiPolygon,
    bed_size_mm: float,
    slice_scale: float | None = None,
    simplify_tol_mm: float = 0.0,
    name: str = "slice",
) -> MultiPolygon:
    """Scale `region` uniformly so its larger bounding-box side is slice_scale x bed_size_mm
    (None keeps its size), simplify (tolerance in bed mm), and move its bounding-box centre
    to the bed centre (L/2, L/2).

    Raises BedFitError if the result leaves [0, L]^2, DegenerateGeometryError if nothing is left.
    """
    slice_scale = check_scale(slice_scale)
    if region.is_empty:
        raise DegenerateGeometryError(f"{name}: empty region")
    x0, y0, x1, y1 = region.bounds
    size = max(x1 - x0, y1 - y0)
    if size <= 0.0:
        raise DegenerateGeometryError(f"{name}: the slice has zero extent")
    factor = 1.0 if slice_scale is None else slice_scale * bed_size_mm / size
    placed = affinity.scale(region, factor, factor, origin=(0.0, 0.0))
    if simplify_tol_mm > 0.0:
        placed = orient_region(placed.simplify(simplify_tol_mm, preserve_topology=True), min_area=1e-9)
        if placed.is_empty:
            raise DegenerateGeometryError(f"{name}: nothing left after simplification")
    # exact size and centre after simplification
    x0, y0, x1, y1 = placed.bounds
    size = max(x1 - x0, y1 - y0)
    f2 = 1.0 if slice_scale is None else slice_scale * bed_size_mm / size
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    placed = affinity.affine_transform(placed, [f2, 0.0, 0.0, f2, bed_size_mm / 2 - f2 * cx, bed_size_mm / 2 - f2 * cy])
    placed = orient_region(placed, min_area=1e-9)
    if placed.is_empty:
        raise DegenerateGeometryError(f"{name}: nothing left after placement")
    bx0, by0, bx1, by1 = placed.bounds
    eps = 1e-9 * bed_size_mm
    if bx0 < -eps or by0 < -eps or bx1 > bed_size_mm + eps or by1 > bed_size_mm + eps:
        raise BedFitError(
            f"{name}: the slice spans {bx1 - bx0:.2f} x {by1 - by0:.2f} mm and does not fit the "
            f"{bed_size_mm:g} mm bed; pass a slice_scale <= 1"
        )
    return placed
