"""The library of effects the mismatch tool can name: each an explicit term of the simulator
(`diwbench.envs.effects`, off at its default), the physics it stands for, and how it is fitted.

    LIBRARY["pressure_lag"].params        # ("pressure_lag_s",)
    LIBRARY["camera_gain"].kind           # "measurement": the camera, not the ink

A fitted model is a set of effect parameters, which is also a task override
(`effects = { pressure_lag_s = 0.8 }`), so a policy can train on it.
"""

from __future__ import annotations

import dataclasses

from diwbench.envs.effects import PARAMS

KINDS = {
    "flow": "how much ink leaves the nozzle, and when",
    "ink": "what the ink does once laid",
    "machine": "where the nozzle really is",
    "measurement": "how the camera sees the deposit (not ink physics: the deposit is as simulated)",
}


@dataclasses.dataclass(frozen=True)
class Effect:
    """One effect of the library.

    params: its parameters in `diwbench.envs.effects.PARAMS`. kind: a key of KINDS. physics:
    what it stands for, in a sentence. probe: a plausible size of each parameter (the first
    finite-difference step of a fit). bounds: (low, high) of each parameter in a fit. log: fit
    the parameter's logarithm (a factor spanning decades). rendered: a camera effect, fitted on
    re-renderings of the replay's deposit rather than by replaying the print.
    """

    name: str
    params: tuple[str, ...]
    kind: str
    physics: str
    probe: tuple[float, ...]
    bounds: tuple[tuple[float, float], ...]
    log: tuple[bool, ...] = ()
    rendered: bool = False

    @property
    def n_params(self) -> int:
        return len(self.params)

    @property
    def off(self) -> tuple[float, ...]:
        return tuple(PARAMS[p][0] for p in self.params)

    def is_log(self, i: int) -> bool:
        return bool(self.log and self.log[i])


LIBRARY: dict[str, Effect] = {e.name: e for e in (
    Effect("flow_gain", ("flow_gain",), "flow",
           "the flow's level is off (the dispensing pressure's calibration): a constant factor on the flow",
           (1.15,), ((0.3, 3.0),)),
    Effect("pressure_lag", ("pressure_lag_s",), "flow",
           "the pressure builds up after each run starts (syringe compliance, ink compressibility): "
           "flow 1 - exp(-t / tau) from the run's start",
           (0.6,), ((0.0, 5.0),)),
    Effect("ooze", ("ooze_mm3",), "flow",
           "ink keeps flowing as the nozzle stops at a run's end: a volume more at each stop",
           (0.04,), ((0.0, 0.3),)),
    Effect("flow_drift", ("flow_drift_per_s",), "flow",
           "the flow drifts over the print (an emptying syringe, pressure decay): factor 1 + rate t",
           (0.01,), ((-0.08, 0.08),)),
    Effect("spreading", ("spreading_factor",), "ink",
           "the deposit spreads faster or slower than the ink model's (its viscosity divided by the factor)",
           (5.0,), ((0.1, 40.0),), log=(True,)),
    Effect("evaporation", ("evaporation_per_s",), "ink",
           "the deposit shrinks with time (solvent evaporating): exp(-rate t) since it was laid",
           (0.02,), ((0.0, 0.2),)),
    Effect("bed_height", ("bed_height_mm",), "machine",
           "the bed stands higher or lower than its nominal level: a nozzle gap off by a constant",
           (0.04,), ((-0.15, 0.15),)),
    Effect("bed_tilt", ("bed_tilt_x", "bed_tilt_y"), "machine",
           "the bed is tilted: the nozzle gap varies linearly with x and y (mm per mm)",
           (0.01, 0.01), ((-0.05, 0.05), (-0.05, 0.05))),
    Effect("backlash", ("backlash_mm",), "machine",
           "play in the axes: after a reversal the carriage lags the command by the backlash",
           (0.05,), ((0.0, 0.4),)),
    Effect("camera_offset", ("camera_offset_x_mm", "camera_offset_y_mm"), "measurement",
           "the camera does not look straight at the nozzle: its view is centred off it (bed frame, mm)",
           (0.05, 0.05), ((-0.6, 0.6), (-0.6, 0.6)), rendered=True),
    Effect("camera_gain", ("camera_gain", "camera_bias"), "measurement",
           "the camera reads the deposit brighter or darker, or with an offset: gain c + bias",
           (1.1, 0.03), ((0.3, 3.0), (-0.3, 0.3)), rendered=True),
)}
"""Every effect the tool fits, by name."""


def effect_names(names=None) -> list[str]:
    """The library's names, or `names` (an iterable) checked against it (ValueError naming the
    unknown ones)."""
    if names is None:
        return list(LIBRARY)
    names = list(names)
    bad = [n for n in names if n not in LIBRARY]
    if bad:
        raise ValueError(f"unknown effects {bad}; the library holds {list(LIBRARY)}")
    return names


def values_of(names, theta) -> dict[str, float]:
    """{env effect parameter: value} of effects `names` at the concatenated parameters `theta`."""
    out, i = {}, 0
    for n in names:
        for p in LIBRARY[n].params:
            out[p] = float(theta[i])
            i += 1
    return out
