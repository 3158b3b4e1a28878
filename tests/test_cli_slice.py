"""`diwbench slice`: JSON fields, PNG, human summary, one-line errors for bad input."""

import json
import math
import subprocess
import sys

import pytest
import trimesh

from diwbench.cli import main

FIELDS = {"outline_length_mm", "target_area_mm2", "printed_length_mm", "travel_length_mm", "islands", "holes", "thin_features"}


def _run(capsys, *argv):
    rc = main(["slice", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_json_fields_for_a_shape(capsys, tmp_path):
    png = tmp_path / "sq.png"
    rc, out, err = _run(capsys, "square", "--json", "--png", str(png))
    assert rc == 0, err
    data = json.loads(out)
    assert FIELDS <= set(data)
    assert data["outline_length_mm"] == pytest.approx(40.0)
    assert data["target_area_mm2"] == pytest.approx(100.0)
    assert (data["islands"], data["holes"], data["thin_features"]) == (1, 0, [])
    assert data["printed_length_mm"] > 100 and data["travel_length_mm"] >= 0
    assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"


def test_json_for_a_mesh_and_thin_features(capsys, tmp_path):
    mesh = tmp_path / "ring.stl"
    trimesh.creation.annulus(2.0, 5.0, 3.0, sections=64).export(mesh)
    rc, out, err = _run(capsys, str(mesh), "--height", "0.3", "--scale", "0.5", "--json")
    assert rc == 0, err
    data = json.loads(out)
    assert (data["islands"], data["holes"]) == (1, 1)
    assert data["outline_length_mm"] == pytest.approx(2 * math.pi * (4.5 + 1.8), rel=0.01)
    rc, out, _ = _run(capsys, "ribs", "--difficulty", "1", "--json")
    feats = json.loads(out)["thin_features"]
    assert rc == 0 and feats and {"kind", "centroid", "bbox", "width_mm", "area_mm2"} <= set(feats[0])


def test_human_summary(capsys):
    rc, out, _ = _run(capsys, "plate-holes:3")
    assert rc == 0 and "outline length" in out and "islands / holes" in out and "1 / 3" in out


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["missing.stl"], "missing.stl: no such file"),
        (["blob"], "blob: no such file, and not a shape name"),
        (["gear:x"], "gear:x"),
        (["square", "--height", "2"], "--height"),
        (["square", "--scale", "3"], "slice_scale"),
        (["square:18", "--rotate", "45"], "does not fit"),
        (["square:0.5"], "thinner than the bead"),
    ],
)
def test_bad_input_is_one_line_error(capsys, argv, needle):
    rc, out, err = _run(capsys, *argv)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("diwbench slice: error:") and needle in lines[0]
    assert "Traceback" not in err and out == ""


def test_not_a_mesh_file_subprocess(tmp_path):
    bad = tmp_path / "bad.obj"
    bad.write_text("this is not an obj\x00\x01")
    res = subprocess.run([sys.executable, "-m", "diwbench", "slice", str(bad)], capture_output=True, text=True)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr and "bad.obj" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_help_lists_shapes(capsys):
    with pytest.raises(SystemExit):
        main(["slice", "--help"])
    out = capsys.readouterr().out
    assert "plate-holes" in out and "gear" in out and "square" in out


@pytest.mark.parametrize("argv,needle", [
    (["square", "--resolution", "100000"], "resolution: expected an integer from 8 to 4096 pixels, got 100000"),
    (["square", "--resolution", "4"], "resolution: expected an integer from 8 to 4096"),
    (["square", "--bead-width", "0.000001"], "bead_width_mm: expected at least 1/2000 of the bed"),
    (["square", "--bead-width", "nan"], "bead_width_mm: expected a finite number > 0"),
    (["square", "--bed-size", "-3"], "bed_size_mm: expected a finite number > 0"),
])
def test_sizes_beyond_the_bounds_are_one_line_errors(capsys, argv, needle):
    rc, out, err = _run(capsys, *argv)
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def _two_boxes(path, inner_inverted=False, overlap=True):
    """Two closed boxes: 10 x 10 and 6 x 6 mm overlapping over 1 x 6 mm; with overlap False, a
    4 x 4 and a 6 x 6 mm box 1 mm apart; with inner_inverted a 4 x 4 box inside the 10 x 10 one
    with its normals inward (a cavity)."""
    if inner_inverted:
        big, small = trimesh.creation.box((10, 10, 4)), trimesh.creation.box((4, 4, 6))
        small.invert()
    elif overlap:
        big, small = trimesh.creation.box((10, 10, 4)), trimesh.creation.box((6, 6, 4))
        small.apply_translation((7, 0, 0))
    else:
        big, small = trimesh.creation.box((4, 4, 4)), trimesh.creation.box((6, 6, 4))
        small.apply_translation((6, 0, 0))
    trimesh.util.concatenate([big, small]).export(path)


def test_overlapping_shells_are_sliced_as_their_union_and_said_so(capsys, tmp_path):
    from diwbench.geometry.pipeline import slice_mesh

    _two_boxes(tmp_path / "over.stl")
    sl = slice_mesh(str(tmp_path / "over.stl"), slice_scale=None, normalised=True)
    # 10 x 10 and 6 x 6 boxes overlapping over 1 x 6: union 100 + 36 - 6 = 130 mm^2 (XOR would be 118)
    assert sl.target_area_mm2 == pytest.approx(130.0, rel=1e-6) and sl.holes == 0 and sl.islands == 1
    assert any("2 shells overlap" in n and "union" in n for n in sl.meta["notes"])
    rc, out, err = _run(capsys, str(tmp_path / "over.stl"), "--json")
    assert rc == 0 and any("overlap" in n for n in json.loads(out)["notes"])
    # shells apart: nothing to say; a cavity shell (normals inward) still makes a hole
    _two_boxes(tmp_path / "apart.stl", overlap=False)
    apart = slice_mesh(str(tmp_path / "apart.stl"), slice_scale=None, normalised=True)
    assert apart.islands == 2 and not any("overlap" in n for n in apart.meta["notes"])
    _two_boxes(tmp_path / "cavity.stl", inner_inverted=True)
    cavity = slice_mesh(str(tmp_path / "cavity.stl"), slice_scale=None, normalised=True)
    assert cavity.holes == 1 and cavity.target_area_mm2 == pytest.approx(84.0, rel=1e-6)
    assert not any("overlap" in n for n in cavity.meta["notes"])
