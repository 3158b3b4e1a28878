"""Log a simulated print in the format of a printer's (`diwbench.recording.schema`).

    with SimulatedLog("logs/outline-3.mcap", env, 3, task="Outline-v0", seed=0, policy="baseline") as log:
        res = print_slices(env, policy, [3], key, per_step=log_fields, on_steps=log.on_steps)
        log.finish(res)

writes the print step by step while it runs (a crash leaves every whole step; `diwbench run
--log OUT.mcap` does this), with the heightfield every `heightfield_every` steps and at the end;
`write_simulated_log` writes one print of a finished `print_slices` run instead. The episode's key is `fold_in(PRNGKey(seed), slice)`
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
HEIGHTFIELD_EVERY = 50
"""Steps between two heightfield grids of a simulated log (a 512 x 512 grid is 0.7 MB of JSON)."""


@functools.lru_cache(maxsize=8)
def _deposit_fn(env):
    return jax.jit(jax.vmap(env.sim.deposit))


def _metadata(env, index: int, *, task: str, seed: int, policy: str, env_overrides, **metadata) -> dict[str, Any]:
    return dict(task=task, slice=int(index), slice_name=env.slices.names[index] if env.slices.names else "",
                split=env.split, seed=int(seed), episode_key=EPISODE_KEY, policy=policy,
                env_overrides=env_overrides or {}, env=env.describe(), **metadata)


def _summary_metrics(env, res: dict[str, Any], i: int) -> dict[str, float]:
    metrics = {k: float(res[k][i]) for k in ("average_offset_mm", "under_mm", "over_mm")}
    if env.task == "infill":
        metrics["height_std_um"] = float(res["height_std_um"][i])
    return metrics


class SimulatedLog:
    """The print log of print `print_index` of a `print_slices` run, written while it runs.

    Pass `on_steps` to `print_slices` (with `per_step=log_fields`) and call `finish(res)` with
    its result; as a context manager, an exception (Ctrl-C included) closes the log with a
    summary naming it. Steps are written as each chunk of compiled steps comes back, up to the
    step the print finished with; the heightfield (`/diw/heightfield`, `foxglove.Grid`) after
    every `heightfield_every` steps (0: only at the end) and at the end. `overwrite`: replace an
    existing file (default: LogExistsError)."""

    def __init__(self, path: str | os.PathLike, env, slice_index: int, *, task: str, seed: int, policy: str,
                 env_overrides: dict[str, Any] | None = None, print_index: int = 0,
                 heightfield_every: int = HEIGHTFIELD_EVERY, overwrite: bool = False, **metadata: Any):
        if int(heightfield_every) < 0:
            raise ValueError(f"SimulatedLog: heightfield_every must be >= 0 steps, got {heightfield_every}")
        self.env, self.index, self.i = env, int(slice_index), int(print_index)
        self.every = int(heightfield_every)
        self.writer = PrintLogWriter(path, source="simulation", overwrite=overwrite,
                                     **_metadata(env, self.index, task=task, seed=seed, policy=policy,
                                                 env_overrides=env_overrides, **metadata))
        self.steps = 0
        self.finished = False
        self._state = None
        self._grid_at = -1
        self._next_grid = self.every
        self._last_time = 0.0

    def on_steps(self, first: int, fields: dict[str, Any], state) -> None:
        """`print_slices`' on_steps callback: write the chunk's steps of this print."""
        if self.finished:
            return
        extra = fields.get("per_step")
        if not isinstance(extra, dict) or "view" not in extra:
            raise ValueError("SimulatedLog: print_slices must run with per_step=log_fields")
        i = self.i
        chunk = {k: np.asarray(v[i]) for k, v in extra.items()}
        chunk.update(nozzle_mm=np.asarray(fields["nozzle_xyz"][i]), flow_factor=np.asarray(fields["flow_factor"][i]))
        c = chunk["action"].shape[0]
        done = chunk["done"] > 0.5
        n = int(np.argmax(done)) + 1 if done.any() else c
        if first != self.steps:
            raise ValueError(f"SimulatedLog: steps from {first} came after {self.steps} steps")
        _write_steps(self.writer, chunk, n, first=first)
        self.steps += n
        self._last_time = float(chunk["time_s"][n - 1])
        self.finished = bool(done.any())
        self._state = state
        if self.every and self.steps >= self._next_grid:
            self._heightfield()
            self._next_grid = (self.steps // self.every + 1) * self.every

    def finish(self, res: dict[str, Any]) -> int:
        """The end of the print: the last heightfield and the summary from `print_slices`'
        result `res`; closes the log. Returns the steps written."""
        if self._state is not None and self._grid_at != self.steps:
            self._heightfield()
        i = self.i
        self.writer.write_summary(steps=self.steps, finished=bool(res["done"][i]),
                                  error=None if bool(res["done"][i]) else "the step limit came first",
                                  **_summary_metrics(self.env, res, i))
        self.writer.close()
        return self.steps

    def _heightfield(self) -> None:
        sim = self._state.pipeline_state.sim
        heights = np.asarray(_deposit_fn(self.env)(sim)[self.i])
        self.writer.write_heightfield(time_s=self._last_time, height_mm=heights, cell_mm=self.env.sim.config.cell_mm)
        self._grid_at = self.steps

    def __enter__(self) -> "SimulatedLog":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.writer.__exit__(exc_type, exc, tb)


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


def _write_steps(log: PrintLogWriter, fields: dict[str, np.ndarray], n: int, first: int = 0) -> None:
    """The first n steps of per-step `log_fields` (with "nozzle_mm" and "flow_factor") into `log`,
    numbered from `first`."""
    action = np.asarray(fields["action"], np.float64)
    speed = np.asarray(action_speed(jnp.asarray(action[:, 0])), np.float64)
    for t in range(n):
        log.write_step(step=first + t, time_s=float(fields["time_s"][t]), action=action[t], speed_mm_s=float(speed[t]),
                       offset_mm=float(MAX_OFFSET_MM * action[t, 1]), nozzle_mm=fields["nozzle_mm"][t],
                       done=bool(fields["done"][t] > 0.5), flow_factor=float(fields["flow_factor"][t]),
                       reward=float(fields["reward"][t]), view=np.asarray(fields["view"][t]))


def write_simulated_log(path: str | os.PathLike, env, res: dict[str, Any], i: int, *, task: str, seed: int,
                        policy: str, env_overrides: dict[str, Any] | None = None, overwrite: bool = False,
                        **metadata: Any) -> int:
    """Write print `i` of `print_slices` results `res` (run with `per_step=log_fields`) to
    `path` as a print log, after the run (`SimulatedLog` writes while it runs); with
    `keep_deposit`, the final heightfield too. Returns the number of steps written (the
    print's own, up to done)."""
    fields = res.get("per_step")
    if not isinstance(fields, dict) or "view" not in fields:
        raise ValueError("write_simulated_log: res must come from print_slices(..., per_step=log_fields)")
    n = int(res["steps"][i])
    index = int(res["slice_index"][i])
    steps = {k: np.asarray(v[i]) for k, v in fields.items()}
    steps.update(nozzle_mm=res["nozzle_xyz"][i], flow_factor=res["flow_factor"][i])
    with PrintLogWriter(path, source="simulation", overwrite=overwrite,
                        **_metadata(env, index, task=task, seed=seed, policy=policy, env_overrides=env_overrides,
                                    **metadata)) as log:
        _write_steps(log, steps, n)
        if "deposit" in res:
            log.write_heightfield(time_s=float(steps["time_s"][n - 1]) if n else 0.0, height_mm=res["deposit"][i],
                                  cell_mm=env.sim.config.cell_mm)
        log.write_summary(steps=n, finished=bool(res["done"][i]), **_summary_metrics(env, res, i))
    return n


def record_with_flow(path: str | os.PathLike, env, slice_index: int, actions, flow_factor, *, task: str,
                     seed: int = 0, policy: str = "", env_overrides: dict[str, Any] | None = None,
                     overwrite: bool = False) -> int:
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
    with PrintLogWriter(path, source="simulation", overwrite=overwrite, task=task, slice=int(slice_index),
                        split=env.split, seed=int(seed),
                        episode_key=EPISODE_KEY, policy=policy, env_overrides=env_overrides or {},
                        flow_model="given per step (record_with_flow)", env=env.describe()) as log:
        _write_steps(log, fields, n)
        log.write_summary(steps=n, finished=bool(done.any()),
                          **{k: final[k] for k in ("average_offset_mm", "under_mm", "over_mm")})
    return n
