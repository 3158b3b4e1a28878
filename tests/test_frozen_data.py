"""The benchmark's shipped calibrations and flow-noise fit are frozen: the commands that make
such files (`diwbench calibrate`, `diwbench noise-fit`) write to a file the user names or to the
user cache, never into the package, and refuse to be pointed at the shipped files."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from diwbench.cli import main as diwbench_main
from diwbench.control import calibration
from diwbench.noise.model import DEFAULT_JSON as SHIPPED_NOISE

SHIPPED = (calibration.SHIPPED_PATH, SHIPPED_NOISE)


def _digests():
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in SHIPPED}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """The user cache in a temporary folder, and no calibration file named by the environment."""
    monkeypatch.setenv("DIWBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv(calibration.ENV_VAR, raising=False)
    return tmp_path / "cache"


def _widths_csv(path, prints=4, samples=40, seed=0):
    rng = np.random.default_rng(seed)
    rows = ["print,sample,width_px"]
    for p in range(prints):
        x = np.convolve(rng.standard_normal(samples + 8), np.ones(8) / 8, mode="valid")[:samples]
        rows += [f"{p},{s},{15 + 3 * x[s]:.4f}" for s in range(samples)]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_noise_fit_writes_to_the_user_cache_and_leaves_the_shipped_fit(cache, tmp_path):
    before = _digests()
    assert diwbench_main(["noise-fit", "--csv", str(_widths_csv(tmp_path / "w.csv")), "--order", "2"]) == 0
    assert json.loads((cache / "flow_noise.json").read_text())["method"]["order"] == 2
    assert _digests() == before


def test_commands_refuse_to_write_the_shipped_files(cache, tmp_path, capsys):
    before = _digests()
    csv = str(_widths_csv(tmp_path / "w.csv"))
    assert diwbench_main(["noise-fit", "--csv", csv, "--out", str(SHIPPED_NOISE)]) == 2
    assert "frozen data" in capsys.readouterr().err
    assert diwbench_main(["calibrate", "--task", "Outline-Tiny-v0", "--out", str(calibration.SHIPPED_PATH)]) == 2
    assert "frozen data" in capsys.readouterr().err
    with pytest.raises(ValueError, match="frozen data"):
        calibration.save({"task_id": "x"}, calibration.SHIPPED_PATH)
    assert _digests() == before


@pytest.mark.slow
def test_calibrate_writes_to_the_user_cache_and_the_tools_read_it_where_named(cache, monkeypatch):
    before = _digests()
    shipped_speed = calibration.load()["Outline-Tiny-v0"]["speed_mm_s"]
    assert diwbench_main(["calibrate", "--task", "Outline-Tiny-v0", "--speeds", "0.8", "1.6"]) == 0
    assert _digests() == before
    stored = json.loads((cache / "calibration.json").read_text())
    assert list(stored) == ["Outline-Tiny-v0"] and stored["Outline-Tiny-v0"]["speeds_mm_s"] == [0.8, 1.6]
    assert calibration.load()["Outline-Tiny-v0"]["speed_mm_s"] == shipped_speed  # not used unless named
    monkeypatch.setenv(calibration.ENV_VAR, str(cache / "calibration.json"))
    merged = calibration.load()
    assert merged["Outline-Tiny-v0"] == stored["Outline-Tiny-v0"]
    assert "Outline-v0" in merged  # the shipped records stay beneath it


def test_a_missing_calibration_file_named_by_the_environment_is_an_error(cache, monkeypatch, tmp_path):
    monkeypatch.setenv(calibration.ENV_VAR, str(tmp_path / "nope.json"))
    with pytest.raises(ValueError, match="nope.json: no such calibration file"):
        calibration.load()
