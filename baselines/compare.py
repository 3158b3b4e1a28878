"""Compare two controllers on a task's slices, paired (the same flow-noise draw per slice).

    python -m baselines.compare --task Outline-Noisy-v0 --split train --policy width-feedback:0.5
    python -m baselines.compare --task Outline-Noisy-v0 --split heldout --reference constant:1.27,0 \\
        --policy runs/ppo --json out.json --png out.png
    python -m baselines.compare --task Outline-Noisy-v0 --split heldout --policy runs/ppo --seeds 0,1,2,3,4

Both controllers print every slice in one batch of 2n envs (`paired_policy`), so each slice's
two prints share their reset key and flow noise; the result is the per-slice improvement of
the average offset (reference minus policy, mm) and the paired t-test, as in
`python -m baselines.brax_ppo eval`, for any two POLICY strings (baselines.controllers).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Sequence

import numpy as np

from baselines.brax_ppo import _env_override, _ints
from baselines.controllers import POLICY_HELP, env_overrides_for, parse_policy
from baselines.evaluation_stats import add_paired_arguments


def _setup(task: str, policy: str, reference: str, split: str, max_slices: int | None, env,
           env_overrides: dict[str, Any] | None, console):
    """(env, reference_fn, policy_fn, console, head) for `compare` and `compare_seeds`: the env
    the two controllers need (see `compare`), their policy_fns, a console (stderr if None) and
    `head`, the JSON fields that both results start with."""
    import jax
    from rich.console import Console

    from baselines.brax_ppo import SPLITS, make_env

    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    if max_slices is not None and max_slices < 1:  # before building the env
        raise ValueError(f"max_slices must be >= 1, got {max_slices}")
    env_overrides = env_overrides_for([reference, policy], env_overrides)
    env = env if env is not None else make_env(task, split=SPLITS[split], **env_overrides)
    ref_fn, ref_info = parse_policy(reference, env)
    pol_fn, pol_info = parse_policy(policy, env)
    head = {"task": task, "split": SPLITS[split], "env_overrides": dict(env_overrides or {}),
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
    from baselines.brax_ppo import print_paired
    from baselines.evaluation_stats import paired_improvement, paired_slices, plot_improvement, summary_title

    env, ref_fn, pol_fn, console, head = _setup(task, policy, reference, split, max_slices, env, env_overrides, console)
    ref, pol, wall = print_paired(env, ref_fn, pol_fn, max_slices, seed, console, progress,
                                  f"[bold]compare[/bold] {task} {head['split']}: {reference}, {policy}")
    stats, improvement, table = paired_slices(
        ref, pol, metrics=("average_offset_mm", "under_mm", "over_mm", "height_std_um", "steps", "mean_speed_mm_s"))
    n = len(improvement)
    from diwbench.evaluate import flow_tracking_summary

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
    (docs/results.md, session 12), so a claim about the count wants several. Returns per seed
    the paired statistics and the per-slice table (offsets and improvement, mm), the count per
    seed, and `pooled`: the paired test over every (slice, seed) pair."""
    from baselines.brax_ppo import print_paired
    from baselines.evaluation_stats import paired_improvement, paired_slices, plot_improvement_by_seed, summary_title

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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m baselines.compare", description=__doc__.splitlines()[0])
    p.add_argument("--task", required=True, help="task id (`diwbench tasks` lists them)")
    p.add_argument("--policy", required=True, help=POLICY_HELP)
    p.add_argument("--reference", default="baseline", help=f"the controller compared against (default baseline): {POLICY_HELP}")
    add_paired_arguments(p)
    p.add_argument("--seeds", type=_ints, default=None, metavar="S,S,...",
                   help="compare over these flow-noise seeds (replaces --seed): the count per seed and a pooled test")
    p.add_argument("--env", type=_env_override, action="append", default=None, metavar="KEY=VALUE",
                   help="an override for diwbench.make (JSON value), repeatable (default: a checkpoint's own)")
    return p


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console

    from baselines.evaluation_stats import emit_json, summary_line

    args = build_parser().parse_args(argv)
    console = Console(stderr=True)
    overrides = None if args.env is None else dict(args.env)
    try:
        if args.seeds is not None:
            out = compare_seeds(args.task, args.policy, args.reference, args.split, args.slices, args.seeds, args.png,
                                console=console, progress=not args.no_progress, env_overrides=overrides)
        else:
            out = compare(args.task, args.policy, args.reference, args.split, args.slices, args.seed, args.png,
                          console=console, progress=not args.no_progress, env_overrides=overrides)
    except (ValueError, KeyError) as err:
        console.print(f"[red]baselines.compare: {err}[/red]")
        return 2
    if args.seeds is not None:
        for r in out["per_seed"]:
            console.print(f"seed {r['seed']}: " + summary_line(r["average_offset"]))
        console.print(f"{args.policy} vs {args.reference}, {len(args.seeds)} seeds pooled: "
                      + summary_line(out["pooled"]) + f"; slices improved per seed {out['slices_improved']}")
    else:
        console.print(f"{args.policy} vs {args.reference}: " + summary_line(out["average_offset"]))
    emit_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
