"""Training wrappers: Brax's Vmap and Episode wrappers with an auto-reset that draws a fresh
episode (a new slice and flow-noise draw) for every env that finishes.

Brax's `AutoResetWrapper` restarts a finished env from the state cached at the first reset,
so with it every env would reprint the slice it started with, under the same noise, for the
whole of training. `FreshAutoResetWrapper` instead calls the env's `reset` with a new key for
the envs that are done. A step computes no reset when no env is done, and resets only a
fixed-size group of `max_resets` envs (the done ones, gathered) when at most that many are,
which is nearly every step of a large batch (1024 envs with episodes of ~300 steps finish ~3
a step); only a burst of more, such as the truncation of many episodes at once, pays for a
reset of the whole batch. The three branches give the same result (each env's reset key is
its own). Pass `wrap_for_training` to `brax.training.agents.ppo.train` as `wrap_env_fn`.

`ResidualActionWrapper` makes the action a (scaled) correction to another (a residual policy):
the env receives clip(center + scale * action, -1, 1), with `center` a fixed action or one that
a controller computes from the observation.
"""

from __future__ import annotations

from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import DomainRandomizationVmapWrapper, EpisodeWrapper, VmapWrapper

RESET_KEY = "reset_rng"


class FreshAutoResetWrapper(Wrapper):
    """Auto-reset a batched env (keys (N, 2)) with a fresh `reset` per finished episode.

    max_resets: the size of the gathered group of done envs reset on a step (static);
    default max(1, N // 16), where N is the batch size.
    """

    def __init__(self, env: Env, max_resets: int | None = None):
        super().__init__(env)
        if max_resets is not None and (isinstance(max_resets, bool) or not isinstance(max_resets, int) or max_resets < 1):
            raise ValueError(f"max_resets must be an int >= 1 or None, got {max_resets!r}")
        self.max_resets = max_resets

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        state.info[RESET_KEY] = jax.vmap(lambda k: jax.random.fold_in(k, 1))(rng)
        return state

    def step(self, state: State, action: jax.Array) -> State:
        if "steps" in state.info:
            steps = state.info["steps"]
            state.info.update(steps=jnp.where(state.done, jnp.zeros_like(steps), steps))
        state = state.replace(done=jnp.zeros_like(state.done))
        state = self.env.step(state, action)
        keys = state.info[RESET_KEY]
        split = jax.vmap(jax.random.split)(keys)  # (N, 2, 2)
        next_keys, reset_keys = split[:, 0], split[:, 1]
        done = state.done > 0.5
        n = done.shape[0]
        k = min(n, self.max_resets or max(1, n // 16))

        def keep(op):
            st, _ = op
            return st.pipeline_state, st.obs

        def reset_all(op):
            st, ks = op
            new = self.env.reset(ks)

            def where_done(a, b):
                return jnp.where(jnp.reshape(done, (n,) + (1,) * (a.ndim - 1)), a, b)

            return (jax.tree_util.tree_map(where_done, new.pipeline_state, st.pipeline_state),
                    jax.tree_util.tree_map(where_done, new.obs, st.obs))

        def reset_group(op):
            st, ks = op
            # the done envs' indices, padded with n (out of range: their writes are dropped)
            idx = jnp.nonzero(done, size=k, fill_value=n)[0]
            new = self.env.reset(ks[jnp.minimum(idx, n - 1)])

            def put(full, part):
                return full.at[idx].set(part, mode="drop")

            return (jax.tree_util.tree_map(put, st.pipeline_state, new.pipeline_state),
                    jax.tree_util.tree_map(put, st.obs, new.obs))

        n_done = jnp.sum(done.astype(jnp.int32))
        branch = jnp.where(n_done == 0, 0, jnp.where(n_done <= k, 1, 2))
        ps, obs = jax.lax.switch(branch, [keep, reset_group, reset_all], (state, reset_keys))
        state.info[RESET_KEY] = next_keys
        return state.replace(pipeline_state=ps, obs=obs)


class ResidualActionWrapper(Wrapper):
    """The wrapped env steps with clip(center + scale * action, -1, 1): a policy acting through
    it gives corrections to the action `center` (action_size,), in the env's normalised units,
    and an action of 0 reproduces the controller that commands `center`. `center` is a fixed
    action (for a print env: the path planner at its calibrated speed; diwbench.control.planner)
    or a controller `center(obs) -> (action_size,)` of the env's current observation (the one
    the policy acted on; e.g. diwbench.control.flow_estimate). `scale` (action_size,) in [0, 1],
    default 1, is how far each channel's correction reaches: 0 keeps that channel at `center`
    whatever the policy outputs: (1, 0) is a speed-only (velocity-only) policy, the offset on
    the planned path; (0, 1) an offset-only (displacement-only) one, at the centre's speed."""

    def __init__(self, env: Env, center, scale=None):
        super().__init__(env)
        if callable(center):
            self.center = center
        else:
            c = np.asarray(center, np.float32)
            if c.shape != (env.action_size,) or not np.all(np.isfinite(c)) or np.any(np.abs(c) > 1.0):
                raise ValueError(f"center must be {env.action_size} finite values in [-1, 1] (the env's action "
                                 f"box) or a controller center(obs), got {np.asarray(center).tolist()}")
            self.center = c
        self.scale = np.ones(env.action_size, np.float32) if scale is None else checked_action_scale(scale, env.action_size)

    def step(self, state: State, action: jax.Array) -> State:
        center = self.center(state.obs) if callable(self.center) else self.center
        return self.env.step(state, residual_action(action, center, self.scale))


def checked_action_scale(scale, n: int, name: str = "scale") -> np.ndarray:
    """`scale` as (n,) float32 if it is n finite values in [0, 1] (one per action channel);
    ValueError naming `name` otherwise."""
    k = np.asarray(scale, np.float32)
    if k.shape != (n,) or not np.all(np.isfinite(k)) or np.any(k < 0.0) or np.any(k > 1.0):
        raise ValueError(f"{name} must be {n} values in [0, 1] (one per action channel: speed, offset), "
                         f"got {np.asarray(scale).tolist()}")
    return k


def residual_action(action: jax.Array, center, scale=1.0) -> jax.Array:
    """The env action clip(center + scale * action, -1, 1) of a residual policy's `action` (..., A).
    A NaN in `action` counts as 0 (no correction) and +-inf as the largest float, so that a
    channel of scale 0 is exactly `center` whatever the policy outputs (0 x inf would be NaN)."""
    return jnp.clip(scale * jnp.nan_to_num(jnp.asarray(action, jnp.float32)) + center, -1.0, 1.0)


def wrap_for_training(
    env: Env,
    episode_length: int = 1000,
    action_repeat: int = 1,
    randomization_fn: Optional[Callable] = None,
    max_resets: int | None = None,
    allow_held_out: bool = False,
) -> Wrapper:
    """Brax's training wrapper stack (`brax.envs.training.wrap`) with `FreshAutoResetWrapper`
    in place of `AutoResetWrapper`. Same signature (plus `max_resets`, see
    `FreshAutoResetWrapper`), so it can be `ppo.train(wrap_env_fn=...)`. It refuses an env
    whose slices belong to a held-out benchmark suite (`diwbench.benchmark.guard`) unless
    `allow_held_out` (for benchmarks of speed, which train nothing)."""
    if not allow_held_out:
        from diwbench.benchmark.guard import refuse_held_out

        refuse_held_out(env)
    if randomization_fn is None:
        env = VmapWrapper(env)
    else:
        env = DomainRandomizationVmapWrapper(env, randomization_fn)
    env = EpisodeWrapper(env, episode_length, action_repeat)
    return FreshAutoResetWrapper(env, max_resets)
