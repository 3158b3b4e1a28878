"""Policies scored on several tasks, each against that task's path planner: the transfer table
of the materials study (every policy on every ink) and of the reward study (every reward form's
policy on one task).

    table = transfer_table(["runs/ink-low", "runs/ink-medium", "runs/ink-high"], MATERIAL_TASKS["outline"])
    print(markdown(table))

Rows are POLICY strings (`diwbench.control.spec`: checkpoints, bundles, built-in controllers),
columns tasks (each with its ink, its flow noise and its calibrated planner), optionally with
overrides of their own (`column_overrides`, e.g. one task printed with each ink). A cell pairs
the policy with the column's planner over the same prints, as `diwbench evaluate` does: every
slice of the split under each flow-noise draw (`rollout.draw_keys`), the planner and the
policies that share an env in one batch. It holds the benchmark's score on the average offset
(planner minus policy, mm, with its interval and t-tests, `stats.suite_score`), the mean under-
and over-deposition of both (mm), which tell a policy that lays too little on an ink from one
that lays too much, the whole-bed score in reward units (the privileged return: comparable
between policies trained with different reward forms) and, for infill, the height std.

A checkpoint brings the env overrides it was trained with; only those that change what it
observes (`registry.OBSERVATION_KEYS`) go into a column's env. The others (its `material`,
`reward`, ...) are the column's to set: the cell lists them under `dropped_overrides`.
"""

from __future__ import annotations

import math
import time
from typing import Any, Sequence

import numpy as np

MATERIAL_TASKS = {
    "outline": ("Outline-Noisy-Low-v1", "Outline-Noisy-v1", "Outline-Noisy-High-v1"),
    "infill": ("Infill-Noisy-Low-v1", "Infill-Noisy-v1", "Infill-Noisy-High-v1"),
    "outline-tiny": ("Outline-Tiny-Noisy-Low-v0", "Outline-Tiny-Noisy-v0", "Outline-Tiny-Noisy-High-v0"),
}
"""The three inks' tasks, thinnest first (low-viscosity ink, medium, high-viscosity paste): the
leaderboard's noisy tasks (flow noise 1.72) with each ink, tasks/*.toml; "outline-tiny": their
CPU-sized counterparts (for smoke runs; calibrate their planner first, tasks/outline.toml)."""
REFERENCE = "baseline"
"""The reference of every cell: the column task's calibrated path planner."""
_PER_PRINT = ("average_offset_mm", "under_mm", "over_mm", "height_std_um", "score", "steps", "done")


def policy_overrides(policy: str, env_overrides: dict[str, Any] | None = None) -> tuple[dict, dict]:
    """(kept, dropped) env overrides of one POLICY string: what it needs of the env (a named
    controller's observation options, a checkpoint's training overrides, or `env_overrides` in
    place of the checkpoint's), split into those that change only what it observes (kept) and
    the rest (dropped: a column sets its own task)."""
    from diwbench.control.spec import env_overrides_for
    from diwbench.registry import OBSERVATION_KEYS

    over = env_overrides_for([policy], env_overrides)
    kept = {k: v for k, v in over.items() if k in OBSERVATION_KEYS}
    dropped = {k: v for k, v in over.items() if k not in OBSERVATION_KEYS}
    return kept, dropped


def column_label(task: str, overrides: dict[str, Any] | None) -> str:
    """A column's name: the task id, then its overrides as KEY=VALUE."""
    return " ".join([task, *(f"{k}={v}" for k, v in sorted((overrides or {}).items()))])


def _means(res: dict[str, np.ndarray], g: int, per: int) -> dict[str, float]:
    """The mean of each per-print result over group g's `per` prints."""
    return {k: float(np.mean(np.asarray(res[k], np.float64)[g * per:(g + 1) * per])) for k in _PER_PRINT}


def transfer_table(policies: Sequence[str], tasks: Sequence[str], *, column_overrides: Sequence[dict] | None = None,
                   split: str = "held_out", max_slices: int | None = None, draws: Sequence[int] = (0,),
                   max_steps: int | None = None, env_overrides: dict[str, Any] | None = None, console=None,
                   progress: bool = True) -> dict[str, Any]:
    """Every policy of `policies` on every task of `tasks` against the task's planner (module
    doc). column_overrides: one dict per task of `diwbench.make` overrides of that column (e.g.
    {"material": "low"}); env_overrides: given to every column's env in place of the
    checkpoints' own (observation keys only are kept, as for those). max_steps: print at most
    this many steps (default the task's episode_limit; fewer for a quick look: unfinished
    prints are scored as they stand and `finished` says so).

    Returns {"columns": [...], "policies": [...], "cells": [[cell of policy i on column j]],
    "split", "draws", "n_slices", "device", "wall_s"}; a cell holds "average_offset"
    (`stats.suite_score` of the planner's and the policy's offsets; the cells of one column share
    the planner's prints, so the difference of two rows' "per_slice_improvement" is the paired
    per-slice difference of the two policies' offsets), "under_mm", "over_mm",
    "whole_bed_score" (reward units) and "steps" as {"reference", "policy"} means,
    "finished" (fraction of the policy's prints that ended their path), "height_std_um" for
    infill, and the overrides used and dropped."""
    import jax
    from rich.console import Console

    import diwbench
    from diwbench.control.spec import parse_policy
    from diwbench.data.splits import canonical_split
    from diwbench.evaluation.paired import grouped_policy
    from diwbench.evaluation.rollout import draw_keys, print_slices, progress_bar
    from diwbench.evaluation.stats import suite_score

    policies, tasks = [str(p) for p in policies], [str(t) for t in tasks]
    if not policies or len(set(policies)) != len(policies):
        raise ValueError(f"policies must be one or more distinct POLICY strings, got {policies}")
    if not tasks:
        raise ValueError("tasks: expected at least one task id")
    column_overrides = [dict(c or {}) for c in (column_overrides or [{}] * len(tasks))]
    if len(column_overrides) != len(tasks):
        raise ValueError(f"column_overrides: expected one dict per task ({len(tasks)}), got {len(column_overrides)}")
    labels = [column_label(t, c) for t, c in zip(tasks, column_overrides)]
    if len(set(labels)) != len(labels):
        raise ValueError(f"the columns must differ, got {labels}")
    draws = [int(d) for d in draws]
    if not draws or len(set(draws)) != len(draws) or min(draws) < 0:
        raise ValueError(f"draws must be distinct non-negative integers, got {draws}")
    if max_slices is not None and max_slices < 1:
        raise ValueError(f"max_slices must be >= 1, got {max_slices}")
    split = canonical_split(split)
    console = console or Console(stderr=True)
    over = {p: policy_overrides(p, env_overrides) for p in policies}
    groups: dict[str, list[str]] = {}  # policies that share an env (the same observation options)
    for p in policies:
        groups.setdefault(repr(sorted(over[p][0].items())), []).append(p)

    t0 = time.perf_counter()
    cells: dict[tuple[str, int], dict[str, Any]] = {}
    columns, infos = [], {}
    for j, (task, col) in enumerate(zip(tasks, column_overrides)):
        reference = None
        for members in groups.values():
            kept = over[members[0]][0]
            env = diwbench.make(task, **{**kept, **col, "split": split})
            ref_fn, ref_info = parse_policy(REFERENCE, env)
            parsed = [parse_policy(p, env) for p in members]
            infos.update({p: info for p, (_, info) in zip(members, parsed)})
            n = env.n_slices if max_slices is None else min(env.n_slices, int(max_slices))
            idx = np.arange(n)
            per, k = n * len(draws), 1 + len(members)
            console.print(f"[bold]transfer[/bold] {labels[j]}: {', '.join(members)} with the planner, {n} slices x "
                          f"{len(draws)} draws in one batch of {k * per}")
            limit = int(max_steps or env.episode_limit)
            with progress_bar(console, limit, k * per, enabled=progress) as on_chunk:
                res = print_slices(env, grouped_policy((ref_fn, *[fn for fn, _ in parsed]), per),
                                   np.tile(idx, k * len(draws)), jax.random.PRNGKey(0),
                                   keys=np.concatenate([draw_keys(idx, draws)] * k), max_steps=limit,
                                   on_chunk=on_chunk)

            def grid(name, g, res=res, per=per, n=n):  # (draws, slices) of group g (0: the planner)
                return np.asarray(res[name], np.float64)[g * per:(g + 1) * per].reshape(len(draws), n)

            ref = _means(res, 0, per)
            reference = reference or {"policy": ref_info, "n_slices": n, "mean": ref}
            for g, p in enumerate(members, start=1):
                pol = _means(res, g, per)
                cell: dict[str, Any] = {
                    "policy": p, "column": labels[j], "task": task, "column_overrides": col,
                    "env_overrides": kept, "dropped_overrides": over[p][1],
                    "average_offset": suite_score(grid("average_offset_mm", 0), grid("average_offset_mm", g)),
                    **{m: {"reference": ref[m], "policy": pol[m]} for m in ("under_mm", "over_mm", "steps")},
                    "whole_bed_score": {"reference": ref["score"], "policy": pol["score"]},
                    "finished": pol["done"],
                }
                if env.task == "infill":
                    cell["height_std_um"] = {k_: v for k_, v in suite_score(grid("height_std_um", 0),
                                                                             grid("height_std_um", g)).items()
                                             if k_ != "per_slice_improvement"}
                cells[(p, j)] = cell
        columns.append({"label": labels[j], "task": task, "overrides": col, "family": env.task,
                        "material": env.sim.config.material.name, "noise": env.noise_amplitude,
                        "reference": reference})
    return {
        "study": "transfer", "reference": REFERENCE, "split": split, "draws": draws,
        "n_slices": columns[0]["reference"]["n_slices"], "max_steps": max_steps,
        "columns": columns, "policies": [{"name": p, **infos[p]} for p in policies],
        "cells": [[cells[(p, j)] for j in range(len(tasks))] for p in policies],
        "device": jax.devices()[0].platform, "wall_s": time.perf_counter() - t0,
    }


def _cell_text(c: dict[str, Any]) -> str:
    a = c["average_offset"]
    p = a["t_test_slices"]["p_one_sided"]
    p_text = f", p {p:.2g}" if isinstance(p, float) and math.isfinite(p) else ""
    text = (f"{a['mean_policy']:.4f} ({a['score']:+.4f}{p_text}); "
            f"under {c['under_mm']['policy']:.4f} / over {c['over_mm']['policy']:.4f}")
    if "height_std_um" in c:
        text += f"; std {c['height_std_um']['mean_policy']:.1f} um"
    return text + ("" if c["finished"] >= 1.0 else f"; {c['finished']:.0%} finished")


def _policy_label(info: dict[str, Any]) -> str:
    trained = info.get("trained_on")
    return f"`{info['name']}`" + (f" (trained on {trained})" if trained else "")


def markdown(table: dict[str, Any]) -> str:
    """The table of `transfer_table` as markdown: a row per policy, a column per task, the
    planner's row first. A cell: the mean average offset (mm), in brackets the score (planner
    minus policy, mm; positive: closer to the target) and its one-sided p over slices, then the
    mean under- and over-deposition (mm)."""
    cols = table["columns"]
    lines = ["| policy | " + " | ".join(c["label"] for c in cols) + " |",
             "| --- | " + " | ".join("---" for _ in cols) + " |"]
    ref = []
    for c in cols:
        m = c["reference"]["mean"]
        text = f"{m['average_offset_mm']:.4f}; under {m['under_mm']:.4f} / over {m['over_mm']:.4f}"
        ref.append(text + (f"; std {m['height_std_um']:.1f} um" if c["family"] == "infill" else ""))
    lines.append("| path planner (each task's own) | " + " | ".join(ref) + " |")
    for info, row in zip(table["policies"], table["cells"]):
        lines.append(f"| {_policy_label(info)} | " + " | ".join(_cell_text(c) for c in row) + " |")
    lines += ["", f"Average offset O (mm), mean over {table['n_slices']} slices x {len(table['draws'])} flow-noise "
              f"draws of the {table['split']} split; in brackets the score against the column's planner (planner "
              "minus policy, mm; positive: closer to the target) and its one-sided p over slices; under / over: "
              "the mean under- and over-deposition (mm), O = under + over."]
    return "\n".join(lines) + "\n"
