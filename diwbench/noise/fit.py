"""Fit the flow-noise model to measured bead widths (offline), as ``flow_noise.json``.

    diwbench noise-fit [--csv PATH] [--order 3] [--out FILE] [--json [FILE]] [--png PLOT]

The fit shipped with the package (``diwbench/noise/flow_noise.json``) is the benchmark's frozen
data: the command writes to ``--out``, by default ``flow_noise.json`` in the user cache
(``~/.cache/diwbench``), and `diwbench.noise.load_flow_noise(path)` loads such a file.

Input: a CSV with columns ``print,sample,width_px`` (P repeated prints x S fixed sample locations
along one exemplar path, widths in camera pixels). Default: ``$DIWBENCH_SHARED_DATA`` or
``<repo>/../shared/data``, ``measured_widths.csv``. Only this offline command reads it; the
package at run time reads the shipped JSON.

Treatment of the prints (see docs/flow_noise.md):

* the P prints are concatenated in print order into one series of P*S samples (as the study
  did), so print-to-print level changes stay in the model as low-frequency power: the std the
  study reports (175 um ~ 3.53 px) is the std of this whole series;
* relative width deviation ``x = (w - mean(w)) / reference_px`` (reference 12 px, the intended
  width): the prints ran ~26 % wide on average, a calibration offset that is removed, while the
  fluctuation is expressed as a fraction of the intended width;
* Burg AR(order) on ``x``; residual ``e = x - prediction`` for the fully-predicted samples,
  mean removed; white noise of ``white_ratio * std(e)`` is added on re-use (0.225: 0.15 against a
  residual std of 0.668 in the study's simulator units);
* ``gain`` makes the expected std of a synthetic window of P*S samples equal the measured std
  (computed exactly: periodic steady state for the residual part, AR autocovariance for the
  white part).
"""

from __future__ import annotations

import csv
import datetime as _dt
import hashlib
import json
import os
from pathlib import Path

import numpy as np
import scipy.signal

from diwbench.noise.burg import burg, prediction_residual

REFERENCE_PX = 12.0
"""Intended bead width of the measured prints, camera px."""
UM_PER_PX = 50.0
"""Camera scale, um per px (inferred: 175 um reported / 3.53 px measured)."""
DEFAULT_ORDER = 3
WHITE_RATIO = 0.225
"""Std of the added white innovation noise, as a fraction of the residual std."""
SAMPLE_SPACING_MM = 1.68
"""Assumed nozzle travel between two measurement samples, mm (= 0.315 mm x 16/3: the study's
simulator spreads the 270 samples over 1440 control steps of 0.315 mm)."""
BURN_IN = 128
"""AR samples discarded before the first output (pole 0.88: 0.88^128 ~ 1e-7)."""
BAND_EDGES = (0.0, 1.0 / 30.0, 1.0 / 10.0, 1.0 / 4.0, 0.5)
"""Spectrum comparison bands, cycles per sample: periods > 30 samples (longer than one print),
10-30, 4-10 and 2-4 samples."""
COLUMNS = ("print", "sample", "width_px")
CSV_NAME = "measured_widths.csv"


def default_out_path() -> Path:
    """Where `diwbench noise-fit` writes by default: flow_noise.json in the user cache."""
    from diwbench.user_files import user_cache_dir

    return user_cache_dir() / "flow_noise.json"


def default_csv_path() -> Path:
    """``$DIWBENCH_SHARED_DATA/measured_widths.csv`` or ``<repo>/../shared/data/measured_widths.csv``."""
    base = os.environ.get("DIWBENCH_SHARED_DATA")
    root = Path(base) if base else Path(__file__).resolve().parents[2].parent / "shared" / "data"
    return root / CSV_NAME


def read_widths(path: str | Path) -> np.ndarray:
    """Read the CSV into a (prints, samples) array of widths in px.

    Raises ValueError naming the column or field at fault: missing columns, non-numeric or
    non-positive widths, duplicate or missing (print, sample) pairs.
    """
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        header = [h.strip() for h in (reader.fieldnames or [])]
        missing = [c for c in COLUMNS if c not in header]
        if missing:
            raise ValueError(
                f"{path.name}: missing column(s) {', '.join(missing)}; expected {','.join(COLUMNS)}, "
                f"got {','.join(header) or '(none)'}"
            )
        rows = [{k.strip(): v for k, v in r.items() if k is not None} for r in reader]
    if not rows:
        raise ValueError(f"{path.name}: no data rows")
    cells: dict[tuple[int, int], float] = {}
    for lineno, r in enumerate(rows, start=2):
        try:
            key = (int(r["print"]), int(r["sample"]))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path.name}:{lineno}: print/sample must be integers") from exc
        try:
            w = float(r["width_px"])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path.name}:{lineno}: width_px must be a number, got {r['width_px']!r}") from exc
        if not np.isfinite(w) or w <= 0:
            raise ValueError(f"{path.name}:{lineno}: width_px must be > 0, got {w}")
        if key in cells:
            raise ValueError(f"{path.name}:{lineno}: duplicate (print, sample) = {key}")
        cells[key] = w
    prints = sorted({k[0] for k in cells})
    samples = sorted({k[1] for k in cells})
    if len(cells) != len(prints) * len(samples):
        raise ValueError(f"{path.name}: (print, sample) grid is incomplete ({len(cells)} of "
                         f"{len(prints)} x {len(samples)})")
    return np.array([[cells[(p, s)] for s in samples] for p in prints], dtype=np.float64)


def relative_deviation(widths: np.ndarray, reference_px: float = REFERENCE_PX) -> np.ndarray:
    """Concatenate prints in order; ``(w - mean) / reference_px`` (dimensionless)."""
    if reference_px <= 0:
        raise ValueError(f"reference_px must be > 0, got {reference_px}")
    w = np.asarray(widths, dtype=np.float64).ravel()
    return (w - w.mean()) / reference_px


def periodogram(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One-sided periodogram of the mean-removed series(es) along the last axis.

    Returns (f, P): f in cycles per sample (k / n, k = 0..n//2), P the variance per bin
    (P[..., 0] = 0; sum over bins = the series' variance, ddof = 0).
    """
    x = np.asarray(x, dtype=np.float64)
    x = x - x.mean(axis=-1, keepdims=True)
    n = x.shape[-1]
    p = np.abs(np.fft.rfft(x, axis=-1)) ** 2 / n**2
    p[..., 1 : (n + 1) // 2] *= 2.0
    p[..., 0] = 0.0
    return np.arange(p.shape[-1]) / n, p


def band_powers(x: np.ndarray, edges=BAND_EDGES) -> np.ndarray:
    """Variance per frequency band (edges in cycles/sample, [lo, hi), the last band closed)."""
    f, p = periodogram(x)
    out = []
    for i in range(len(edges) - 1):
        lo, hi = edges[i], edges[i + 1]
        sel = (f >= lo) & ((f < hi) | ((i == len(edges) - 2) & (f <= hi)))
        out.append(p[..., sel].sum(axis=-1))
    return np.stack(out, axis=-1)


def band_fractions(x: np.ndarray, edges=BAND_EDGES) -> np.ndarray:
    """Band powers of one series divided by its variance."""
    bp = band_powers(x, edges)
    return bp / bp.sum(axis=-1, keepdims=True)


def autocorrelation(x: np.ndarray, lags=(1, 2, 3)) -> np.ndarray:
    """Biased sample autocorrelation of the mean-removed series at the given lags."""
    x = np.asarray(x, dtype=np.float64) - np.mean(x)
    c0 = x.dot(x)
    return np.array([x[k:].dot(x[:-k]) / c0 for k in lags])


def calibrate_gain(ar, residual, white_std, window, target_var) -> dict:
    """Gain making E[window variance] of the synthetic series equal ``target_var``.

    Residual part: periodic steady state of the AR filter driven by the periodic residual,
    window variance averaged over all M start offsets (exact after burn-in). White part:
    ``white_std^2 (gamma(0) - sum_{s,t} gamma(s-t) / window^2)``, gamma the AR autocovariance for
    unit innovations.
    """
    a = np.concatenate([[1.0], -np.asarray(ar, dtype=np.float64)])
    e = np.asarray(residual, dtype=np.float64)
    m = e.shape[0]
    reps = int(np.ceil(4096 / m)) + 2
    z = scipy.signal.lfilter([1.0], a, np.tile(e, reps))[-m:]
    idx = (np.arange(m)[:, None] + np.arange(window)[None, :]) % m
    v_res = float(np.mean(np.var(z[idx], axis=1)))
    h = scipy.signal.lfilter([1.0], a, np.concatenate([[1.0], np.zeros(8192)]))
    gam = np.array([h[: h.size - k].dot(h[k:]) for k in range(window)])
    lags = np.arange(1, window)
    sum_gamma = window * gam[0] + 2.0 * np.sum((window - lags) * gam[1:])
    v_white = float(white_std**2 * (gam[0] - sum_gamma / window**2))
    return {
        "gain": float(np.sqrt(target_var / (v_res + v_white))),
        "window_var_residual_part": v_res,
        "window_var_white_part": v_white,
    }


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def fit_flow_noise(
    widths: np.ndarray,
    *,
    order: int = DEFAULT_ORDER,
    reference_px: float = REFERENCE_PX,
    white_ratio: float = WHITE_RATIO,
    sample_spacing_mm: float = SAMPLE_SPACING_MM,
    burn_in: int = BURN_IN,
) -> dict:
    """Fit the model to a (prints, samples) width array; return the JSON-ready dict (no source
    or date fields: :func:`fit_csv` adds them)."""
    widths = np.asarray(widths, dtype=np.float64)
    if widths.ndim != 2:
        raise ValueError(f"widths must be (prints, samples), got shape {widths.shape}")
    if white_ratio < 0:
        raise ValueError(f"white_ratio must be >= 0, got {white_ratio}")
    if sample_spacing_mm <= 0:
        raise ValueError(f"sample_spacing_mm must be > 0, got {sample_spacing_mm}")
    x = relative_deviation(widths, reference_px)
    fit = burg(x, order)
    e = prediction_residual(x, fit.ar)
    e = e - e.mean()
    res_std = float(e.std())
    white_std = white_ratio * res_std
    rel_var = float(x.var())
    cal = calibrate_gain(fit.ar, e, white_std, x.size, rel_var)
    roots = np.roots(np.concatenate([[1.0], -fit.ar]))
    w = widths.ravel()
    skew = float(np.mean((w - w.mean()) ** 3) / w.std() ** 3)
    return {
        "schema": "diwbench.flow_noise/1",
        "description": (
            "AR (Burg/LPC) model of relative bead-width deviation; x = (w - mean)/reference_px over "
            "the concatenated prints; x[i] = sum_k ar[k] x[i-1-k] + u[i]; u = re-used residual + "
            "white noise; output gain * x per noise sample, sample_spacing_mm apart."
        ),
        "method": {
            "estimator": "burg",
            "order": int(order),
            "series": "prints concatenated in order, global mean removed, divided by reference_px",
            "reference_px": float(reference_px),
            "um_per_px": UM_PER_PX,
            "white_ratio": float(white_ratio),
            "calibration_window": int(x.size),
        },
        "ar": fit.ar.tolist(),
        "reflection": fit.reflection.tolist(),
        "pole_magnitudes": sorted(np.abs(roots).tolist(), reverse=True),
        "sigma2_burg": fit.sigma2,
        "residual": e.tolist(),
        "residual_std": res_std,
        "white_std": white_std,
        "gain": cal["gain"],
        "calibration": {k: v for k, v in cal.items() if k != "gain"},
        "burn_in": int(burn_in),
        "sample_spacing_mm": float(sample_spacing_mm),
        "measured": {
            "n": int(x.size),
            "prints": int(widths.shape[0]),
            "samples_per_print": int(widths.shape[1]),
            "mean_px": float(w.mean()),
            "std_px": float(w.std()),
            "std_um": float(w.std() * UM_PER_PX),
            "min_px": float(w.min()),
            "max_px": float(w.max()),
            "relative_std": float(np.sqrt(rel_var)),
            "skewness": skew,
            "acf_lags": [1, 2, 3],
            "acf": autocorrelation(x).tolist(),
            "band_edges_cycles_per_sample": list(BAND_EDGES),
            "band_fractions": band_fractions(x).tolist(),
        },
    }


def fit_csv(csv_path: str | Path, **kwargs) -> dict:
    """:func:`fit_flow_noise` on a CSV file, with its sha256, row count and the fit date."""
    csv_path = Path(csv_path)
    widths = read_widths(csv_path)
    out = fit_flow_noise(widths, **kwargs)
    out["source"] = {"file": csv_path.name, "sha256": _sha256(csv_path), "rows": int(widths.size)}
    out["fit_date"] = _dt.date.today().isoformat()
    return out


def synthetic_check(json_path: str | Path, n_draws: int = 2048, seed: int = 0) -> dict:
    """Draw ``n_draws`` synthetic series (JAX model) of the measured length; their RMS std and
    mean band fractions, for the summary and figure."""
    import jax

    from diwbench.noise.model import load_flow_noise, sample_deviation

    data = json.loads(Path(json_path).read_text())
    params = load_flow_noise(json_path)
    n = int(data["measured"]["n"])
    keys = jax.random.split(jax.random.key(seed), n_draws)
    xs = np.asarray(jax.jit(jax.vmap(lambda k: sample_deviation(params, k, n)))(keys), np.float64)
    bp = band_powers(xs).mean(axis=0)
    return {
        "draws": xs,
        "relative_std": float(np.sqrt(np.mean(np.var(xs, axis=1)))),
        "band_fractions": (bp / bp.sum()).tolist(),
    }


def plot(json_path: str | Path, widths: np.ndarray, png: str | Path, check: dict) -> None:
    """Figure: measured vs synthetic series, spectra, and the per-control-step factor."""
    import jax
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from diwbench.noise.model import load_flow_noise, sample_multiplier

    data = json.loads(Path(json_path).read_text())
    x = relative_deviation(widths, data["method"]["reference_px"])
    xs = check["draws"]
    fig, ax = plt.subplots(3, 1, figsize=(9, 9))
    ax[0].plot(x, "k.-", lw=1, label=f"measured (std {x.std():.3f})")
    for i in range(2):
        ax[0].plot(xs[i], lw=0.8, label=f"synthetic draw {i}")
    ax[0].set(xlabel="sample (prints of 30 concatenated)", ylabel="relative width deviation")
    ax[0].legend(fontsize=8)
    f, p = periodogram(x)
    _, ps = periodogram(xs)
    ax[1].semilogy(f[1:], p[1:], "k.-", lw=1, label="measured periodogram")
    ax[1].semilogy(f[1:], ps.mean(axis=0)[1:], lw=1.5, label=f"synthetic mean of {len(xs)}")
    for edge in BAND_EDGES[1:-1]:
        ax[1].axvline(edge, color="0.7", ls="--", lw=0.8)
    ax[1].set(xlabel="frequency (cycles per sample)", ylabel="variance per bin")
    ax[1].legend(fontsize=8)
    params = load_flow_noise(json_path)
    m = np.asarray(sample_multiplier(params, jax.random.key(1), 400))
    travel = np.arange(m.size) * float(params.step_mm)
    ax[2].plot(travel, m, lw=1)
    ax[2].set(xlabel="travel (mm), one point per 0.315 mm control step", ylabel="pressure factor")
    fig.tight_layout()
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
