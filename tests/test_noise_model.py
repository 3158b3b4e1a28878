"""The JAX flow-noise generator (diwbench.noise.model) and the shipped fit."""

import builtins
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diwbench.noise.fit import autocorrelation, band_powers
from diwbench.noise.model import (
    DEFAULT_JSON,
    FlowNoiseParams,
    FlowNoiseState,
    init,
    load_flow_noise,
    sample_deviation,
    sample_multiplier,
    step,
)

N_DRAWS = 4096
TOL = 0.10

# compiled once per shape and shared by the tests (eager scans re-trace on every call)
SD = jax.jit(sample_deviation, static_argnums=2)
SM = jax.jit(sample_multiplier, static_argnums=2)
INIT = jax.jit(init)
STEP = jax.jit(step)
VINIT = jax.jit(jax.vmap(init, in_axes=(None, 0)))
VSD = jax.jit(jax.vmap(sample_deviation, in_axes=(None, 0, None)), static_argnums=2)
N = 64  # series length of the mechanics tests (one compilation shared)


@pytest.fixture(scope="module")
def shipped():
    return json.loads(DEFAULT_JSON.read_text())


@pytest.fixture(scope="module")
def params():
    return load_flow_noise()


@pytest.fixture(scope="module")
def knot_draws(params, shipped):
    n = shipped["measured"]["n"]
    keys = jax.random.split(jax.random.key(2024), N_DRAWS)
    return np.asarray(VSD(params, keys, n), np.float64)


def rms_std(draws):
    """RMS over draws of each draw's own std (ddof 0), the estimator used on the measured series."""
    return float(np.sqrt(np.mean(np.var(draws, axis=1))))


def spectrum_errors(draws, measured):
    """Relative error of the mean band-power fractions and of the mean lag-1..3 autocorrelation."""
    bp = band_powers(draws).mean(axis=0)
    frac = bp / bp.sum()
    acf = np.mean([autocorrelation(x, measured["acf_lags"]) for x in draws], axis=0)
    return (frac / np.asarray(measured["band_fractions"]) - 1.0, acf / np.asarray(measured["acf"]) - 1.0)


def spectrum_ok(draws, measured):
    band_err, acf_err = spectrum_errors(draws, measured)
    return bool(np.all(np.abs(band_err) <= TOL) and np.all(np.abs(acf_err) <= TOL))


# ------------------------------------------------------------------ statistics against measured


def test_synthetic_std_matches_measured(knot_draws, shipped):
    target = shipped["measured"]["relative_std"]
    assert abs(rms_std(knot_draws) / target - 1.0) <= TOL
    assert abs(knot_draws.mean()) < 0.01  # mean-zero deviation


def test_gain_calibration_is_tight(knot_draws, shipped):
    # the fit computes the gain exactly; without it (gain 1) the std would be ~3 % high
    assert abs(rms_std(knot_draws) / shipped["measured"]["relative_std"] - 1.0) <= 0.01
    assert abs(shipped["gain"] - 1.0) > 0.02


def test_std_check_can_fail(params, shipped):
    n = shipped["measured"]["n"]
    loud = params.configure(amplitude=1.25)
    keys = jax.random.split(jax.random.key(7), N_DRAWS)
    draws = np.asarray(VSD(loud, keys, n))
    assert abs(rms_std(draws) / shipped["measured"]["relative_std"] - 1.0) > TOL


def test_synthetic_spectrum_matches_measured(knot_draws, shipped):
    band_err, acf_err = spectrum_errors(knot_draws, shipped["measured"])
    assert np.all(np.abs(band_err) <= TOL), band_err
    assert np.all(np.abs(acf_err) <= TOL), acf_err
    assert spectrum_ok(knot_draws, shipped["measured"])


def test_spectrum_check_rejects_white_noise_of_same_std(knot_draws, shipped):
    rng = np.random.default_rng(0)
    white = rng.standard_normal(knot_draws.shape) * shipped["measured"]["relative_std"]
    assert abs(rms_std(white) / shipped["measured"]["relative_std"] - 1.0) <= TOL  # same std ...
    assert not spectrum_ok(white, shipped["measured"])  # ... but the wrong spectrum


def test_spectrum_check_rejects_plain_ar_without_memory_of_the_residual(params, shipped):
    # AR(1) with the measured lag-1 correlation but white innovations: close, yet distinguishable
    rng = np.random.default_rng(1)
    rho = shipped["measured"]["acf"][0]
    n = shipped["measured"]["n"]
    e = rng.standard_normal((1024, n + 200))
    x = np.zeros_like(e)
    for t in range(1, e.shape[1]):
        x[:, t] = rho * x[:, t - 1] + e[:, t]
    assert not spectrum_ok(x[:, 200:], shipped["measured"])


def test_std_at_control_step_sampling(params, shipped):
    keys = jax.random.split(jax.random.key(3), 1024)
    m = np.asarray(jax.jit(jax.vmap(lambda k: sample_multiplier(params, k, 1440)))(keys), np.float64)
    assert abs(m.mean() - 1.0) < 0.01
    assert abs(rms_std(m) / shipped["measured"]["relative_std"] - 1.0) <= TOL
    assert m.min() >= 0.0


# ------------------------------------------------------------------ generator mechanics


def test_determinism_under_a_key(params):
    a = SM(params, jax.random.key(11), N)
    b = SM(params, jax.random.key(11), N)
    c = SM(params, jax.random.key(12), N)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.allclose(np.asarray(a), np.asarray(c))


@pytest.mark.slow
def test_jit_and_vmap(params):
    key = jax.random.key(5)
    eager = np.asarray(sample_multiplier(params, key, N))
    jitted = np.asarray(SM(params, key, N))
    np.testing.assert_allclose(jitted, eager, rtol=1e-6, atol=1e-6)

    keys = jax.random.split(key, 8)
    states = VINIT(params, keys)
    assert states.window.shape == (8, 4) and states.hist.shape == (8, params.order)
    stepped, factors = jax.jit(jax.vmap(params.step))(states)
    assert factors.shape == (8,)
    one, f0 = STEP(params, INIT(params, keys[3]))
    np.testing.assert_allclose(np.asarray(factors[3]), np.asarray(f0), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(stepped.window[3]), np.asarray(one.window), rtol=1e-6)
    # params are a pytree too: vmap over a batch of amplitudes (domain randomisation)
    amps = jnp.array([0.0, 0.5, 1.0])
    batch = jax.jit(jax.vmap(lambda a: sample_multiplier(params.replace(amplitude=a), key, 20)))(amps)
    np.testing.assert_array_equal(np.asarray(batch[0]), 1.0)
    np.testing.assert_allclose(np.asarray(batch[1]) - 1.0, 0.5 * (np.asarray(batch[2]) - 1.0), atol=1e-6)


def test_stateful_steps_equal_series_form(params):
    key = jax.random.key(9)
    n = N

    def run(state, _):
        return params.step(state)

    _, factors = jax.jit(lambda k: jax.lax.scan(run, init(params, k), None, length=n))(key)
    np.testing.assert_allclose(np.asarray(factors), np.asarray(SM(params, key, n)), rtol=1e-6)

    # stepping exactly one sample spacing reproduces the knot series
    spacing = params.sample_spacing_mm
    knots = np.asarray(SD(params, key, n))
    m = np.asarray(SM(params, key, n, spacing))
    np.testing.assert_allclose(m - 1.0, knots, atol=1e-6)


def test_spline_interpolates_knots_and_is_smoother(params):
    key = jax.random.key(4)
    knots = np.asarray(SD(params, key, N))[: N // 4]
    quarter = np.asarray(SM(params, key, N, params.sample_spacing_mm / 4)) - 1.0
    np.testing.assert_allclose(quarter[::4], knots, atol=1e-5)
    # between knots the spline is not a staircase nor a straight line: finer steps are smaller
    assert np.abs(np.diff(quarter)).max() < np.abs(np.diff(knots)).max()
    assert not np.allclose(quarter[1::4][:-1], knots[:-1] + 0.25 * np.diff(knots), atol=1e-4)


def test_long_and_zero_steps(params):
    s0 = INIT(params, jax.random.key(1))
    s_zero, f = STEP(params, s0, 0.0)
    np.testing.assert_array_equal(np.asarray(s_zero.window), np.asarray(s0.window))
    assert float(s_zero.frac) == 0.0
    spacing = float(params.sample_spacing_mm)
    s_long, _ = STEP(params, s0, 2.5 * spacing)
    s = s0
    for _ in range(5):
        s, _ = STEP(params, s, 0.5 * spacing)
    np.testing.assert_allclose(np.asarray(s_long.window), np.asarray(s.window), rtol=1e-6)
    np.testing.assert_allclose(float(s_long.frac), 0.5, atol=1e-5)
    np.testing.assert_allclose(float(s_long.travel_mm), 2.5 * spacing, rtol=1e-6)


def test_amplitude_zero_is_exactly_one(params):
    off = params.configure(amplitude=0.0)
    m = np.asarray(jax.vmap(lambda k: SM(off, k, N))(jax.random.split(jax.random.key(0), 4)))
    assert np.all(m == 1.0)
    _, f = STEP(off, INIT(off, jax.random.key(3)), 0.7)
    assert float(f) == 1.0


@pytest.mark.slow
def test_random_sign_draws_both_signs(params, shipped):
    signed = params.configure(random_sign=True)
    keys = jax.random.split(jax.random.key(8), 8)
    signs = np.asarray(VINIT(signed, keys).sign)
    assert set(np.unique(signs)) == {-1.0, 1.0}
    assert np.all(np.asarray(VINIT(params, keys).sign) == 1.0)
    # without white noise a -1 stream is the exact negative of the +1 stream of the same key
    plain0, signed0 = params.configure(white_std=0.0), signed.configure(white_std=0.0)
    a = np.asarray(VSD(plain0, keys, N))
    b = np.asarray(VSD(signed0, keys, N))
    np.testing.assert_allclose(b, signs[:, None] * a, atol=1e-6)


# ------------------------------------------------------------------ parameters and the shipped file


@pytest.mark.parametrize(
    "field,value",
    [
        ("amplitude", -0.1),
        ("sample_spacing_mm", 0.0),
        ("step_mm", -1.0),
        ("min_factor", 1.5),
        ("white_std", -0.01),
        ("gain", 0.0),
        ("amplitude", float("nan")),
    ],
)
def test_bad_parameters_raise_naming_the_field(params, field, value):
    with pytest.raises(ValueError, match=field):
        params.configure(**{field: value})


def test_bad_ar_and_static_fields_raise(params):
    with pytest.raises(ValueError, match="ar"):
        params.configure(ar=jnp.zeros((0,)))  # order < 1
    with pytest.raises(ValueError, match="ar"):
        params.configure(ar=jnp.array([1.2]))  # unstable
    with pytest.raises(ValueError, match="burn_in"):
        params.configure(burn_in=-3)
    with pytest.raises(ValueError, match="amplitude"):
        load_flow_noise(amplitude=-1.0)


def test_json_missing_field_raises(tmp_path, shipped):
    bad = dict(shipped)
    del bad["gain"]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="gain"):
        load_flow_noise(path)


def test_shipped_file_is_self_consistent(shipped, params):
    order = shipped["method"]["order"]
    assert order == 3 == params.order
    assert len(shipped["residual"]) == shipped["source"]["rows"] - order == 267
    assert abs(np.mean(shipped["residual"])) < 1e-12
    assert len(shipped["source"]["sha256"]) == 64
    assert abs(sum(shipped["measured"]["band_fractions"]) - 1.0) < 1e-12
    assert max(shipped["pole_magnitudes"]) < 1.0
    assert isinstance(params, FlowNoiseParams)
    assert isinstance(params.init(jax.random.key(0)), FlowNoiseState)


def test_loading_never_reads_shared_data(monkeypatch):
    real_open = builtins.open

    def guarded(file, *args, **kwargs):
        assert "shared" not in str(file), f"run-time read of {file}"
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", guarded)
    p = load_flow_noise()
    assert np.isfinite(np.asarray(SM(p, jax.random.key(0), N))).all()
