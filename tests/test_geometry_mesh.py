"""Slicing meshes: sections with holes and islands, rotation, normalisation, and the errors
for bad input (missing / unreadable / not a mesh, empty, open, degenerate, too small)."""

import math

import numpy as np
import pytest
import trimesh
from shapely.geometry import box

from diwbench.geometry import (
    BedFitError,
    DegenerateGeometryError,
    EmptySliceError,
    MeshLoadError,
    OpenSliceError,
    ParameterError,
    SliceConfig,
    SliceError,
    SliceTooSmallError,
    check_orientation,
    find_thin_features,
    orient_region,
    slice_mesh,
    slice_region,
)


def _save(mesh, tmp_path, name="m.stl"):
    p = tmp_path / name
    mesh.export(p)
    return p


def test_annulus_mesh_file_has_one_hole(tmp_path):
    mesh = trimesh.creation.annulus(r_min=2.0, r_max=5.0, height=3.0, sections=96)
    sl = slice_mesh(_save(mesh, tmp_path), cut_height=0.5, slice_scale=0.5)
    assert (sl.islands, sl.holes) == (1, 1)
    assert check_orientation(sl.region)
    x0, y0, x1, y1 = sl.region.bounds
    assert max(x1 - x0, y1 - y0) == pytest.approx(0.5 * 18, rel=1e-3)
    assert ((x0 + x1) / 2, (y0 + y1) / 2) == pytest.approx((9.0, 9.0), abs=1e-6)
    # scaled by 9 / 10: radii 4.5 and 1.8
    assert sl.target_area_mm2 == pytest.approx(math.pi * (4.5**2 - 1.8**2), rel=0.01)
    assert sl.outline_length_mm == pytest.approx(2 * math.pi * (4.5 + 1.8), rel=0.01)


def test_nested_rings_even_odd():
    outer = trimesh.creation.annulus(r_min=4.0, r_max=6.0, height=2.0, sections=64)
    inner = trimesh.creation.annulus(r_min=1.0, r_max=2.5, height=2.0, sections=64)
    sl = slice_mesh(trimesh.util.concatenate([outer, inner]), 0.5, 0.6)
    assert (sl.islands, sl.holes) == (2, 2)


def test_rotation_changes_the_section():
    mesh = trimesh.creation.box(extents=(10.0, 6.0, 4.0))
    flat = slice_mesh(mesh, 0.5, 0.5)
    x0, y0, x1, y1 = flat.region.bounds
    assert (x1 - x0, y1 - y0) == pytest.approx((9.0, 5.4), abs=1e-6)
    upright = slice_mesh(mesh, 0.5, 0.5, rotation_deg=(90.0, 0.0, 0.0))  # y -> z
    x0, y0, x1, y1 = upright.region.bounds
    assert (x1 - x0, y1 - y0) == pytest.approx((9.0, 3.6), abs=1e-6)


def test_heights_at_the_extremes_cut_inside():
    mesh = trimesh.creation.box(extents=(10.0, 6.0, 4.0))
    for h in (0.0, 1.0):
        sl = slice_mesh(mesh, h, 0.5)
        assert sl.target_area_mm2 == pytest.approx(9.0 * 5.4, rel=1e-3)


def test_cut_through_vertices_is_robust():
    # the cut plane passes exactly through a ring of vertices
    mesh = trimesh.creation.cylinder(radius=3.0, height=4.0, sections=48)
    v = mesh.vertices.copy()
    mesh = trimesh.Trimesh(np.vstack([v, [[0, 0, 0]]]), mesh.faces)  # extent unchanged
    sl = slice_mesh(mesh, 0.5, 0.5)
    assert sl.islands == 1 and sl.holes == 0


def test_missing_file():
    with pytest.raises(MeshLoadError, match="nope.stl: no such file"):
        slice_mesh("/nonexistent/nope.stl")


def test_not_a_mesh(tmp_path):
    bad = tmp_path / "garbage.stl"
    bad.write_bytes(b"\x00\x01 this is not an stl file at all" * 3)
    with pytest.raises(MeshLoadError, match="garbage.stl"):
        slice_mesh(bad)
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    with pytest.raises(MeshLoadError, match="not a mesh file"):
        slice_mesh(txt)
    folder = tmp_path / "folder.stl"
    folder.mkdir()
    with pytest.raises(MeshLoadError, match="folder.stl: not a file"):
        slice_mesh(folder)
    empty = tmp_path / "empty.stl"
    empty.write_bytes(b"")
    with pytest.raises(MeshLoadError, match="empty.stl"):
        slice_mesh(empty)


def test_unreadable_file(tmp_path, monkeypatch):
    p = _save(trimesh.creation.box(), tmp_path)
    # permissions do not stop root, so simulate the failed access check
    monkeypatch.setattr("diwbench.geometry.mesh_io.os.access", lambda path, mode: False)
    with pytest.raises(MeshLoadError, match="m.stl: not readable"):
        slice_mesh(p)


def test_empty_slice_between_bodies():
    a = trimesh.creation.box(extents=(4, 4, 1))
    b = trimesh.creation.box(extents=(4, 4, 1))
    b.apply_translation((0, 0, 3))
    with pytest.raises(EmptySliceError, match="cut_height 0.5"):
        slice_mesh(trimesh.util.concatenate([a, b]), 0.5, 0.5, name="two-boxes")


def test_open_slice():
    mesh = trimesh.creation.box(extents=(6, 4, 4))
    keep = ~(mesh.face_normals[:, 0] > 0.5)  # remove the +x wall
    with pytest.raises(OpenSliceError, match="open-box.*does not close"):
        slice_mesh(trimesh.Trimesh(mesh.vertices, mesh.faces[keep]), 0.5, 0.5, name="open-box")


def test_flat_mesh_is_degenerate():
    tri = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(DegenerateGeometryError, match="flat"):
        slice_mesh(tri, 0.5, 0.5, name="flat")


def test_bad_parameters():
    mesh = trimesh.creation.box()
    with pytest.raises(ParameterError, match="cut_height"):
        slice_mesh(mesh, 1.5)
    with pytest.raises(ParameterError, match="slice_scale"):
        slice_mesh(mesh, 0.5, 0.0)
    with pytest.raises(ParameterError, match="slice_scale"):
        slice_mesh(mesh, 0.5, 1.2)
    with pytest.raises(ParameterError, match="rotation"):
        slice_mesh(mesh, 0.5, 0.5, rotation_deg=(1.0, 2.0))
    with pytest.raises(ParameterError, match="bead_width_mm"):
        SliceConfig(bead_width_mm=-1)
    with pytest.raises(ParameterError, match="join"):
        SliceConfig(join="bevel")


def test_native_scale_too_big_for_bed():
    with pytest.raises(BedFitError, match="does not fit"):
        slice_mesh(trimesh.creation.box(extents=(10, 10, 1)), 0.5, None)  # 22 mm > 18 mm bed


def test_too_small_and_degenerate_regions():
    with pytest.raises(SliceTooSmallError, match="thinner than the bead"):
        slice_region(orient_region(box(8.0, 8.0, 8.5, 8.5)), name="tiny")
    with pytest.raises(DegenerateGeometryError):
        slice_region(orient_region(box(8.0, 8.0, 8.0, 9.0)), name="zero-area")
    assert issubclass(SliceTooSmallError, ValueError) and issubclass(SliceTooSmallError, SliceError)


def test_thin_features_reported_not_lost():
    base = box(4, 4, 12, 8)
    rib = box(7.0, 8.0, 7.4, 12.0)  # 0.4 mm wide, thinner than the 0.6 mm bead
    speck = box(14.0, 4.0, 14.4, 6.0)  # an island narrower than the bead
    region = orient_region(base.union(rib).union(speck))
    sl = slice_region(region)
    feats = {f.kind: f for f in sl.thin_features}
    assert set(feats) == {"narrow", "island"}
    rib_f, speck_f = feats["narrow"], feats["island"]
    assert rib_f.centroid[0] == pytest.approx(7.2, abs=0.05) and 9.5 < rib_f.centroid[1] < 10.5
    assert rib_f.width_mm == pytest.approx(0.4, abs=0.05)
    assert speck_f.centroid == pytest.approx((14.2, 5.0), abs=0.05)
    # the target keeps them (never silently lost); the speck has no outline
    assert sl.target_image[int(10.0 / (18 / 512)), int(7.2 / (18 / 512))]
    assert sl.islands == 2 and len(sl.plan.outline_region.geoms) == 1
    # a plain square has none (its 90 degree corners are not thin features)
    assert find_thin_features(orient_region(box(4, 4, 14, 14)), 0.6) == []
