"""Offline fit (diwbench.noise.fit, `diwbench noise-fit`): the shipped JSON against a fresh fit, CSV checks, the CLI."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from diwbench.cli import main as diwbench_main
from diwbench.noise import fit as nfit
from diwbench.noise.model import DEFAULT_JSON, load_flow_noise

SHARED = Path(os.environ.get("DIWBENCH_SHARED_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data")
CSV = SHARED / "measured_widths.csv"
needs_csv = pytest.mark.skipif(not CSV.is_file(), reason=f"shared data not present at {CSV}")


def _assert_same(a, b, path="", skip=("fit_date",)):
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{path}: keys {set(a) ^ set(b)}"
        for k in a:
            if k not in skip:
                _assert_same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), f"{path}: length"
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert np.isclose(a, b, rtol=1e-9, atol=1e-12), f"{path}: {a} != {b}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


@needs_csv
def test_shipped_json_matches_a_fresh_fit():
    shipped = json.loads(DEFAULT_JSON.read_text())
    fresh = json.loads(json.dumps(nfit.fit_csv(CSV)))
    _assert_same(shipped, fresh)
    assert shipped["source"]["rows"] == 270 and shipped["source"]["file"] == "measured_widths.csv"


@needs_csv
def test_fresh_fit_reproduces_the_reported_std():
    out = nfit.fit_csv(CSV)
    m = out["measured"]
    assert abs(m["std_px"] - 3.53) < 0.01  # the study: 175 um at ~50 um/px
    assert abs(m["std_um"] - 175.0) / 175.0 < 0.02
    np.testing.assert_allclose(m["relative_std"], m["std_px"] / 12.0)
    assert out["method"]["order"] == 3 and len(out["ar"]) == 3


def _fake_widths(prints=4, samples=40, seed=0):
    rng = np.random.default_rng(seed)
    x = np.zeros(prints * samples + 50)
    for t in range(1, x.size):
        x[t] = 0.8 * x[t - 1] + rng.standard_normal()
    return np.round(15 + 2 * x[50:]).reshape(prints, samples)


def _write_csv(path, widths, header="print,sample,width_px"):
    lines = [header] + [f"{p},{s},{int(w)}" for p in range(widths.shape[0]) for s, w in enumerate(widths[p])]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_read_widths_round_trip(tmp_path):
    w = _fake_widths()
    got = nfit.read_widths(_write_csv(tmp_path / "w.csv", w))
    np.testing.assert_array_equal(got, w)


def test_wrong_columns_raise_naming_the_column(tmp_path):
    path = _write_csv(tmp_path / "bad.csv", _fake_widths(), header="print,sample,width")
    with pytest.raises(ValueError, match="width_px"):
        nfit.read_widths(path)
    path = _write_csv(tmp_path / "bad2.csv", _fake_widths(), header="run,sample,width_px")
    with pytest.raises(ValueError, match="print"):
        nfit.read_widths(path)


def test_bad_rows_raise(tmp_path):
    path = tmp_path / "nan.csv"
    path.write_text("print,sample,width_px\n0,0,12\n0,1,abc\n")
    with pytest.raises(ValueError, match="width_px"):
        nfit.read_widths(path)
    path.write_text("print,sample,width_px\n0,0,12\n0,0,13\n")
    with pytest.raises(ValueError, match="duplicate"):
        nfit.read_widths(path)
    path.write_text("print,sample,width_px\n0,0,12\n0,1,13\n1,0,12\n")
    with pytest.raises(ValueError, match="incomplete"):
        nfit.read_widths(path)


@pytest.mark.parametrize("order", [0, -1])
def test_bad_order_raises(order):
    with pytest.raises(ValueError, match="order"):
        nfit.fit_flow_noise(_fake_widths(), order=order)


def test_band_fractions_discriminate():
    n = 270
    t = np.arange(n)
    slow = np.sin(2 * np.pi * 4 * t / n)  # 0.015 cycles/sample: first band
    fast = np.sin(2 * np.pi * 100 * t / n)  # 0.37 cycles/sample: last band
    np.testing.assert_allclose(nfit.band_fractions(slow), [1, 0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(nfit.band_fractions(fast), [0, 0, 0, 1], atol=1e-9)
    x = np.random.default_rng(0).standard_normal(n)
    assert abs(nfit.band_powers(x).sum() - x.var()) < 1e-12  # Parseval


@pytest.mark.slow
def test_cli_fits_writes_json_and_plot(tmp_path, capsys):
    csv_path = _write_csv(tmp_path / "w.csv", _fake_widths())
    out, png = tmp_path / "fn.json", tmp_path / "fn.png"
    rc = diwbench_main(["noise-fit", "--csv", str(csv_path), "--out", str(out), "--json", "--png", str(png), "--order", "2"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    data = json.loads(out.read_text())
    assert data["method"]["order"] == 2 == len(summary["ar"])
    assert data["source"]["rows"] == 160 and len(data["residual"]) == 158
    assert png.stat().st_size > 10_000
    # the model reproduces the fitted std on this series too (gain calibration)
    assert abs(summary["synthetic_relative_std"] / data["measured"]["relative_std"] - 1) < 0.1
    params = load_flow_noise(out)
    assert params.order == 2


def test_cli_bad_csv_returns_error(tmp_path, capsys):
    csv_path = _write_csv(tmp_path / "bad.csv", _fake_widths(), header="print,sample,w")
    rc = diwbench_main(["noise-fit", "--csv", str(csv_path), "--out", str(tmp_path / "x.json")])
    assert rc == 2
    assert "width_px" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
