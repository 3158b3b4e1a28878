"""Log a simulated print in the format of a printer's (`diwbench.recording.schema`).

    res = print_slices(env, policy, [3], key, per_step=log_fields)
    write_simulated_log("logs/outline-3.mcap", env, res, 0, task="Outline-v0", seed=0, policy="baseline")

`diwbench run --log OUT.mcap` does both. The episode's key is `fold_in(PRNGKey(seed), slice)`
(`diwbench.evaluation.rollout.episode_keys`), recorded with the seed, so `replay_log` can print the same
commands under the same flow noise.
"""

from __future__ import annotations

import functools
import os
from typing import Any

import jax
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


METRICS = ("average_offset_mm", "under_mm", "over_mm", "height_std_um")


@functools.lru_cache(maxsize=8)
def _rollout_fn(env, with_flow: bool):
    """jit(keys (1, 2), index (1,), actions (T, 2), factors (T,)) -> (per-step fields, final
    metrics), batched as `print_slices` is, so a log of it replays to the bit."""
    reset, step, step_with_flow = jax.vmap(env.reset_to), jax.vmap(env.step), jax.vmap(env.step_with_flow)

    def run(keys, index, actions, factors):
        def body(st, xs):
            a, f = xs
            st = step_with_flow(st, a[None], f[None]) if with_flow else step(st, a[None])
            fields = log_fields(st)
            fields["nozzle_mm"] = st.pipeline_state.sim.nozzle_pos
            fields["flow_factor"] = st.metrics["flow_factor"]
            return st, jax.tree_util.tree_map(lambda x: x[0], fields)

        final, fields = jax.lax.scan(body, reset(keys, index), (actions, factors))
        return fields, {k: final.metrics[k][0] for k in METRICS}

    return jax.jit(run)


def rollout(env, key, slice_index: int, actions, flow_factor=None) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Slice `slice_index` printed with `actions` (T, 2) open loop from episode key `key`: the
    flow noise's draw, or the given flow, (T,) factors on the nominal flow. Returns the per-step
    `log_fields` with "nozzle_mm" (T, 3) and "flow_factor" (T,), as numpy, and the final metrics."""
    actions = jnp.asarray(actions, jnp.float32)
    with_flow = flow_factor is not None
    factors = jnp.asarray(flow_factor if with_flow else np.ones(actions.shape[0]), jnp.float32)
    run = _rollout_fn(env, with_flow)
    fields, metrics = run(jnp.asarray(key)[None], jnp.asarray([slice_index], jnp.int32), actions, factors)
    return jax.tree_util.tree_map(np.asarray, fields), {k: float(v) for k, v in metrics.items()}


def _write_steps(log: PrintLogWriter, fields: dict[str, np.ndarray], n: int) -> None:
    """The first n steps of per-step `log_fields` (with "nozzle_mm" and "flow_factor") into `log`."""
    action = np.asarray(fields["action"], np.float64)
    speed = np.asarray(action_speed(jnp.asarray(action[:, 0])), np.float64)
    for t in range(n):
        log.write_step(step=t, time_s=float(fields["time_s"][t]), action=action[t], speed_mm_s=float(speed[t]),
                       offset_mm=float(MAX_OFFSET_MM * action[t, 1]), nozzle_mm=fields["nozzle_mm"][t],
                       done=bool(fields["done"][t] > 0.5), flow_factor=float(fields["flow_factor"][t]),
                       reward=float(fields["reward"][t]), view=np.asarray(fields["view"][t]))


def write_simulated_log(path: str | os.PathLike, env, res: dict[str, Any], i: int, *, task: str, seed: int,
                        policy: str, env_overrides: dict[str, Any] | None = None, **metadata: Any) -> int:
    """Write print `i` of `print_slices` results `res` (run with `per_step=log_fields`) to
    `path` as a print log; returns the number of steps written (the print's own, up to done)."""
    fields = res.get("per_step")
    if not isinstance(fields, dict) or "view" not in fields:
        raise ValueError("write_simulated_log: res must come from print_slices(..., per_step=log_fields)")
    n = int(res["steps"][i])
    index = int(res["slice_index"][i])
    steps = {k: np.asarray(v[i]) for k, v in fields.items()}
    steps.update(nozzle_mm=res["nozzle_xyz"][i], flow_factor=res["flow_factor"][i])
    with PrintLogWriter(path, source="simulation", task=task, slice=index,
                        slice_name=env.slices.names[index] if env.slices.names else "", split=env.split,
                        seed=int(seed), episode_key=EPISODE_KEY, policy=policy, env_overrides=env_overrides or {},
                        env=env.describe(), **metadata) as log:
        _write_steps(log, steps, n)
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
    from diwbench.evaluation.rollout import episode_keys

    actions = np.asarray(actions, np.float32)
    factors = np.asarray(flow_factor, np.float32)
    if actions.ndim != 2 or actions.shape[1] != 2 or factors.shape != (actions.shape[0],):
        raise ValueError(f"record_with_flow: actions must be (T, 2) and flow_factor (T,), got {actions.shape} and "
                         f"{factors.shape}")
    key = episode_keys(jax.random.PRNGKey(seed), [int(slice_index)])[0]
    fields, final = rollout(env, key, int(slice_index), actions, factors)
    done = fields["done"] > 0.5
    n = int(np.argmax(done)) + 1 if done.any() else int(actions.shape[0])
    with PrintLogWriter(path, source="simulation", task=task, slice=int(slice_index), split=env.split, seed=int(seed),
                        episode_key=EPISODE_KEY, policy=policy, env_overrides=env_overrides or {},
                        flow_model="given per step (record_with_flow)", env=env.describe()) as log:
        _write_steps(log, fields, n)
        log.write_summary(steps=n, finished=bool(done.any()),
                          **{k: final[k] for k in ("average_offset_mm", "under_mm", "over_mm")})
    return n
