"""The flow-noise amplitude at which the simulated bead's width varies as much as the measured
one.

The flow-noise model (`diwbench.noise.model`) is fitted to measured bead *widths*, and at
amplitude 1 its flow factor has the measured widths' relative spread. But a simulated bead
grows only about as flow^0.57 (diwbench/control/calibration.json), so at amplitude 1 the
simulated width varies by about half the measured 175 um. This calibration prints straight
lines with a task's simulator, each 0.315 mm move at the task's flow times the noise model's
factor for that move (as the env's step applies it), at the path planner's calibrated speed,
for several amplitudes and many noise draws in one batch; measures the settled width every
0.315 mm (`diwbench.sim.measure.bead_widths`); pools the widths of all draws of an amplitude
into one std (um); and solves std(amplitude) = the measured std by interpolation between the
amplitudes tried.

    result = width_std_by_amplitude(env, amplitudes=(1.0, 1.5, 2.0, 2.5), prints=16)
    amplitude = fit_amplitude(result["amplitudes"], result["width_std_um"], measured_width_std_um())
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

MEASURED_WIDTH_STD_UM = 175.0
"""The measured width std the paper reports (its measured_widths.csv: 3.53 px at ~50 um/px)."""


def measured_width_std_um(csv_path=None) -> float:
    """The measured bead-width std (um) of the measured widths CSV (`diwbench.noise.fit`:
    every sample of every print, times the camera's scale), or the paper's 175 um when the CSV
    is absent."""
    from diwbench.noise import fit

    path = fit.default_csv_path() if csv_path is None else csv_path
    if not path.is_file():
        return MEASURED_WIDTH_STD_UM
    widths = fit.read_widths(path)
    return float(np.std(widths.reshape(-1)) * fit.UM_PER_PX)


def _line_moves(cfg, length_mm: float, step_mm: float):
    """(targets (K, 3) mm) of a straight line along x through the bed centre, one per step."""
    c = 0.5 * cfg.bed_size_mm
    k = int(round(length_mm / step_mm))
    x = c - 0.5 * length_mm + step_mm * np.arange(1, k + 1)
    return np.stack([x, np.full(k, c), np.full(k, cfg.print_height_mm)], axis=1).astype(np.float32), \
        np.array([c - 0.5 * length_mm, c], np.float32)


def width_std_by_amplitude(env, amplitudes: Sequence[float] = (1.0, 1.5, 2.0, 2.5), prints: int = 16,
                           seed: int = 0, length_mm: float | None = None,
                           on_progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The pooled std (um) of the settled width of straight lines printed with flow noise of
    each amplitude (module doc), `prints` noise draws each, in one vmapped batch; also the mean
    width (mm) and the flow factors' std, per amplitude."""
    from diwbench.control import calibration
    from diwbench.envs.print_env import STEP_MM
    from diwbench.noise.model import load_flow_noise
    from diwbench.sim.measure import bead_widths

    amplitudes = [float(a) for a in amplitudes]
    if not amplitudes or any(not 0.0 <= a <= 10.0 for a in amplitudes) or len(set(amplitudes)) != len(amplitudes):
        raise ValueError(f"amplitudes must be distinct numbers in [0, 10], got {amplitudes}")
    if isinstance(prints, bool) or not isinstance(prints, int) or prints < 2:
        raise ValueError(f"prints must be an integer >= 2 (noise draws per amplitude), got {prints!r}")
    cfg, sim = env.sim.config, env.sim
    length = float(length_mm if length_mm is not None else min(14.0, cfg.bed_size_mm - 4.0))
    if length < 3.0:
        raise ValueError(f"the bed ({cfg.bed_size_mm} mm) is too small for a calibration line")
    speed = calibration.speed_for(env)
    targets, start = _line_moves(cfg, length, STEP_MM)
    k = len(targets)
    settle = max(env.final_settle_s, 0.32)
    n_settle = max(1, int(np.ceil(settle / 0.32)))

    base = load_flow_noise(amplitude=1.0)

    def run(key, amplitude):
        k_sim, k_noise = jax.random.split(key)
        params = base.replace(amplitude=jnp.asarray(amplitude, jnp.float32))  # traced: not re-validated
        noise = params.init(k_noise)

        def noise_step(st, _):
            st, f = params.step(st, STEP_MM)
            return st, f

        _, factors = jax.lax.scan(noise_step, noise, None, length=k)
        st = sim._init(k_sim, jnp.asarray([*start, cfg.print_height_mm]))
        exits = jnp.full((k,), speed).at[-1].set(0.0)

        def body(s, move):
            target, exit_speed, factor = move
            return sim.move(s, target, speed, exit_speed, env.flow_mm3_s * factor, 0.0), None

        st, _ = jax.lax.scan(body, st, (jnp.asarray(targets), exits, factors))
        lift = jnp.asarray(targets[-1]) + jnp.array([0.0, 0.0, 1.0])
        st = sim.move(st, lift, 1.0, 0.0, 0.0, 0.0)

        def dwell(s, _):
            return sim.move(s, lift, 1.0, 0.0, 0.0, settle / n_settle), None

        st, _ = jax.lax.scan(dwell, st, None, length=n_settle)
        return sim.deposit(st), factors

    amps = np.repeat(np.asarray(amplitudes, np.float32), prints)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(amps))
    if on_progress:
        on_progress(f"printing {len(amps)} lines of {length:g} mm ({len(amplitudes)} amplitudes x {prints} draws)")
    deposits, factors = jax.jit(jax.vmap(run))(keys, jnp.asarray(amps))
    deposits, factors = np.asarray(deposits), np.asarray(factors)
    a, b = start, targets[-1, :2]
    widths = np.stack([bead_widths(d, cfg.cell_mm, a, b, margin_mm=1.0, every_mm=STEP_MM) for d in deposits])
    out = {"task": env.task_id, "speed_mm_s": speed, "flow_mm3_s": env.flow_mm3_s, "line_mm": length,
           "prints": prints, "amplitudes": amplitudes, "width_std_um": [], "mean_width_mm": [], "factor_std": []}
    out["widths_mm"] = widths.reshape(len(amplitudes), prints, -1).tolist()  # (amplitudes, prints, samples)
    for i in range(len(amplitudes)):
        w = widths[i * prints:(i + 1) * prints]
        out["width_std_um"].append(float(1000.0 * w.std()))
        out["mean_width_mm"].append(float(w.mean()))
        out["factor_std"].append(float(factors[i * prints:(i + 1) * prints].std()))
    return out


def fit_amplitude(amplitudes: Sequence[float], width_std_um: Sequence[float], target_um: float) -> float:
    """The amplitude at which the width std reaches `target_um`, by linear interpolation between
    the two amplitudes tried that bracket it; ValueError if none do (try a wider range) or the
    std does not rise with the amplitude there."""
    a = np.asarray(amplitudes, np.float64)
    s = np.asarray(width_std_um, np.float64)
    order = np.argsort(a)
    a, s = a[order], s[order]
    for i in range(len(a) - 1):
        lo, hi = s[i], s[i + 1]
        if min(lo, hi) <= target_um <= max(lo, hi):
            if hi <= lo:
                raise ValueError(f"the width std does not rise with the amplitude between {a[i]} and {a[i + 1]} "
                                 f"({lo:.1f} -> {hi:.1f} um); cannot solve for {target_um:.1f} um")
            return float(a[i] + (target_um - lo) / (hi - lo) * (a[i + 1] - a[i]))
    raise ValueError(f"no two amplitudes tried ({a.tolist()}) bracket the target width std {target_um:.1f} um "
                     f"(their stds: {np.round(s, 1).tolist()} um); try a wider range of amplitudes")


def amplitude_interval(result: dict[str, Any], target_um: float, level: float = 0.95, n_resamples: int = 2000,
                       seed: int = 0) -> tuple[float, float]:
    """Bootstrap interval of the fitted amplitude: the prints of each amplitude resampled with
    replacement (a print's widths stay together), the std and the fit recomputed; resamples
    whose stds no longer bracket the target are left out."""
    widths = np.asarray(result["widths_mm"], np.float64)  # (A, P, S)
    rng = np.random.default_rng(seed)
    fits = []
    for _ in range(n_resamples):
        pick = rng.integers(0, widths.shape[1], size=widths.shape[:2])
        stds = [1000.0 * widths[i, pick[i]].std() for i in range(widths.shape[0])]
        try:
            fits.append(fit_amplitude(result["amplitudes"], stds, target_um))
        except ValueError:
            continue
    if len(fits) < n_resamples // 2:
        return float("nan"), float("nan")
    lo, hi = np.quantile(fits, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)
