"""Training wrappers: Brax's Vmap and Episode wrappers with an auto-reset that draws a fresh
episode (a new slice and flow-noise draw) for every env that finishes.

Brax's `AutoResetWrapper` restarts a finished env from the state cached at the first reset,
so with it every env would reprint the slice it started with, under the same noise, for the
whole of training. `FreshAutoResetWrapper` instead calls the env's `reset` with a new key for
the envs that are done (only when at least one is: a `lax.cond`, so steps without a finished
env cost nothing extra). Pass `wrap_for_training` to `brax.training.agents.ppo.train` as
`wrap_env_fn`.
"""

from __future__ import annotations

from typing import Callable, Optional

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import DomainRandomizationVmapWrapper, EpisodeWrapper, VmapWrapper

RESET_KEY = "reset_rng"


class FreshAutoResetWrapper(Wrapper):
    """Auto-reset a batched env with a fresh `reset` per finished episode (keys (N, 2))."""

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
        done = state.done

        def fresh(operand):
            st, ks = operand
            new = self.env.reset(ks)

            def where_done(a, b):
                d = jnp.reshape(done, (done.shape[0],) + (1,) * (a.ndim - 1))
                return jnp.where(d > 0.5, a, b)

            ps = jax.tree_util.tree_map(where_done, new.pipeline_state, st.pipeline_state)
            obs = jax.tree_util.tree_map(where_done, new.obs, st.obs)
            return ps, obs

        ps, obs = jax.lax.cond(
            jnp.any(done > 0.5), fresh, lambda op: (op[0].pipeline_state, op[0].obs), (state, reset_keys)
        )
        state.info[RESET_KEY] = next_keys
        return state.replace(pipeline_state=ps, obs=obs)


def wrap_for_training(
    env: Env,
    episode_length: int = 1000,
    action_repeat: int = 1,
    randomization_fn: Optional[Callable] = None,
) -> Wrapper:
    """Brax's training wrapper stack (`brax.envs.training.wrap`) with `FreshAutoResetWrapper`
    in place of `AutoResetWrapper`. Same signature, so it can be `ppo.train(wrap_env_fn=...)`."""
    if randomization_fn is None:
        env = VmapWrapper(env)
    else:
        env = DomainRandomizationVmapWrapper(env, randomization_fn)
    env = EpisodeWrapper(env, episode_length, action_repeat)
    return FreshAutoResetWrapper(env)
