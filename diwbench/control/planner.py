"""The paper's baseline controller: the path planner's plan executed open loop, at constant
speed with zero offset, the speed calibrated so that the simulated bead is as wide as the
planner assumed (`diwbench.control.calibration`)."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from diwbench.control import calibration
from diwbench.envs.print_env import MAX_OFFSET_MM, MAX_SPEED_MM_S, MIN_SPEED_MM_S, speed_action  # noqa: F401 (re-exported)


def action_for(speed_mm_s: float, offset_mm: float = 0.0) -> jnp.ndarray:
    """The action in [-1, 1]^2 that commands `speed_mm_s` (0.2 to 2 mm/s) and `offset_mm`
    (+-0.315 mm, left of the print direction)."""
    if not MIN_SPEED_MM_S <= speed_mm_s <= MAX_SPEED_MM_S:
        raise ValueError(f"speed must be in [{MIN_SPEED_MM_S}, {MAX_SPEED_MM_S}] mm/s, got {speed_mm_s}")
    if not -MAX_OFFSET_MM <= offset_mm <= MAX_OFFSET_MM:
        raise ValueError(f"offset must be in [-{MAX_OFFSET_MM}, {MAX_OFFSET_MM}] mm, got {offset_mm}")
    return jnp.array([speed_action(speed_mm_s), offset_mm / MAX_OFFSET_MM], jnp.float32)


def constant_policy(speed_mm_s: float, offset_mm: float = 0.0) -> Callable:
    """policy_fn(obs, key) -> actions: the same action for every env of a batch."""
    a = action_for(speed_mm_s, offset_mm)

    def policy(obs, key=None):
        del key
        leaf = jax.tree_util.tree_leaves(obs)[0]
        batch = leaf.shape[:-3]  # pixel obs are (..., H, W, C)
        return jnp.broadcast_to(a, batch + (2,))

    return policy


def make_policy(env, calibration_file=None) -> Callable:
    """The calibrated path-planner baseline for `env`'s task (constant speed, zero offset)."""
    return constant_policy(calibration.speed_for(env, calibration_file), 0.0)
