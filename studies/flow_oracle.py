"""The privileged flow oracle (`diwbench.control.flow_oracle`: the speed set from the flow-noise
factor of the coming step, which no observation shows) against the path planner, as a study of
how much speed feedback on flow noise can gain on a task.

    python -m studies.flow_oracle --task Outline-Noisy-v0 --speed 1.27 --json out.json --png out.png
    python -m studies.flow_oracle --task Outline-Noisy-v0 --speeds 1.1,1.2,1.27,1.35,1.45 --png sweep.png

prints every slice of the split with the calibrated path planner and with the oracle, under the
same flow-noise draws (the episode key of slice i is fold_in(PRNGKey(seed), i) in both
batches, as in `brax_ppo eval`), and reports the paired improvement (planner minus oracle).
With `--speeds` it prints the oracle at each speed against one print of the planner and
reports, per slice, the speed that gains most: how many slices a controller that cancels the
flow and also sets its speed by the slice could win, at best.

With `--delay-steps K` the oracle sets this step's speed from the factor of the step K steps
back instead (1 for the step before the first K; K = 0, the default, is the coming step):

    v_t = speed_mm_s * factor_{t-K}

a controller that reads the flow perfectly, but only from beads already laid (the view masks
the bed under the nozzle, about one step each way). How much its count falls with K shows how
much of the gain a causal controller can have at all.

    python -m studies.flow_oracle --task Outline-Noisy-v0 --speed 1.35 --delay-steps 2

The oracle itself is `diwbench.control.flow_oracle.FlowOracleEnv`; this is the study around it.
Run it from the repository's root (`studies/` is not installed with the package).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import jax
import numpy as np

from diwbench.control.flow_oracle import FlowOracleEnv, checked_delay, checked_speed
from diwbench.data.splits import canonical_split
from studies.common import noisy_split, study_header


def _print(env, policy_fn, idx, seed: int, console, progress: bool, label: str) -> dict[str, np.ndarray]:
    """Every slice of `idx` printed by `env` (the env itself or a FlowOracleEnv) with policy_fn,
    the episode key of slice i fold_in(PRNGKey(seed), i); per-slice metrics (n,)."""
    from diwbench.evaluation.rollout import print_slices, progress_bar

    console.print(label)
    with progress_bar(console, int(env.episode_limit), len(idx), enabled=progress) as on_chunk:
        res = print_slices(env, policy_fn, idx, jax.random.PRNGKey(seed), on_chunk=on_chunk)
    return {k: np.asarray(res[k]) for k in ("average_offset_mm", "under_mm", "over_mm", "steps", "done",
                                            "speed_mm_s", "flow_factor")}


def compare_with_planner(task: str, speed_mm_s: float, split: str = "held_out", max_slices: int | None = None,
                         seed: int = 0, png: str | None = None, console=None, progress: bool = True,
                         env_overrides: dict[str, Any] | None = None, delay_steps: int = 0) -> dict[str, Any]:
    """The planner and the flow oracle (reading the factor `delay_steps` back) on `split` of
    `task`, paired by slice (module doc)."""
    from rich.console import Console

    from diwbench.evaluation.flow_tracking import flow_tracking_summary
    from diwbench.evaluation.plots import plot_improvement
    from diwbench.evaluation.stats import paired_slices, summary_title

    delay_steps = checked_delay(delay_steps)
    env, idx, planner = noisy_split(task, split, max_slices, env_overrides)
    oracle = FlowOracleEnv(env, speed_mm_s, delay_steps)
    console = console or Console(stderr=True)
    out: dict[str, Any] = {}
    for name, e in (("planner", env), ("oracle", oracle)):  # the oracle ignores the planner's actions
        out[name] = _print(e, planner, idx, seed, console, progress,
                           f"[bold]flow oracle[/bold] {task} {canonical_split(split)}: {name}, {len(idx)} slices")
    stats, improvement, table = paired_slices(out["planner"], out["oracle"], names=("planner", "oracle"))
    result: dict[str, Any] = {
        **study_header(task, env, canonical_split(split), seed, len(idx), env_overrides),
        "oracle_speed_mm_s": speed_mm_s, "oracle_delay_steps": delay_steps, "average_offset": stats,
        "flow_tracking": {name: flow_tracking_summary(out[name]) for name in ("planner", "oracle")}, "slices": table,
    }
    if png:
        plot_improvement(improvement, png, labels=[str(i) for i in idx],
                         title=summary_title(f"{task} {canonical_split(split)}: planner - flow oracle {speed_mm_s:g} mm/s"
                                           + (f", {delay_steps} steps late" if delay_steps else ""), stats))
        result["png"] = png
    return result


def sweep_speeds(task: str, speeds_mm_s: list[float], split: str = "held_out", max_slices: int | None = None,
                 seed: int = 0, png: str | None = None, console=None, progress: bool = True,
                 env_overrides: dict[str, Any] | None = None, delay_steps: int = 0) -> dict[str, Any]:
    """The planner once and the flow oracle (reading the factor `delay_steps` back) at each speed
    of `speeds_mm_s` (mm/s at flow factor 1), each paired with the planner by slice under the
    same draws.

    Per speed: the paired statistics and the slices it improves. Per slice: the speed that
    improves it most and by how much, and over all slices how many some speed improves. That
    count is a ceiling for a controller that cancels the flow and also sets its speed by the
    slice (its geometry); an optimistic one, since the speed is picked on the same draws that
    score it. `improvement_mm` in the result is (n_speeds, n_slices)."""
    from rich.console import Console

    from diwbench.evaluation.stats import paired_improvement

    speeds = [checked_speed(v) for v in speeds_mm_s]  # every speed checked before any printing
    if not speeds or len(set(speeds)) != len(speeds):
        raise ValueError(f"speeds must be one or more different speeds (mm/s), got {speeds_mm_s}")
    delay_steps = checked_delay(delay_steps)
    env, idx, planner = noisy_split(task, split, max_slices, env_overrides)
    console = console or Console(stderr=True)
    label = f"[bold]flow oracle[/bold] {task} {canonical_split(split)}"
    base = _print(env, planner, idx, seed, console, progress, f"{label}: planner, {len(idx)} slices")
    offsets = np.stack([_print(FlowOracleEnv(env, v, delay_steps), planner, idx, seed, console, progress,
                               f"{label}: oracle at {v:g} mm/s, {len(idx)} slices")["average_offset_mm"]
                        for v in speeds])
    improvement = base["average_offset_mm"][None, :] - offsets  # (n_speeds, n_slices)
    per_speed = [{"speed_mm_s": v, "average_offset": paired_improvement(base["average_offset_mm"], o),
                  "n_improved": int(np.sum(d > 0)), "slices_lost": [int(i) for i in idx[d <= 0]]}
                 for v, o, d in zip(speeds, offsets, improvement)]
    best = np.argmax(improvement, axis=0)
    best_gain = improvement[best, np.arange(len(idx))]
    result: dict[str, Any] = {
        **study_header(task, env, canonical_split(split), seed, len(idx), env_overrides),
        "speeds_mm_s": speeds, "oracle_delay_steps": delay_steps, "per_speed": per_speed,
        "best_per_slice": {"n_improved": int(np.sum(best_gain > 0)), "n": len(idx),
                           "mean_improvement_mm": float(best_gain.mean()),
                           "slices_lost": [int(i) for i in idx[best_gain <= 0]],
                           "note": "each slice at the speed that improves it most, picked on the draws that "
                                   "score it: an optimistic ceiling"},
        "slices": {"slice_index": idx.tolist(), "planner_average_offset_mm": base["average_offset_mm"].tolist(),
                   "planner_under_mm": base["under_mm"].tolist(), "planner_over_mm": base["over_mm"].tolist(),
                   "oracle_average_offset_mm": offsets.tolist(), "improvement_mm": improvement.tolist(),
                   "best_speed_mm_s": [speeds[int(k)] for k in best], "best_improvement_mm": best_gain.tolist()},
    }
    top = max(per_speed, key=lambda r: (r["n_improved"], r["average_offset"]["mean_improvement"]))
    result["best_single_speed_mm_s"] = top["speed_mm_s"]
    if png:
        plot_sweep(result, png)
        result["png"] = png
    return result


def plot_sweep(result: dict[str, Any], path: str) -> None:
    """Heat map of a `sweep_speeds` result: improvement per speed (rows) and slice. PNG."""
    from diwbench.evaluation.plots import plot_improvement_by_seed
    from diwbench.evaluation.stats import summary_title

    n = result["n_slices"]
    top = next(r for r in result["per_speed"] if r["speed_mm_s"] == result["best_single_speed_mm_s"])
    plot_improvement_by_seed(result["slices"]["improvement_mm"], result["speeds_mm_s"], path, row_name="v (mm/s)",
                             title=summary_title(
        f"{result['task']} {result['split']}, seed {result['seed']}: planner - flow oracle at each speed"
        + (f" ({result['oracle_delay_steps']} steps late)" if result.get("oracle_delay_steps") else "") + "; best "
        f"single speed {top['speed_mm_s']:g} mm/s ({top['n_improved']}/{n}), best per slice "
        f"{result['best_per_slice']['n_improved']}/{n}", top["average_offset"]))


def _speeds(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected speeds in mm/s separated by commas, e.g. 1.1,1.27,1.45; "
                                         f"got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    from diwbench.cli.arguments import add_paired_arguments, env_override

    p = argparse.ArgumentParser(prog="python -m studies.flow_oracle", description=__doc__.splitlines()[0])
    p.add_argument("--task", required=True, help="a task id with flow noise, e.g. Outline-Noisy-v0")
    speed = p.add_mutually_exclusive_group(required=True)
    speed.add_argument("--speed", type=float, metavar="MM_S", help="speed at flow factor 1 (mm/s)")
    speed.add_argument("--speeds", type=_speeds, metavar="V1,V2,...",
                       help="the oracle at each of these speeds (mm/s), the planner printed once; per slice the "
                            "best of them (heat map with --png)")
    p.add_argument("--delay-steps", type=int, default=0, metavar="K",
                   help="set each step's speed from the flow factor K control steps back (default 0: the coming "
                        "step's); a perfect reader of beads already laid")
    add_paired_arguments(p, seeds=False)
    p.add_argument("--env", type=env_override, action="append", default=[], metavar="KEY=VALUE",
                   help="an override for diwbench.make (JSON value), repeatable")
    return p


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console

    from diwbench.evaluation.stats import summary_line
    from diwbench.jsonio import emit_json

    args = build_parser().parse_args(argv)
    console = Console(stderr=True)
    try:
        if args.speeds is not None:
            out = sweep_speeds(args.task, args.speeds, args.split, args.slices, args.seed, args.png,
                               console=console, progress=not args.no_progress, env_overrides=dict(args.env),
                               delay_steps=args.delay_steps)
        else:
            out = compare_with_planner(args.task, args.speed, args.split, args.slices, args.seed, args.png,
                                       console=console, progress=not args.no_progress, env_overrides=dict(args.env),
                                       delay_steps=args.delay_steps)
    except (ValueError, KeyError) as err:
        console.print(f"[red]studies.flow_oracle: {err}[/red]")
        return 2
    if args.speeds is not None:
        for r in out["per_speed"]:
            console.print(f"flow oracle {r['speed_mm_s']:g} mm/s vs planner: " + summary_line(r["average_offset"]))
        b = out["best_per_slice"]
        console.print(f"best speed per slice: {b['n_improved']}/{b['n']} slices improved, mean "
                      f"{b['mean_improvement_mm']:+.4f} mm (an optimistic ceiling: picked on the same draws)")
    else:
        console.print(f"flow oracle {args.speed:g} mm/s vs planner: " + summary_line(out["average_offset"]))
    emit_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
