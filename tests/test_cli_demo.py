"""`diwbench demo`: writes the PNG and the JSON summary; bad input is a one-line error."""

import json
import subprocess
import sys

import pytest

from diwbench.cli import main


@pytest.mark.slow
def test_demo_writes_png_and_summary(tmp_path):
    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--json", str(tmp_path / "s.json"), "--side", "3",
               "--settle", "0.5", "--pool", "256"])
    assert rc == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    for key in ("emitted_volume_mm3", "deposited_volume_mm3", "mean_bead_width_mm", "max_height_mm"):
        assert key in summary and summary[key] > 0
    assert abs(summary["deposited_volume_mm3"] - summary["emitted_volume_mm3"]) < 0.01 * summary["emitted_volume_mm3"]
    assert (out / "deposit.png").stat().st_size > 10_000
    assert json.loads((out / "summary.json").read_text())["square_side_mm"] == 3.0


def test_demo_bad_input_is_one_line_error():
    proc = subprocess.run(
        [sys.executable, "-m", "diwbench", "demo", "--material", "honey"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert "unknown preset 'honey'" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_unknown_command_is_reported():
    proc = subprocess.run([sys.executable, "-m", "diwbench", "dmeo"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "unknown command 'dmeo'" in proc.stderr
