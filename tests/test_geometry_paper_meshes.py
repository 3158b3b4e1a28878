"""Every mesh of ../shared/data/paper_stls with its rows of paper_slices.csv either slices or
is skipped with a reason (runs only when the shared folder is present)."""

import csv
import os
import time
from pathlib import Path

import numpy as np
import pytest

from diwbench.data import paper_dataset
from diwbench.geometry import SliceConfig

SHARED = Path(os.environ.get("DIWBENCH_SHARED_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data")
pytestmark = pytest.mark.skipif(
    not (SHARED / "paper_stls").is_dir() or not (SHARED / "paper_slices.csv").is_file(),
    reason=f"shared reference data not found at {SHARED}",
)


@pytest.mark.slow
def test_every_paper_row_slices_or_is_skipped_with_a_reason():
    with open(SHARED / "paper_slices.csv") as f:
        rows = list(csv.DictReader(f))
    ds = paper_dataset(SHARED)
    assert len(ds.specs) == len(rows)
    t0 = time.perf_counter()
    slices, report = ds.build("all", SliceConfig())
    seconds = time.perf_counter() - t0
    print(
        f"\npaper meshes: {report.built} sliced, {len(report.skipped)} skipped "
        f"{report.reasons} of {report.requested} rows in {seconds:.1f} s"
    )
    for name, reason, message in report.skipped:
        print(f"  skipped {name}: [{reason}] {message}")
    assert report.built + len(report.skipped) == len(rows)
    for _, reason, message in report.skipped:
        assert reason and message
    # rows whose mesh file is absent are skipped as load errors; present ones must not fail to load
    absent = {r["mesh"] for r in rows if r["mesh_file_present"] == "0"}
    for name, reason, _ in report.skipped:
        key = name.split("@")[0]
        assert (reason == "mesh-load") == (key in absent), name
    n_present = sum(r["mesh_file_present"] == "1" for r in rows)
    assert report.built >= 0.9 * n_present
    meshes = {Path(p).stem for p in os.listdir(SHARED / "paper_stls")}
    assert {s.meta["key"] for s in slices} <= meshes
    for s in slices:  # never a silently empty target
        assert s.target_image.any() and len(s.path) > 0
        assert np.isfinite(s.outline_length_mm) and s.outline_length_mm > 0
        x0, y0, x1, y1 = s.region.bounds
        assert max(x1 - x0, y1 - y0) == pytest.approx(s.meta["slice_scale"] * 18.0, rel=1e-6)
    assert seconds < 60
