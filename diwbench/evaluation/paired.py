"""Paired comparison of two controllers on a task's slices: the evaluation protocol.

Both controllers print every slice in one batch of 2n envs (`paired_policy`), so each slice's
two prints share their reset key, fold_in(PRNGKey(seed), slice), and with it the flow-noise
draw; one compilation serves both. The result is the per-slice improvement of the average
offset (reference minus policy, mm; positive: the policy printed closer to the target) and the
paired t-test (`diwbench.evaluation.stats`), as the paper reports it.

    result = compare("Outline-Noisy-v0", "flow-estimate", reference="baseline", split="heldout")
    result = compare_seeds("Outline-Noisy-v0", "runs/ppo", seeds=(0, 1, 2, 3, 4))

The controllers are POLICY strings (`diwbench.control.spec`); `diwbench compare` and
`diwbench evaluate` are the commands.
"""

from __future__ import annotations

import functools
import time
from typing import Any, Callable, Sequence

import numpy as np

from diwbench.data.splits import canonical_split


@functools.lru_cache(maxsize=16)
def grouped_policy(fns: tuple[Callable, ...], n: int) -> Callable:
    """policy_fn for a batch of len(fns) * n envs: rows [i n, (i + 1) n) act with fns[i] (every
    policy computes on every row; the rows are selected). Privileged policies (`rollout.
    privileged`) get the env state, the others its observations; the group is privileged if any
    of them is. Cached, so that printing the same group again (another seed) reuses its
    compilation."""
    import jax.numpy as jnp

    from diwbench.evaluation.rollout import is_privileged, privileged

    group = jnp.arange(len(fns) * n) // n
    any_privileged = any(is_privileged(f) for f in fns)

    def act(state_or_obs, key):
        out = None
        for i, fn in enumerate(fns):
            arg = state_or_obs if is_privileged(fn) or not any_privileged else state_or_obs.obs
            a = fn(arg, key)
            out = a if out is None else jnp.where((group == i)[:, None], a, out)
        return out.astype(jnp.float32)

    return privileged(act) if any_privileged else act


def paired_policy(baseline_fn: Callable, policy_fn: Callable, n: int) -> Callable:
    """policy_fn for a batch of 2n envs: rows [0, n) act with the baseline, rows [n, 2n) with
    the policy (`grouped_policy` of the two)."""
    return grouped_policy((baseline_fn, policy_fn), n)


def print_paired(env, first_fn: Callable, second_fn: Callable, max_slices: int | None, seed: int, console,
                 progress: bool, label: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], float]:
    """Print the first `max_slices` slices of `env` (all if None) with both controllers in one
    batch of 2n envs (`paired_policy`): each slice's two prints share their reset key,
    fold_in(PRNGKey(seed), slice), and so their flow noise. Returns the per-slice results of
    each (`print_slices`' arrays, first n rows and last n rows) and the wall time (s); `label`
    names the pair in the line printed on `console`, with a progress bar if `progress`."""
    import jax

    from diwbench.evaluation.rollout import print_slices, progress_bar

    n = int(env.n_slices)
    if max_slices is not None:
        if max_slices < 1:
            raise ValueError(f"max_slices must be >= 1, got {max_slices}")
        n = min(n, max_slices)
    idx = np.arange(n)
    console.print(f"{label}: {n} slices in one batch of {2 * n}")
    t0 = time.perf_counter()
    with progress_bar(console, int(env.episode_limit), 2 * n, enabled=progress) as on_chunk:
        res = print_slices(env, paired_policy(first_fn, second_fn, n), np.concatenate([idx, idx]),
                           jax.random.PRNGKey(seed), on_chunk=on_chunk)
    wall = time.perf_counter() - t0
    first = {k: np.asarray(v)[:n] for k, v in res.items() if np.ndim(v) >= 1}
    second = {k: np.asarray(v)[n:] for k, v in res.items() if np.ndim(v) >= 1}
    return first, second, wall



def _setup(task: str, policy: str, reference: str, split: str, max_slices: int | None, env,
           env_overrides: dict[str, Any] | None, console):
    """(env, reference_fn, policy_fn, console, head) for `compare` and `compare_seeds`: the env
    the two controllers need (see `compare`), their policy_fns, a console (stderr if None) and
    `head`, the JSON fields that both results start with."""
    import jax
    from rich.console import Console

    import diwbench
    from diwbench.control.spec import env_overrides_for, parse_policy

    split = canonical_split(split)
    if max_slices is not None and max_slices < 1:  # before building the env
        raise ValueError(f"max_slices must be >= 1, got {max_slices}")
    env_overrides = env_overrides_for([reference, policy], env_overrides)
    env = env if env is not None else diwbench.make(task, **{**env_overrides, "split": split})
    ref_fn, ref_info = parse_policy(reference, env)
    pol_fn, pol_info = parse_policy(policy, env)
    head = {"task": task, "split": split, "env_overrides": dict(env_overrides or {}),
            "reference": {"name": reference, **ref_info}, "policy": {"name": policy, **pol_info},
            "device": jax.devices()[0].platform}
    return env, ref_fn, pol_fn, console or Console(stderr=True), head


def compare(task: str, policy: str, reference: str = "baseline", split: str = "held_out", max_slices: int | None = None,
            seed: int = 0, png: str | None = None, console=None, progress: bool = True, env=None,
            env_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Paired comparison of `policy` against `reference` on `split` of `task` (see module doc).
    env_overrides go to `diwbench.make`; None (the default): those a checkpoint among the two was
    trained with (`--env`, from its config.json, as `brax_ppo eval` does; ValueError if two
    checkpoints differ); what a named controller needs of the env (`needed_overrides`) is added."""
    from diwbench.evaluation.flow_tracking import flow_tracking_summary
    from diwbench.evaluation.plots import plot_improvement
    from diwbench.evaluation.stats import paired_improvement, paired_slices, summary_title

    env, ref_fn, pol_fn, console, head = _setup(task, policy, reference, split, max_slices, env, env_overrides, console)
    ref, pol, wall = print_paired(env, ref_fn, pol_fn, max_slices, seed, console, progress,
                                  f"[bold]compare[/bold] {task} {head['split']}: {reference}, {policy}")
    stats, improvement, table = paired_slices(
        ref, pol, metrics=("average_offset_mm", "under_mm", "over_mm", "height_std_um", "steps", "mean_speed_mm_s"))
    n = len(improvement)
    out: dict[str, Any] = {**head, "seed": seed, "n_slices": n, "wall_s": wall, "average_offset": stats,
                           "flow_tracking": {reference: flow_tracking_summary(ref), policy: flow_tracking_summary(pol)},
                           "slices": table}
    if env.task == "infill":
        out["height_std_um"] = paired_improvement(ref["height_std_um"], pol["height_std_um"])
    if png:
        plot_improvement(improvement, png, labels=[str(i) for i in range(n)],
                         title=summary_title(f"{task} {head['split']}: {reference} - {policy}", stats))
        out["png"] = png
    return out


def compare_seeds(task: str, policy: str, reference: str = "baseline", split: str = "held_out",
                  max_slices: int | None = None, seeds: Sequence[int] = (0, 1, 2, 3, 4), png: str | None = None,
                  console=None, progress: bool = True, env=None, env_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """`compare` repeated over flow-noise `seeds` (each a paired batch of its own; one
    compilation serves all). One draw's count of improved slices moves by a few slices
    (docs/results.md, "What we learned"), so a claim about the count wants several. Returns per seed
    the paired statistics and the per-slice table (offsets and improvement, mm), the count per
    seed, and `pooled`: the paired test over every (slice, seed) pair."""
    from diwbench.evaluation.plots import plot_improvement_by_seed
    from diwbench.evaluation.stats import paired_improvement, paired_slices, summary_title

    seeds = [int(x) for x in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be one or more distinct integers, got {seeds}")
    env, ref_fn, pol_fn, console, head = _setup(task, policy, reference, split, max_slices, env, env_overrides, console)
    per_seed, refs, pols, improvements, wall = [], [], [], [], 0.0
    for seed in seeds:
        ref, pol, dt = print_paired(env, ref_fn, pol_fn, max_slices, seed, console, progress,
                                    f"[bold]compare[/bold] {task} {head['split']} seed {seed}: {reference}, {policy}")
        wall += dt
        stats, improvement, table = paired_slices(ref, pol, metrics=("average_offset_mm", "mean_speed_mm_s"))
        refs.append(ref["average_offset_mm"])
        pols.append(pol["average_offset_mm"])
        improvements.append(improvement)
        per_seed.append({"seed": seed, "average_offset": stats, "slices_improved": int(np.sum(improvement > 0)), **table})
    pooled = paired_improvement(np.concatenate(refs), np.concatenate(pols))
    out: dict[str, Any] = {
        **head, "seeds": seeds, "n_slices": len(refs[0]), "wall_s": wall,
        "slices_improved": [r["slices_improved"] for r in per_seed], "pooled": pooled, "per_seed": per_seed,
    }
    if png:
        plot_improvement_by_seed(np.stack(improvements), seeds, png,
                                 title=summary_title(f"{task} {head['split']}: {reference} - {policy}, "
                                                     f"{len(seeds)} seeds pooled", pooled))
        out["png"] = png
    return out
