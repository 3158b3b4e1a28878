"""What the flow studies share (`studies.flow_oracle`, `studies.flow_probe`): a noisy task's split with its
calibrated path planner, and the JSON header of a study's result."""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from diwbench.data.splits import canonical_split


def noisy_split(task: str, split: str, max_slices: int | None, env_overrides: dict[str, Any] | None):
    """(env, slice indices (n,), the calibrated planner's policy_fn) for `split` ('train' or
    'heldout', or any name of `diwbench.data.splits.SPLIT_NAMES`) of `task`, its first `max_slices` slices (all if
    None). ValueError naming the argument for an unknown split, max_slices < 1, or a task
    without flow noise (there the oracle is the constant speed and the probe has nothing to read)."""
    import diwbench
    from diwbench.control import planner

    split = canonical_split(split)
    if max_slices is not None and max_slices < 1:
        raise ValueError(f"max_slices must be >= 1, got {max_slices}")
    env = diwbench.make(task, **{**(env_overrides or {}), "split": split})
    if env.noise_amplitude == 0:
        raise ValueError(f"task {task!r} has no flow noise (noise = 0): the oracle is the constant speed")
    n = int(env.n_slices) if max_slices is None else min(int(env.n_slices), max_slices)
    return env, np.arange(n), planner.make_policy(env)


def study_header(task: str, env, split: str, seed: int, n: int, env_overrides) -> dict[str, Any]:
    """The keys that open a study's result: what was printed, with which planner, where."""
    from diwbench.control import calibration

    return {"task": task, "split": split, "seed": seed, "n_slices": n,
            "env_overrides": dict(env_overrides or {}), "planner_speed_mm_s": calibration.speed_for(env),
            "device": jax.devices()[0].platform}
