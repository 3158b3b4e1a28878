"""Log a simulated print in the format of a printer's (`diwbench.recording.schema`).

    res = print_slices(env, policy, [3], key, per_step=log_fields)
    write_simulated_log("logs/outline-3.mcap", env, res, 0, task="Outline-v0", seed=0, policy="baseline")

`diwbench run --log OUT.mcap` does both. The episode's key is `fold_in(PRNGKey(seed), slice)`
(`diwbench.evaluate.episode_keys`), recorded with the seed, so `replay_log` can print the same
commands under the same flow noise.
"""

from __future__ import annotations

import os
from typing import Any

import jax.numpy as jnp
import numpy as np

from diwbench.envs.observation import PIXELS_KEY
from diwbench.envs.print_env import MAX_OFFSET_MM, action_speed
from diwbench.recording.writer import PrintLogWriter

EPISODE_KEY = "fold_in(PRNGKey(seed), slice)"
"""How a simulated print's episode key follows from the recorded seed and slice index."""


def log_fields(state) -> dict[str, jnp.ndarray]:
    """The per-step values a log needs beyond `print_slices`' own, from the batched env state
    after a step (a `print_slices` `per_step` function; module-level, so its compiled loop is
    cached): the executed action (N, 2), the print time (N,) s, the reward (N,), done (N,) and
    the in-situ view as uint8 (N, 84, 84, 3)."""
    ps = state.pipeline_state
    view = jnp.clip(jnp.round(state.obs[PIXELS_KEY] * 255.0), 0, 255).astype(jnp.uint8)
    return {"action": ps.last_action, "time_s": ps.sim.time, "reward": state.reward, "done": state.done,
            "view": view}


def write_simulated_log(path: str | os.PathLike, env, res: dict[str, Any], i: int, *, task: str, seed: int,
                        policy: str, env_overrides: dict[str, Any] | None = None, **metadata: Any) -> int:
    """Write print `i` of `print_slices` results `res` (run with `per_step=log_fields`) to
    `path` as a print log; returns the number of steps written (the print's own, up to done)."""
    fields = res.get("per_step")
    if not isinstance(fields, dict) or "view" not in fields:
        raise ValueError("write_simulated_log: res must come from print_slices(..., per_step=log_fields)")
    n = int(res["steps"][i])
    index = int(res["slice_index"][i])
    action = np.asarray(fields["action"][i], np.float64)
    speed = np.asarray(action_speed(jnp.asarray(action[:, 0])), np.float64)
    with PrintLogWriter(path, source="simulation", task=task, slice=index,
                        slice_name=env.slices.names[index] if env.slices.names else "", split=env.split,
                        seed=int(seed), episode_key=EPISODE_KEY, policy=policy, env_overrides=env_overrides or {},
                        env=env.describe(), **metadata) as log:
        for t in range(n):
            log.write_step(step=t, time_s=float(fields["time_s"][i, t]), action=action[t],
                           speed_mm_s=float(speed[t]), offset_mm=float(MAX_OFFSET_MM * action[t, 1]),
                           nozzle_mm=res["nozzle_xyz"][i, t], done=bool(fields["done"][i, t] > 0.5),
                           flow_factor=float(res["flow_factor"][i, t]), reward=float(fields["reward"][i, t]),
                           view=np.asarray(fields["view"][i, t]))
        metrics = {k: float(res[k][i]) for k in ("average_offset_mm", "under_mm", "over_mm")}
        if env.task == "infill":
            metrics["height_std_um"] = float(res["height_std_um"][i])
        log.write_summary(steps=n, finished=bool(res["done"][i]), **metrics)
    return n


def record_with_flow(path: str | os.PathLike, env, slice_index: int, actions, flow_factor, *, task: str,
                     seed: int = 0, policy: str = "", env_overrides: dict[str, Any] | None = None) -> int:
    """Simulate slice `slice_index` under a given flow, (T,) factors on the nominal flow, with
    the actions (T, 2) open loop, and log it as a recording: a print whose physics is known, to
    check `diwbench mismatch` against (the log's flow_factor is the truth). The print stops at
    the route's end or after T steps; returns the steps written."""
    import jax

    from diwbench.evaluate import episode_keys

    actions = jnp.asarray(actions, jnp.float32)
    factors = jnp.asarray(flow_factor, jnp.float32)
    if actions.ndim != 2 or actions.shape[1] != 2 or factors.shape != (actions.shape[0],):
        raise ValueError(f"record_with_flow: actions must be (T, 2) and flow_factor (T,), got {actions.shape} and "
                         f"{factors.shape}")

    def body(st, xs):
        a, f = xs
        st = env.step_with_flow(st, a, f)
        fields = jax.tree_util.tree_map(lambda x: x[0], log_fields(jax.tree_util.tree_map(lambda x: x[None], st)))
        fields["nozzle_mm"] = st.pipeline_state.sim.nozzle_pos
        return st, fields

    key = episode_keys(jax.random.PRNGKey(seed), [int(slice_index)])[0]
    final, fields = jax.jit(lambda k, xs: jax.lax.scan(body, env.reset_to(k, int(slice_index)), xs))(key, (actions, factors))
    fields = jax.device_get(fields)
    done = np.asarray(fields["done"]) > 0.5
    n = int(np.argmax(done)) + 1 if done.any() else int(actions.shape[0])
    speed = np.asarray(action_speed(actions[:, 0]), np.float64)
    with PrintLogWriter(path, source="simulation", task=task, slice=int(slice_index), split=env.split, seed=int(seed),
                        episode_key=EPISODE_KEY, policy=policy, env_overrides=env_overrides or {},
                        flow_model="given per step (record_with_flow)", env=env.describe()) as log:
        for t in range(n):
            log.write_step(step=t, time_s=float(fields["time_s"][t]), action=np.asarray(actions[t], np.float64),
                           speed_mm_s=float(speed[t]), offset_mm=float(MAX_OFFSET_MM * actions[t, 1]),
                           nozzle_mm=fields["nozzle_mm"][t], done=bool(done[t]), flow_factor=float(factors[t]),
                           reward=float(fields["reward"][t]), view=np.asarray(fields["view"][t]))
        metrics = {k: float(final.metrics[k]) for k in ("average_offset_mm", "under_mm", "over_mm")}
        log.write_summary(steps=n, finished=bool(done.any()), **metrics)
    return n
