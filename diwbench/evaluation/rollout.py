"""Print slices with a policy and collect the paper's metrics (batched over slices).

    results = print_slices(env, policy_fn, [0, 1, 2], jax.random.PRNGKey(0))
    results["average_offset_mm"]   # (3,) per slice

`policy_fn(obs, key) -> actions` takes a batch of observations ({"pixels/view": (N, 84, 84,
3)}) and returns (N, 2) actions in [-1, 1]; a policy marked privileged (`privileged(fn)`,
e.g. the flow oracle) is given the batched env state instead of its observations. Each
slice's episode key is `fold_in(key, slice_index)`, so two policies evaluated with the same key
see the same flow noise on each slice (a paired comparison); `draw_keys` gives the keys of
several flow-noise draws at once. The batch is split over every local device (its leading
axis sharded), padded to a multiple of the device count.
"""

from __future__ import annotations

import contextlib
import functools
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from diwbench.envs.print_env import action_speed

METRICS = ("average_offset_mm", "under_mm", "over_mm", "height_std_um")


def episode_keys(key: jax.Array, slice_indices) -> jax.Array:
    """(N, 2) episode keys, one per slice index: fold_in(key, index)."""
    idx = jnp.asarray(slice_indices, jnp.int32)
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(idx)


def draw_keys(slice_indices, draws: Sequence[int]) -> jax.Array:
    """(len(draws) * N, 2) episode keys of flow-noise draw d of each slice, draw-major:
    fold_in(PRNGKey(d), slice), the key that `print_slices(..., key=PRNGKey(d))` gives the slice,
    so that draw d of a batch of draws is the print of seed d alone."""
    return jnp.concatenate([episode_keys(jax.random.PRNGKey(int(d)), slice_indices) for d in draws])


def privileged(policy_fn: Callable) -> Callable:
    """Mark `policy_fn(state, key) -> actions` as reading the batched env state (privileged
    information such as the flow noise) instead of the observations."""
    policy_fn.privileged = True
    return policy_fn


def is_privileged(policy_fn: Callable) -> bool:
    return bool(getattr(policy_fn, "privileged", False))


@functools.lru_cache(maxsize=8)
def _compiled(env, policy_fn, chunk: int, record: bool, per_step: Callable | None):
    reset = jax.jit(jax.vmap(env.reset_to))

    def run_chunk(state, key):
        def body(carry, k):
            st = carry
            act = policy_fn(st, k) if is_privileged(policy_fn) else policy_fn(st.obs, k)
            st = jax.vmap(env.step)(st, act)
            frames = ()
            if record:
                deposit = jax.vmap(env.sim.deposit)(st.pipeline_state.sim)
                frames = (deposit > env.coverage_threshold_mm, st.obs["pixels/view"].astype(jnp.float16))
            speed = action_speed(st.pipeline_state.last_action[:, 0])  # the speed this step commanded
            extra = per_step(st) if per_step is not None else ()
            return st, (st.pipeline_state.sim.nozzle_pos, st.done, st.reward, speed, st.metrics["flow_factor"], frames,
                        extra)

        return jax.lax.scan(body, state, jax.random.split(key, chunk))

    return reset, jax.jit(run_chunk)


@contextlib.contextmanager
def progress_bar(console, limit: int, n_prints: int, enabled: bool = True):
    """A rich progress bar of `print_slices` on `console`: yields its `on_chunk` callback. The
    bar counts control steps up to `limit` and the finished prints of `n_prints`, and fills
    once all are finished."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("steps, {task.fields[done]}/%d prints done" % n_prints), TimeElapsedColumn(),
                  console=console, disable=not enabled) as bar:
        task = bar.add_task("compiling and printing", total=limit, done=0)
        yield lambda t, lim, d: bar.update(task, completed=lim if d == n_prints else t, done=d,
                                           description="printing")


def print_slices(
    env,
    policy_fn: Callable,
    slice_indices: Sequence[int],
    key: jax.Array,
    *,
    max_steps: int | None = None,
    chunk: int = 8,
    on_chunk: Callable[[int, int, int], None] | None = None,
    keep_deposit: bool = False,
    record: bool = False,
    per_step: Callable | None = None,
    on_steps: Callable[[int, dict, object], None] | None = None,
    keys: jax.Array | None = None,
) -> dict[str, np.ndarray]:
    """Print each slice of `slice_indices` once with `policy_fn` (all in one batch).

    Env i's episode key is fold_in(key, slice_indices[i]), or keys[i] when `keys` (N, 2) is
    given (`draw_keys`: several flow-noise draws of each slice in one batch); `key` also seeds
    the policy's own randomness.

    Returns per-slice arrays: the final METRICS, "steps" (control steps until done),
    "return" (sum of rewards), "score" (final whole-bed score in reward units),
    "mean_speed_mm_s" (the commanded speed averaged over the steps the print took, mm/s),
    "speed_mm_s" and "flow_factor" (N, T): every step's commanded speed (mm/s) and the flow
    noise's factor on the nominal flow during it (see `flow_tracking`),
    "done" (finished within `max_steps`, default env.episode_limit), "slice_index", and
    "nozzle_xyz" (N, T, 3) mm, the nozzle after every step; with `keep_deposit`, also
    "deposit" (N, R, R) mm heights and "target" (N, R, R); with `record`, per-step frames
    "coverage_frames" (N, T, R, R) bool and "view_frames" (N, T, 84, 84, 3) float16 (for
    videos; host memory grows with T); with `per_step(state) -> (N, ...) array`, a function of
    the batched env state after each step (traced in the loop, so only what it returns is kept),
    "per_step" (N, T, ...) (a pytree of such arrays if it returns one). `on_chunk(steps, max_steps, n_done)` reports progress.
    `on_steps(first_step, fields, state)` sees each chunk of steps as it is done, on the host:
    fields "nozzle_xyz" (N, c, 3), "done" (N, c) bool, "reward", "speed_mm_s", "flow_factor"
    (N, c) and, with `per_step`, "per_step" (N, c, ...), for steps first_step .. first_step + c - 1;
    state is the batched env state after the chunk (for what is costly to keep every step, such
    as the heightfield). A log written from it holds every step done before a crash.
    """
    idx = np.asarray(slice_indices, np.int32).reshape(-1)
    if idx.size == 0:
        raise ValueError("slice_indices: expected at least one slice index")
    if idx.min() < 0 or idx.max() >= env.n_slices:
        raise ValueError(f"slice_indices must be in [0, {env.n_slices}), got {idx.tolist()}")
    limit = int(max_steps or env.episode_limit)
    if limit < 1:
        raise ValueError(f"max_steps must be >= 1, got {limit}")
    # the largest chunk <= `chunk` that divides the limit, so exactly `limit` steps run at most
    chunk = max(c for c in range(1, min(int(chunk), limit) + 1) if limit % c == 0)
    ekeys = episode_keys(key, idx) if keys is None else jnp.asarray(keys)
    if ekeys.shape != (idx.size, 2):
        raise ValueError(f"keys: expected one PRNG key per slice index, shape ({idx.size}, 2), got {ekeys.shape}")
    n_real = idx.size
    idx, ekeys = _padded_to_devices(idx, ekeys)
    reset, run_chunk = _compiled(env, policy_fn, chunk, bool(record), per_step)
    state = _sharded(reset(ekeys, jnp.asarray(idx)))
    steps = np.zeros(len(idx), np.int32)
    ret = np.zeros(len(idx), np.float64)
    path, speeds, factors = [], [], []
    cover, views, extras = [], [], []
    done_before = np.zeros(len(idx), bool)
    k = jax.random.fold_in(key, 2**20)
    t = 0
    while t < limit:
        k, kc = jax.random.split(k)
        state, (pos, done, rew, speed, factor, frames, extra) = run_chunk(state, kc)
        if per_step is not None:
            extras.append(jax.tree_util.tree_map(lambda a: np.asarray(a).swapaxes(0, 1), extra))
        if record:
            cover.append(np.asarray(frames[0]).swapaxes(0, 1))
            views.append(np.asarray(frames[1]).swapaxes(0, 1))
        done = np.asarray(done) > 0.5  # (chunk, N)
        ret += np.asarray(rew, np.float64).sum(axis=0)
        path.append(np.asarray(pos).transpose(1, 0, 2))
        speeds.append(np.asarray(speed).T)
        factors.append(np.asarray(factor).T)
        if on_steps is not None:
            fields = {"nozzle_xyz": path[-1], "done": done.T.copy(), "reward": np.asarray(rew).T,
                      "speed_mm_s": speeds[-1], "flow_factor": factors[-1]}
            if per_step is not None:
                fields["per_step"] = extras[-1]
            if idx.size != n_real:  # the rows that padded the batch to the device count are not shown
                fields = jax.tree_util.tree_map(lambda a: a[:n_real], fields)
            on_steps(t, fields, state)
        for j in range(done.shape[0]):
            newly = done[j] & ~done_before
            steps[newly] = t + j + 1
            done_before |= done[j]
        t += done.shape[0]
        if on_chunk is not None:
            on_chunk(min(t, limit), limit, int(done_before.sum()))
        if done_before.all():
            break
    steps[~done_before] = t
    out = {name: np.asarray(state.metrics[name]) for name in METRICS}
    out["steps"] = steps
    out["return"] = ret
    out["score"] = np.asarray(state.pipeline_state.score) * env.reward_scale
    out["done"] = done_before
    out["slice_index"] = idx
    nozzle = np.concatenate(path, axis=1)
    out["nozzle_xyz"] = nozzle
    out["speed_mm_s"] = np.concatenate(speeds, axis=1).astype(np.float32)
    taken = np.arange(out["speed_mm_s"].shape[1])[None, :] < steps[:, None]  # the steps before finishing
    out["mean_speed_mm_s"] = (out["speed_mm_s"] * taken).sum(axis=1, dtype=np.float64) / np.maximum(steps, 1)
    out["flow_factor"] = np.concatenate(factors, axis=1)
    if record:
        out["coverage_frames"] = np.concatenate(cover, axis=1)
        out["view_frames"] = np.concatenate(views, axis=1)
    if per_step is not None:
        out["per_step"] = jax.tree_util.tree_map(lambda *parts: np.concatenate(parts, axis=1), *extras)
    if keep_deposit:
        out["deposit"] = np.asarray(jax.vmap(env.sim.deposit)(state.pipeline_state.sim))
        out["target"] = np.asarray(env.routes.target[jnp.asarray(idx)])
    if idx.size != n_real:  # drop the rows that padded the batch to the device count
        out = jax.tree_util.tree_map(lambda a: a[:n_real] if np.ndim(a) >= 1 else a, out)
    return out


def _padded_to_devices(idx: np.ndarray, keys: jax.Array) -> tuple[np.ndarray, jax.Array]:
    """idx (N,) and keys (N, 2) padded to a multiple of the local device count by repeating the
    last entry (a copy of the last print, dropped from the results)."""
    n_dev = jax.local_device_count()
    pad = (-idx.size) % n_dev
    if pad == 0:
        return idx, keys
    return (np.concatenate([idx, np.repeat(idx[-1:], pad)]),
            jnp.concatenate([keys, jnp.repeat(keys[-1:], pad, axis=0)]))


def _sharded(state):
    """The batched state with its leading axis split over every local device (a no-op on one)."""
    devices = jax.local_devices()
    if len(devices) == 1:
        return state
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    sharding = NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))
    return jax.device_put(state, sharding)
