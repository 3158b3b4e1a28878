"""A PPO run's last policy against the path-planner baseline on a task's slices, paired (the
library's protocol, `diwbench.evaluation.paired`), with what a run's evaluation records besides:
the checkpoint step, its action centre and scale, and how much of the flow noise it follows.
`diwbench evaluate --policy RUN` scores any policy the same way; this adds the run's own
diagnostics (`--action-scale`, `--baseline-speed`)."""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

import diwbench
from diwbench.control.checkpoint import load_policy, run_env_overrides
from diwbench.data.splits import canonical_split
from diwbench.evaluation.paired import print_paired


def evaluate(checkpoint: str, split: str = "held_out", task: str | None = None, max_slices: int | None = None,
             seed: int = 0, png: str | None = None, env=None, baseline_fn: Callable | None = None,
             console=None, progress: bool = True, action_scale: Sequence[float] | None = None) -> dict[str, Any]:
    """Print every slice of `split` with the path-planner baseline and with the policy under the
    same flow-noise draws; per-slice offsets, improvement (baseline - policy, mm) and the paired
    t-test. Both controllers run in one batch of 2n envs (`print_slices` on the slice indices
    listed twice), so each slice's two prints share their reset key, fold_in(key, slice), and
    with it the flow-noise draws; one compilation serves both. env, baseline_fn: overrides;
    progress: a progress bar of control steps and finished prints (on `console`); action_scale:
    evaluate with this per-channel scale instead of the run's (`load_policy`)."""
    from diwbench.evaluation.flow_tracking import flow_tracking_summary
    from diwbench.evaluation.plots import plot_improvement
    from diwbench.evaluation.stats import paired_improvement, paired_slices, summary_title

    split = canonical_split(split)
    policy = load_policy(checkpoint, deterministic=True, action_scale=action_scale)
    run = policy.run or {}
    task = task or run.get("task")
    if env is None:
        if not task:
            raise ValueError(f"task: no config.json found above {checkpoint}; pass --task")
        env = diwbench.make(task, **{**run_env_overrides(run), "split": split})
    policy.check_env(env)
    if baseline_fn is None:
        from diwbench.control.planner import make_policy

        baseline_fn = make_policy(env)
    from rich.console import Console

    console = console or Console(stderr=True)
    base, pol, wall = print_paired(env, baseline_fn, policy.batched, max_slices, seed, console, progress,
                                   f"[bold]eval[/bold] {task} {split}: baseline, PPO step {policy.step:,}")
    n = len(base["average_offset_mm"])
    infill = env.task == "infill" and "height_std_um" in base  # as baselines.compare tells it
    metrics = ["average_offset_mm"] + [m for m in ("under_mm", "over_mm", "steps", "done", "return", "score", "mean_speed_mm_s")
                                   if m in base]
    metrics += ["height_std_um"] if infill else []
    stats, improvement, table = paired_slices(base, pol, names=("baseline", "policy"), metrics=metrics)
    result: dict[str, Any] = {
        "task": task, "split": split, "checkpoint": policy.step_dir, "checkpoint_step": policy.step,
        "seed": seed, "n_slices": n, "wall_s": wall, "average_offset": stats,
        "action_scale": None if policy.action_scale is None else policy.action_scale.tolist(),
        "action_center_law": policy.center_law,
        "mean_speed_mm_s": {"baseline": float(np.mean(base["mean_speed_mm_s"])),
                            "policy": float(np.mean(pol["mean_speed_mm_s"]))},
        "flow_tracking": {"baseline": flow_tracking_summary(base), "policy": flow_tracking_summary(pol)},
        "slices": table,
    }
    if infill:
        result["height_std_um"] = paired_improvement(base["height_std_um"], pol["height_std_um"])
    if png:
        plot_improvement(improvement, png, labels=[str(i) for i in range(n)],
                         title=summary_title(f"{task} {split}: baseline - PPO", stats))
        result["png"] = png
    return result
