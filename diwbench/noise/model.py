"""JAX flow-noise generator: an AR(p) (Burg/LPC) model of measured bead-width deviation.

The model (fitted offline by :mod:`diwbench.noise.fit`, shipped as ``flow_noise.json``) lives on
a grid of *noise samples* spaced ``sample_spacing_mm`` of nozzle travel apart (the 30 measurement
locations along the exemplar path; default 1.68 mm, see ``docs/flow_noise.md``):

1. innovation ``u[i] = sign * residual[(offset + i) mod M] + white_std * N(0, 1)``: the measured
   prediction residual is re-used (random circular start ``offset``; ``sign`` is +1, or a random
   +-1 when ``random_sign=True``), plus a little white noise so draws differ beyond a shift;
2. all-pole synthesis filter ``x[i] = sum_k ar[k] x[i-1-k] + u[i]``, run ``burn_in`` samples
   before the first output so the zero start-up state is forgotten;
3. smoothing between samples: a Catmull-Rom (cubic Hermite) spline through the ``x[i]``. It is
   local (four samples), C1-smooth and interpolating, so the series at the sample spacing keeps
   exactly the statistics the fit calibrated (std, spectrum), while any finer step sequence (an
   env control step is 0.315 mm) sees a smooth pressure signal instead of a staircase;
4. output: relative width deviation ``r = amplitude * gain * x`` (``gain`` calibrates the std to
   the measured one, given the white noise) and multiplicative pressure / flow factor
   ``m = max(1 + r, min_factor)``, mean 1 (0 = no flow floor).

Everything is pure, jit- and vmap-able, with static shapes; sample loops use ``lax.scan`` /
``lax.while_loop``. Two forms: whole series (:func:`sample_deviation`, :func:`sample_multiplier`)
and per-step (:func:`init` / :func:`step`, also available as ``params.init(key)`` /
``params.step(state)``) for use inside an environment step.

Units: deviations and factors are dimensionless (fractions of the intended 12 px = ~0.6 mm bead
width); distances in mm.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

__all__ = [
    "DEFAULT_JSON",
    "FlowNoiseParams",
    "FlowNoiseState",
    "load_flow_noise",
    "validate_params",
    "init",
    "step",
    "deviation",
    "multiplier",
    "sample_deviation",
    "sample_multiplier",
]

DEFAULT_JSON = Path(__file__).resolve().parent / "flow_noise.json"
"""The shipped fit: frozen data of the benchmark (`diwbench noise-fit` writes a new fit elsewhere)."""

STEP_MM = 0.315
"""Nozzle travel of one control step of the study's environment, mm."""


@struct.dataclass
class FlowNoiseParams:
    """Parameters of the flow-noise generator (a pytree; the two last fields are static).

    ar: (p,) AR coefficients, ``x[i] = sum_k ar[k] x[i-1-k] + u[i]``, dimensionless.
    residual: (M,) re-used prediction residual of the fit, relative width (mean 0).
    white_std: std of the added white innovation noise, relative width.
    gain: output gain that makes the std of ``gain * x`` the measured relative std.
    amplitude: user scale of the deviation; 1 = as measured, 0 = off (factor exactly 1.0).
    sample_spacing_mm: nozzle travel between two noise samples, mm.
    step_mm: default travel of one :func:`step` call (one control step), mm.
    min_factor: floor of the multiplicative factor (0 = flow never negative).
    burn_in: AR samples generated and discarded in :func:`init` (static).
    random_sign: draw a random +-1 sign for the re-used residual (static).

    Build with :func:`load_flow_noise` and change with :meth:`configure`, which validate; a
    plain ``replace`` does not.
    """

    ar: jax.Array
    residual: jax.Array
    white_std: jax.Array
    gain: jax.Array
    amplitude: jax.Array
    sample_spacing_mm: jax.Array
    step_mm: jax.Array
    min_factor: jax.Array
    burn_in: int = struct.field(pytree_node=False, default=128)
    random_sign: bool = struct.field(pytree_node=False, default=False)

    @property
    def order(self) -> int:
        """AR order p."""
        return int(self.ar.shape[-1])

    def configure(self, **changes: Any) -> "FlowNoiseParams":
        """``replace`` the given fields (numbers are converted to float32 arrays), then validate."""
        changes = {k: _as_leaf(k, v) for k, v in changes.items()}
        return validate_params(self.replace(**changes))

    def init(self, key: jax.Array) -> "FlowNoiseState":
        """See :func:`init`."""
        return init(self, key)

    def step(self, state: "FlowNoiseState", distance_mm=None):
        """See :func:`step`."""
        return step(self, state, distance_mm)

    def sample_deviation(self, key: jax.Array, n: int) -> jax.Array:
        """See :func:`sample_deviation`."""
        return sample_deviation(self, key, n)

    def sample_multiplier(self, key: jax.Array, n: int, distance_mm=None) -> jax.Array:
        """See :func:`sample_multiplier`."""
        return sample_multiplier(self, key, n, distance_mm)


@struct.dataclass
class FlowNoiseState:
    """Per-stream state of the generator (a pytree; vmap it for many environments).

    key: PRNG key for the white innovation noise.
    hist: (p,) last p AR samples, most recent first (the filter memory).
    window: (4,) AR samples x[i-1], x[i], x[i+1], x[i+2] around the current position.
    frac: position between x[i] and x[i+1], in samples, in [0, 1).
    index: next read position in the residual, int32 in [0, M).
    sign: +1 or -1, multiplies the re-used residual.
    travel_mm: nozzle travel since :func:`init`, mm.
    """

    key: jax.Array
    hist: jax.Array
    window: jax.Array
    frac: jax.Array
    index: jax.Array
    sign: jax.Array
    travel_mm: jax.Array


_FLOAT_FIELDS = ("white_std", "gain", "amplitude", "sample_spacing_mm", "step_mm", "min_factor")


def _as_leaf(name: str, value: Any):
    if name in ("burn_in", "random_sign"):
        return value
    if isinstance(value, jax.core.Tracer):
        return value
    return jnp.asarray(value, dtype=jnp.float32)


def _concrete(name: str, value: Any) -> np.ndarray:
    if isinstance(value, jax.core.Tracer):
        raise ValueError(f"FlowNoiseParams.{name}: validate outside jit (got a tracer)")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"FlowNoiseParams.{name} must be numeric, got {value!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"FlowNoiseParams.{name} must be finite, got {value!r}")
    return arr


def validate_params(params: FlowNoiseParams) -> FlowNoiseParams:
    """Check ``params`` (concrete values, outside jit) and return them; ValueError names the field."""
    ar = _concrete("ar", params.ar)
    if ar.ndim != 1 or ar.shape[0] < 1:
        raise ValueError(f"FlowNoiseParams.ar must be 1-D with order >= 1, got shape {ar.shape}")
    roots = np.roots(np.concatenate([[1.0], -ar]))
    if roots.size and np.max(np.abs(roots)) >= 1.0:
        raise ValueError("FlowNoiseParams.ar is not a stable AR filter (a pole on/outside |z| = 1)")
    res = _concrete("residual", params.residual)
    if res.ndim != 1 or res.shape[0] < 1:
        raise ValueError(f"FlowNoiseParams.residual must be a non-empty 1-D array, got {res.shape}")
    scal = {}
    for name in _FLOAT_FIELDS:
        v = _concrete(name, getattr(params, name))
        if v.ndim != 0:
            raise ValueError(f"FlowNoiseParams.{name} must be a scalar, got shape {v.shape}")
        scal[name] = float(v)
    if scal["amplitude"] < 0:
        raise ValueError(f"FlowNoiseParams.amplitude must be >= 0 (0 = off), got {scal['amplitude']}")
    if scal["white_std"] < 0:
        raise ValueError(f"FlowNoiseParams.white_std must be >= 0, got {scal['white_std']}")
    if scal["gain"] <= 0:
        raise ValueError(f"FlowNoiseParams.gain must be > 0, got {scal['gain']}")
    if scal["sample_spacing_mm"] <= 0:
        raise ValueError(
            f"FlowNoiseParams.sample_spacing_mm must be > 0 mm, got {scal['sample_spacing_mm']}"
        )
    if scal["step_mm"] <= 0:
        raise ValueError(f"FlowNoiseParams.step_mm must be > 0 mm, got {scal['step_mm']}")
    if not 0.0 <= scal["min_factor"] < 1.0:
        raise ValueError(f"FlowNoiseParams.min_factor must be in [0, 1), got {scal['min_factor']}")
    if isinstance(params.burn_in, bool) or not isinstance(params.burn_in, (int, np.integer)):
        raise ValueError(f"FlowNoiseParams.burn_in must be an int >= 0, got {params.burn_in!r}")
    if params.burn_in < 0:
        raise ValueError(f"FlowNoiseParams.burn_in must be >= 0, got {params.burn_in}")
    if not isinstance(params.random_sign, (bool, np.bool_)):
        raise ValueError(f"FlowNoiseParams.random_sign must be a bool, got {params.random_sign!r}")
    return params


_REQUIRED_KEYS = ("ar", "residual", "white_std", "gain", "sample_spacing_mm", "burn_in")


def load_flow_noise(
    path: str | Path | None = None,
    *,
    amplitude: float = 1.0,
    sample_spacing_mm: float | None = None,
    step_mm: float = STEP_MM,
    min_factor: float = 0.0,
    random_sign: bool = False,
    white_std: float | None = None,
    burn_in: int | None = None,
) -> FlowNoiseParams:
    """Load the shipped fit (or the JSON at ``path``) as validated :class:`FlowNoiseParams`.

    amplitude: scale of the deviation (1 = as measured, 0 = off).
    sample_spacing_mm: override the fit's noise-sample spacing, mm.
    step_mm: default travel per :func:`step`, mm (0.315 = one control step).
    min_factor: floor of the multiplicative factor.
    random_sign: randomise the sign of the re-used residual per stream.
    white_std / burn_in: override the fit's values.
    Never reads outside the package unless ``path`` is given.
    """
    path = DEFAULT_JSON if path is None else Path(path)
    with open(path, encoding="utf-8") as fh:
        data = json.load(fh)
    missing = [k for k in _REQUIRED_KEYS if k not in data]
    if missing:
        raise ValueError(f"flow-noise JSON {path} lacks field(s): {', '.join(missing)}")
    f32 = lambda v: jnp.asarray(v, dtype=jnp.float32)  # noqa: E731
    params = FlowNoiseParams(
        ar=f32(data["ar"]),
        residual=f32(data["residual"]),
        white_std=f32(data["white_std"] if white_std is None else white_std),
        gain=f32(data["gain"]),
        amplitude=f32(amplitude),
        sample_spacing_mm=f32(data["sample_spacing_mm"] if sample_spacing_mm is None else sample_spacing_mm),
        step_mm=f32(step_mm),
        min_factor=f32(min_factor),
        burn_in=int(data["burn_in"] if burn_in is None else burn_in),
        random_sign=random_sign,
    )
    return validate_params(params)


# ----------------------------------------------------------------------------- generator core


def _catmull_rom(window: jax.Array, t: jax.Array) -> jax.Array:
    """Catmull-Rom spline through window = (p0, p1, p2, p3) at t in [0, 1] between p1 and p2."""
    p0, p1, p2, p3 = window[0], window[1], window[2], window[3]
    return 0.5 * (
        2.0 * p1
        + (p2 - p0) * t
        + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * t * t
        + (3.0 * (p1 - p2) + p3 - p0) * t * t * t
    )


def _next_sample(params: FlowNoiseParams, key, hist, index, sign):
    """One AR sample: returns (key, hist, index, x)."""
    key, sub = jax.random.split(key)
    u = sign * params.residual[index] + params.white_std * jax.random.normal(sub, (), jnp.float32)
    x = jnp.dot(params.ar, hist) + u
    hist = jnp.concatenate([x[None], hist[:-1]])
    index = (index + 1) % params.residual.shape[0]
    return key, hist, index, x


def _advance_one(params: FlowNoiseParams, state: FlowNoiseState) -> FlowNoiseState:
    """Move the spline window one noise sample forward (frac unchanged)."""
    key, hist, index, x = _next_sample(params, state.key, state.hist, state.index, state.sign)
    window = jnp.concatenate([state.window[1:], x[None]])
    return state.replace(key=key, hist=hist, index=index, window=window)


def init(params: FlowNoiseParams, key: jax.Array) -> FlowNoiseState:
    """Start a noise stream at travel 0 from a PRNG key (random residual offset, optional sign).

    Deterministic in ``key``; jit/vmap-able (vmap over keys for many environments).
    """
    k_off, k_sign, k_run = jax.random.split(key, 3)
    m = params.residual.shape[0]
    index = jax.random.randint(k_off, (), 0, m, dtype=jnp.int32)
    if params.random_sign:
        sign = jnp.where(jax.random.bernoulli(k_sign), 1.0, -1.0).astype(jnp.float32)
    else:
        sign = jnp.float32(1.0)
    hist = jnp.zeros(params.ar.shape, jnp.float32)

    def body(carry, _):
        k, h, i = carry
        k, h, i, x = _next_sample(params, k, h, i, sign)
        return (k, h, i), x

    (k_run, hist, index), xs = jax.lax.scan(body, (k_run, hist, index), None, length=params.burn_in + 4)
    return FlowNoiseState(
        key=k_run,
        hist=hist,
        window=xs[-4:],
        frac=jnp.float32(0.0),
        index=index,
        sign=sign,
        travel_mm=jnp.float32(0.0),
    )


def deviation(params: FlowNoiseParams, state: FlowNoiseState) -> jax.Array:
    """Relative width deviation at the stream's current position (dimensionless, mean 0)."""
    return params.amplitude * params.gain * _catmull_rom(state.window, state.frac)


def multiplier(params: FlowNoiseParams, state: FlowNoiseState) -> jax.Array:
    """Multiplicative pressure / flow factor at the current position: max(1 + deviation, floor)."""
    return jnp.maximum(1.0 + deviation(params, state), params.min_factor)


def step(params: FlowNoiseParams, state: FlowNoiseState, distance_mm=None):
    """Return ``(new_state, factor)``: the factor at the current position (apply it during this
    control step), and the state advanced by ``distance_mm`` of travel (default
    ``params.step_mm``; any value >= 0, may be traced, e.g. speed * dt).
    """
    factor = multiplier(params, state)
    d = params.step_mm if distance_mm is None else jnp.asarray(distance_mm, jnp.float32)
    frac = state.frac + jnp.maximum(d, 0.0) / params.sample_spacing_mm

    def cond(s):
        return s.frac >= 1.0

    def body(s):
        return _advance_one(params, s).replace(frac=s.frac - 1.0)

    new = jax.lax.while_loop(cond, body, state.replace(frac=frac))
    return new.replace(travel_mm=state.travel_mm + jnp.maximum(d, 0.0)), factor


def sample_deviation(params: FlowNoiseParams, key: jax.Array, n: int) -> jax.Array:
    """(n,) synthetic relative width deviation at the noise-sample spacing (the grid the model was
    fitted on: compare with the measured series). ``n`` is static."""

    def body(s, _):
        return _advance_one(params, s), params.amplitude * params.gain * s.window[1]

    _, out = jax.lax.scan(body, init(params, key), None, length=n)
    return out


def sample_multiplier(params: FlowNoiseParams, key: jax.Array, n: int, distance_mm=None) -> jax.Array:
    """(n,) multiplicative factors for n successive steps of ``distance_mm`` (default
    ``params.step_mm``) of travel; identical to n :func:`step` calls after :func:`init`."""

    def body(s, _):
        s, f = step(params, s, distance_mm)
        return s, f

    _, out = jax.lax.scan(body, init(params, key), None, length=n)
    return out
