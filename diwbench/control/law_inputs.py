"""What the hand-written laws (diwbench.control.width_feedback, diwbench.control.flow_estimate)
read of their settings and of an observation's "state" vector, checked, so that bad input is
named in one way: the setting and its range, or the state's expected size and the env options
that give it."""

from __future__ import annotations

import numbers

from diwbench.envs.observation import STATE_KEY
from diwbench.envs.print_env import BEAD_POINTS


def checked_number(name: str, value, lo: float, hi: float) -> float:
    """`value` as a float if it is a real number (not a bool) in [lo, hi]; ValueError naming `name`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not lo <= float(value) <= hi:
        raise ValueError(f"{name} must be a number in [{lo}, {hi}], got {value!r}")
    return float(value)


def checked_near(near) -> int:
    """`near`, how many bead-profile points a law averages, if an integer in [1, 12]."""
    if isinstance(near, bool) or not isinstance(near, numbers.Integral) or not 1 <= near <= BEAD_POINTS:
        raise ValueError(f"near must be an integer in [1, {BEAD_POINTS}], got {near!r}")
    return int(near)


def state_vector(obs, size: int, law: str, holds: str, options: str):
    """obs["state"] (..., size); ValueError naming the law, what the state `holds` and the env
    `options` that give it if obs has no state or one of another size."""
    state = obs.get(STATE_KEY) if isinstance(obs, dict) else None
    if state is None or state.shape[-1:] != (size,):
        raise ValueError(f"the {law} reads obs[{STATE_KEY!r}] (..., {size}): {holds}; make the env with {options}, "
                         f"got {None if state is None else state.shape}")
    return state
