"""Flow-noise model for DIW: an order-3 linear-predictive (Burg) model of measured bead widths.

Run time (JAX, reads only the shipped ``flow_noise.json``)::

    from diwbench.noise import load_flow_noise
    params = load_flow_noise(amplitude=1.0)          # validated FlowNoiseParams (a pytree)
    state = params.init(key)                          # FlowNoiseState, travel 0
    state, factor = params.step(state)                # factor for this 0.315 mm control step

Offline: ``diwbench noise-fit`` fits the model anew (to a file of the user's). See docs/flow_noise.md.
"""

from diwbench.noise.model import (
    DEFAULT_JSON,
    FlowNoiseParams,
    FlowNoiseState,
    deviation,
    init,
    load_flow_noise,
    multiplier,
    sample_deviation,
    sample_multiplier,
    step,
    validate_params,
)

__all__ = [
    "DEFAULT_JSON",
    "FlowNoiseParams",
    "FlowNoiseState",
    "deviation",
    "init",
    "load_flow_noise",
    "multiplier",
    "sample_deviation",
    "sample_multiplier",
    "step",
    "validate_params",
]
