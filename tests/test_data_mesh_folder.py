"""Mesh-folder datasets: slice tables, Thingi10K and ABC layouts by file id, skips with
reasons, and table errors that name the file, line and field."""

import pytest
import trimesh

from diwbench.data import index_mesh_files, mesh_folder_dataset, read_slice_table
from diwbench.geometry import ParameterError


@pytest.fixture()
def folder(tmp_path):
    root = tmp_path / "meshes"
    (root / "raw_meshes").mkdir(parents=True)
    trimesh.creation.annulus(1.0, 3.0, 2.0).export(root / "raw_meshes" / "12.stl")  # Thingi10K
    abc = root / "00000034"
    abc.mkdir()
    trimesh.creation.box(extents=(4, 3, 2)).export(abc / "00000034_58e5f7a3b3e4_trimesh_000.obj")  # ABC
    trimesh.creation.cylinder(2.0, 3.0).export(root / "cyl.ply")
    (root / "broken.stl").write_bytes(b"solid nothing here\n")
    table = tmp_path / "slices.csv"
    table.write_text(
        "mesh,cut_height,slice_scale,mesh_file_present\n"
        "12,0.5,0.6,1\n12,0.25,0.5,1\n34,0.5,0.7,1\ncyl,0.9,0.4,1\n99,0.5,0.6,0\nbroken,0.5,0.6,1\n"
    )
    return root, table


def test_index_by_file_id(folder):
    root, _ = folder
    idx = index_mesh_files(root)
    assert idx["12"].name == "12.stl"
    assert idx["34"].name.startswith("00000034_") and idx["00000034_58e5f7a3b3e4_trimesh_000"] == idx["34"]
    assert idx["cyl"].suffix == ".ply"


def test_table_dataset_builds_and_skips_with_reasons(folder):
    root, table = folder
    ds = mesh_folder_dataset(root, table)
    assert ds.name == "meshes:meshes+slices" and len(ds.specs) == 6
    assert [s.key for s in ds.specs] == ["12", "12", "34", "cyl", "99", "broken"]
    slices, report = ds.build("all")
    assert report.built == 4 and report.reasons == {"mesh-load": 2}
    msgs = " | ".join(m for _, _, m in report.skipped)
    assert "slices.csv line 6" in msgs and "mesh 99" in msgs and "broken.stl" in msgs
    by_name = {s.name: s for s in slices}
    assert by_name["12@h0.5,s0.6"].holes == 1
    assert by_name["34@h0.5,s0.7"].region.bounds == pytest.approx((2.7, 4.275, 15.3, 13.725))  # 4 x 3 box, larger side 0.7 * 18


def test_folder_without_table(folder):
    root, _ = folder
    ds = mesh_folder_dataset(root, default_height=0.5, default_scale=0.5)
    assert {s.key for s in ds.specs} == {"12", "00000034_58e5f7a3b3e4_trimesh_000", "cyl", "broken"}
    assert all(s.cut_height == 0.5 and s.slice_scale == 0.5 for s in ds.specs)


def test_table_errors_name_file_line_and_field(tmp_path):
    bad = tmp_path / "t.csv"
    bad.write_text("mesh,height\n1,0.5\n")
    with pytest.raises(ParameterError, match=r"t.csv: slice table lacks column\(s\) cut_height, slice_scale"):
        read_slice_table(bad)
    bad.write_text("mesh,cut_height,slice_scale\n1,half,0.5\n")
    with pytest.raises(ParameterError, match=r"t.csv line 2: field 'cut_height' = 'half' is not a number"):
        read_slice_table(bad)
    bad.write_text("mesh,cut_height,slice_scale\n,0.5,0.5\n")
    with pytest.raises(ParameterError, match="line 2: field 'mesh' is empty"):
        read_slice_table(bad)
    with pytest.raises(ParameterError, match="slice table not found"):
        read_slice_table(tmp_path / "none.csv")
    with pytest.raises(ParameterError, match="mesh folder not found"):
        index_mesh_files(tmp_path / "nowhere")


def test_out_of_range_table_values_are_skips(tmp_path):
    root = tmp_path / "m"
    root.mkdir()
    trimesh.creation.box().export(root / "1.stl")
    table = tmp_path / "t.csv"
    table.write_text("mesh,cut_height,slice_scale\n1,1.5,0.5\n1,0.5,2\n1,0.5,0.5\n")
    slices, report = mesh_folder_dataset(root, table).build("all")
    assert report.built == 1 and report.reasons == {"bad-parameter": 2}
    msgs = [m for _, _, m in report.skipped]
    assert "t.csv line 2: cut_height" in msgs[0] and "t.csv line 3: slice_scale" in msgs[1]
