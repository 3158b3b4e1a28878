"""A privileged reference for the speed channel: the speed set from the flow-noise factor of the
coming step, which the simulator knows and no observation shows.

    v = speed_mm_s * factor,   offset 0                                           (mm/s)

where factor is the flow multiplier that the env's noise model gives this step's 0.315 mm. The
bead's volume per mm is then the noise-free one at `speed_mm_s`: the noise is cancelled
exactly, ahead of time. A controller that sees only the view can at best infer the factor from
beads already laid, so this bounds what speed feedback on flow noise can gain on a task. It
is a diagnostic of the simulator, not a controller for a printer.

With `delay_steps` K > 0 the oracle sets this step's speed from the factor of the step K steps
back instead (1 for the step before the first K): a controller that reads the flow perfectly,
but only from beads already laid (the view masks the bed under the nozzle, about one step each
way). How much its gain falls with K shows how much of the gain a causal controller can have.

It acts through the env (`FlowOracleEnv` wraps it), since it reads the env's noise state inside
a step, which no policy of observations can; `python -m studies.flow_oracle` runs it against
the planner. Our own, because no library knows our env's noise state.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from diwbench.envs.print_env import MAX_SPEED_MM_S, MIN_SPEED_MM_S, STEP_MM, speed_action


def checked_speed(speed_mm_s: float) -> float:
    """`speed_mm_s` as a float; ValueError unless it lies in the env's speed range (mm/s)."""
    if not MIN_SPEED_MM_S <= float(speed_mm_s) <= MAX_SPEED_MM_S:
        raise ValueError(f"speed_mm_s must be in [{MIN_SPEED_MM_S}, {MAX_SPEED_MM_S}] mm/s, got {speed_mm_s}")
    return float(speed_mm_s)


MAX_DELAY_STEPS = 64
HISTORY_KEY = "oracle_flow_factors"
"""state.info key of a delayed oracle's past flow factors, (delay_steps,), newest first."""


def checked_delay(delay_steps: int) -> int:
    """`delay_steps` as an int; ValueError unless it is an integer in [0, MAX_DELAY_STEPS]."""
    if isinstance(delay_steps, bool) or not isinstance(delay_steps, (int, np.integer)) \
            or not 0 <= int(delay_steps) <= MAX_DELAY_STEPS:
        raise ValueError(f"delay_steps must be an integer in [0, {MAX_DELAY_STEPS}] (control steps), got {delay_steps!r}")
    return int(delay_steps)


class FlowOracleEnv:
    """`env` whose step ignores the action given and commands speed_mm_s * (this step's flow
    factor), offset 0; with delay_steps = K > 0, speed_mm_s * (the factor K steps back), the
    past factors kept in state.info[HISTORY_KEY]. Everything else is `env`'s (attribute access
    is passed through)."""

    def __init__(self, env, speed_mm_s: float, delay_steps: int = 0):
        self._env = env
        self.speed_mm_s = checked_speed(speed_mm_s)
        self.delay_steps = checked_delay(delay_steps)

    def __getattr__(self, name):
        return getattr(self._env, name)

    def oracle_action(self, state) -> jax.Array:
        """(2,) action of the oracle for one env's state."""
        if self.delay_steps:
            factor = state.info[HISTORY_KEY][-1]
        else:
            _, factor = self._env.noise_params.step(state.pipeline_state.noise, STEP_MM)
        v = jnp.clip(self.speed_mm_s * factor, MIN_SPEED_MM_S, MAX_SPEED_MM_S)
        return jnp.stack([speed_action(v), jnp.zeros(())]).astype(jnp.float32)

    def reset_to(self, rng, slice_index):
        state = self._env.reset_to(rng, slice_index)
        if self.delay_steps:
            state = state.replace(info={**state.info, HISTORY_KEY: jnp.ones((self.delay_steps,), jnp.float32)})
        return state

    def step(self, state, action):
        del action
        new = self._env.step(state, self.oracle_action(state))
        if self.delay_steps:  # the factor this step applied joins the history (a done env's reads 1)
            past = state.info[HISTORY_KEY]
            now = new.metrics["flow_factor"].astype(jnp.float32)
            new = new.replace(info={**new.info, HISTORY_KEY: jnp.concatenate([now[None], past[:-1]])})
        return new


def oracle_policy(env, speed_mm_s: float):
    """The oracle (delay 0) as a privileged batched policy_fn(state, key) -> (N, 2) for
    `diwbench.evaluation.rollout.print_slices`: it reads each env's flow-noise state, so it is
    paired with other controllers in one batch like any policy."""
    from diwbench.evaluation.rollout import privileged

    oracle = FlowOracleEnv(env, speed_mm_s)

    def act(state, key=None):
        del key
        return jax.vmap(oracle.oracle_action)(state)

    return privileged(act)
