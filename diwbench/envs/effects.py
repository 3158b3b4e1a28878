"""Physics the nominal simulator leaves out, as explicit, parameterised terms of the env's step
(PrintEnv's `effects` option, `effects = { flow_gain = 1.2, ... }` in a task spec).

Every parameter has an "off" value (1 for a factor, 0 for the others) at which its term does
nothing; an env whose effects are all off (the default) runs the nominal step's code unchanged.
The terms, by parameter (units mm, s):

- `flow_gain` (1): the flow is `flow_gain` times the task's (the dispensing pressure's calibration);
- `pressure_lag_s` (0): the flow builds up after each run starts, 1 - exp(-t / tau) with t the
  time since the run started (the syringe's compliance), averaged over each step;
- `ooze_mm3` (0): this volume more is laid by the step that ends a run (the ink still flowing
  as the nozzle stops), spread over that step;
- `flow_drift_per_s` (0): the flow drifts with print time t, factor 1 + rate t (an emptying
  syringe, pressure decay), never below 0;
- `spreading_factor` (1): the settled deposit spreads this many times faster (the ink's
  viscosity divided by it; the yield stress is left as it is);
- `evaporation_per_s` (0): the settled deposit shrinks by exp(-rate dt) over each step of dt
  (solvent evaporating; older material has shrunk more);
- `bed_height_mm`, `bed_tilt_x`, `bed_tilt_y` (0): the bed's surface is raised by
  height + tilt_x (x - c) + tilt_y (y - c) (c: the bed's centre; tilts in mm per mm), so the
  nozzle's gap over it is the print height less that (the nozzle follows its commanded height);
- `backlash_mm` (0): each axis has this much play: the carriage follows a commanded move only
  once the slack is taken up, so after a reversal it lags the command by the backlash (per
  axis, the play operator clip(previous, command - b/2, command + b/2));
- `camera_offset_x_mm`, `camera_offset_y_mm` (0): the in-situ camera looks at the nozzle's
  position plus this offset (bed frame) instead of straight at the nozzle;
- `camera_gain` (1), `camera_bias` (0): the view's deposit channel reads clip(gain c + bias,
  0, 1) instead of c (outside the nozzle's mask). A measurement effect, not ink physics: the
  deposit and the reward are as they were.

Everything here is pure JAX on scalars, so an `Effects` batches under vmap (a fit replays a
batch of parameter sets at once; `PrintEnv.step_with_effects`).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import jax
import jax.numpy as jnp
from flax import struct

PARAMS: dict[str, tuple[float, float, float, str]] = {
    # name: (off value, lowest, highest, unit)
    "flow_gain": (1.0, 0.05, 5.0, ""),
    "pressure_lag_s": (0.0, 0.0, 30.0, "s"),
    "ooze_mm3": (0.0, 0.0, 1.0, "mm^3"),
    "flow_drift_per_s": (0.0, -0.2, 0.2, "1/s"),
    "spreading_factor": (1.0, 0.05, 100.0, ""),
    "evaporation_per_s": (0.0, 0.0, 1.0, "1/s"),
    "bed_height_mm": (0.0, -0.5, 0.5, "mm"),
    "bed_tilt_x": (0.0, -0.1, 0.1, "mm/mm"),
    "bed_tilt_y": (0.0, -0.1, 0.1, "mm/mm"),
    "backlash_mm": (0.0, 0.0, 1.0, "mm"),
    "camera_offset_x_mm": (0.0, -2.0, 2.0, "mm"),
    "camera_offset_y_mm": (0.0, -2.0, 2.0, "mm"),
    "camera_gain": (1.0, 0.05, 5.0, ""),
    "camera_bias": (0.0, -1.0, 1.0, ""),
}
"""Every effect parameter: (off value, lowest and highest allowed value, unit)."""

MIN_GAP_MM = 0.05
"""The nozzle is never brought closer to the bed's surface than this by a raised or tilted bed."""


@struct.dataclass
class Effects:
    """One value per parameter of `PARAMS` (float32 scalars; batch them with vmap)."""

    flow_gain: jax.Array
    pressure_lag_s: jax.Array
    ooze_mm3: jax.Array
    flow_drift_per_s: jax.Array
    spreading_factor: jax.Array
    evaporation_per_s: jax.Array
    bed_height_mm: jax.Array
    bed_tilt_x: jax.Array
    bed_tilt_y: jax.Array
    backlash_mm: jax.Array
    camera_offset_x_mm: jax.Array
    camera_offset_y_mm: jax.Array
    camera_gain: jax.Array
    camera_bias: jax.Array

    @classmethod
    def off(cls) -> "Effects":
        """Every effect off."""
        return cls(**{k: jnp.float32(v[0]) for k, v in PARAMS.items()})

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> "Effects":
        """Effects from {parameter: value} (others off); values may be arrays of one shape
        (a batch). Not checked: see `check_effects` for user input."""
        unknown = sorted(set(values) - set(PARAMS))
        if unknown:
            raise ValueError(f"effects: unknown parameters {unknown}; allowed: {list(PARAMS)}")
        return cls(**{k: jnp.asarray(values.get(k, v[0]), jnp.float32) for k, v in PARAMS.items()})

    def to_dict(self) -> dict[str, float]:
        """{parameter: value} of the parameters that are not off (one unbatched Effects)."""
        out = {}
        for k, (off, _, _, _) in PARAMS.items():
            v = float(getattr(self, k))
            if v != off:
                out[k] = v
        return out


def check_effects(values: Any, where: str = "effects") -> dict[str, float]:
    """A task spec's `effects` table as {parameter: float}: ValueError naming `where` and the
    parameter for an unknown name, a value that is not a finite number, or one out of range.
    Parameters at their off value are dropped."""
    if values is None:
        return {}
    if not isinstance(values, Mapping):
        raise ValueError(f"{where} must be a table of effect parameters (e.g. {{ flow_gain = 1.2 }}), "
                         f"got {type(values).__name__}")
    out = {}
    for k, v in values.items():
        if k not in PARAMS:
            raise ValueError(f"{where}: unknown effect parameter {k!r}; allowed: {list(PARAMS)}")
        off, lo, hi, unit = PARAMS[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{where}.{k} must be a finite number in [{lo}, {hi}] {unit}, got {v!r}")
        if not lo <= v <= hi:
            raise ValueError(f"{where}.{k} must be in [{lo}, {hi}] {unit}, got {v!r}")
        if float(v) != off:
            out[k] = float(v)
    return out


# ---- the terms --------------------------------------------------------------------------------
def flow_terms(fx: Effects, run_time_s, print_time_s, duration_s, stops):
    """The flow during one printing move under `fx`: (factor on the nominal flow, extra flow in
    mm^3/s). run_time_s: time since the run started at the move's start; print_time_s: the
    print's time then; duration_s: the move's; stops: the move ends a run (ooze)."""
    dt = jnp.maximum(duration_s, 1e-6)
    tau = jnp.maximum(fx.pressure_lag_s, 1e-6)
    # the build-up 1 - exp(-t / tau) averaged over [t0, t0 + dt]
    lag = 1.0 - tau / dt * (jnp.exp(-run_time_s / tau) - jnp.exp(-(run_time_s + dt) / tau))
    lag = jnp.where(fx.pressure_lag_s > 0, jnp.clip(lag, 0.0, 1.0), 1.0)
    drift = jnp.maximum(1.0 + fx.flow_drift_per_s * (print_time_s + 0.5 * dt), 0.0)
    extra = jnp.where(stops, fx.ooze_mm3 / dt, 0.0)
    return fx.flow_gain * lag * drift, extra


def bed_surface_mm(fx: Effects, xy, bed_size_mm: float):
    """Height (mm) of the bed's surface at xy (..., 2) above the nominal plane."""
    c = 0.5 * bed_size_mm
    return fx.bed_height_mm + fx.bed_tilt_x * (xy[..., 0] - c) + fx.bed_tilt_y * (xy[..., 1] - c)


def nozzle_z(fx: Effects, xy, print_height_mm: float, bed_size_mm: float):
    """The nozzle's height over the nominal plane's deposit at xy: the print height less the
    bed's rise there (the simulator's plate stays flat; the gap is what changes)."""
    return jnp.maximum(print_height_mm - bed_surface_mm(fx, xy, bed_size_mm), MIN_GAP_MM)


def backlash(fx: Effects, previous_xy, command_xy):
    """Where the carriage ends up (2,) mm for a commanded point, from where it was: per axis
    the play operator of width `backlash_mm` (the command itself at 0)."""
    half = 0.5 * fx.backlash_mm
    return jnp.clip(previous_xy, command_xy - half, command_xy + half)


def camera_centre(fx: Effects, nozzle_xy):
    """The bed point (2,) mm the in-situ camera centres on."""
    return nozzle_xy + jnp.stack([fx.camera_offset_x_mm, fx.camera_offset_y_mm])


def camera_response(fx: Effects, channel, keep):
    """The deposit channel (P, P) as the camera reads it: clip(gain c + bias, 0, 1) where `keep`
    (the view outside the nozzle's mask), unchanged (0) under the mask."""
    return jnp.where(keep, jnp.clip(fx.camera_gain * channel + fx.camera_bias, 0.0, 1.0), channel)


def evaporate(fx: Effects, heightfield, dt_s):
    """The settled deposit (n, n) mm after `dt_s` seconds of evaporation."""
    return heightfield * jnp.exp(-fx.evaporation_per_s * jnp.maximum(dt_s, 0.0))
