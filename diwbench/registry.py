"""The task registry: named task specs (tasks/*.toml) and `make(task_id, **overrides)`.

A spec is a TOML table named by its id (e.g. `[Outline-Noisy-v0]`) whose keys are the
keyword arguments of `diwbench.envs.PrintEnv` plus:
  task: "outline" or "infill" (which environment class);
  base: another id whose keys this one starts from;
  sim: a table of `SimConfig` fields (pool_size, bed_size_mm, substeps, ...);
  description: one line for `diwbench tasks`.
Every id is also registered with Brax as "diwbench/<id>", so
`brax.envs.get_environment("diwbench/Outline-Noisy-v0")` works as well.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import importlib.resources
import json
import tomllib
from typing import Any

from diwbench.sim.config import SimConfig

SPEC_KEYS = (
    "task", "description", "base", "sim", "material", "noise", "dataset", "split", "dataset_kwargs",
    "flow_mm3_s", "planned_speed_mm_s", "travel_substeps", "final_settle_s",
    "coverage_threshold_mm", "height_scale_mm", "deposit_view", "observe_action", "action_history", "observe_bead", "bead_mask_overlap", "std_weight",
    "episode_limit", "effects",
)
"""Keys a task spec (and an override of `make`) may set."""

_SIM_FIELDS = tuple(f.name for f in dataclasses.fields(SimConfig))


@functools.lru_cache(maxsize=1)
def _raw_specs() -> dict[str, dict[str, Any]]:
    specs: dict[str, dict[str, Any]] = {}
    folder = importlib.resources.files("diwbench.tasks")
    for entry in sorted(folder.iterdir(), key=lambda p: p.name):
        if not entry.name.endswith(".toml"):
            continue
        try:
            tables = tomllib.loads(entry.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"tasks/{entry.name}: not valid TOML: {exc}") from None
        for task_id, spec in tables.items():
            if task_id in specs:
                raise ValueError(f"tasks/{entry.name}: task id {task_id!r} is defined twice")
            bad = sorted(set(spec) - set(SPEC_KEYS))
            if bad:
                raise ValueError(f"tasks/{entry.name} [{task_id}]: unknown keys {bad}; allowed: {list(SPEC_KEYS)}")
            specs[task_id] = dict(spec, _file=entry.name)
    return specs


def task_ids() -> list[str]:
    """Every registered task id, in file order."""
    return list(_raw_specs())


def _unknown(task_id: str) -> ValueError:
    close = difflib.get_close_matches(str(task_id), task_ids(), n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    return ValueError(f"unknown task id {task_id!r}{hint} (`diwbench tasks` lists them)")


def spec(task_id: str) -> dict[str, Any]:
    """The resolved spec of `task_id` (its `base` chain applied), as a plain dict."""
    raw = _raw_specs()
    if task_id not in raw:
        raise _unknown(task_id)
    chain, cur = [], task_id
    while cur is not None:
        if cur not in raw:
            raise ValueError(f"tasks/{raw[chain[-1]]['_file']} [{chain[-1]}]: base {cur!r} is not a task id")
        if cur in chain:
            raise ValueError(f"task {task_id!r}: its base chain loops ({' -> '.join(chain + [cur])})")
        chain.append(cur)
        cur = raw[cur].get("base")
    out: dict[str, Any] = {}
    for tid in reversed(chain):
        for k, v in raw[tid].items():
            if k == "sim":
                out["sim"] = {**out.get("sim", {}), **v}
            elif k not in ("base", "_file"):
                out[k] = v
    out["id"] = task_id
    return out


def parse_override(text: str) -> tuple[str, Any]:
    """A command-line override "KEY=VALUE" as (key, value): the value read as JSON (numbers,
    true/false, lists), else kept as a string (`material=low`)."""
    if "=" not in text:
        raise ValueError(f"expected KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def make(task_id: str, **overrides):
    """Build the environment of a task, with keyword `overrides` of its spec.

    Overrides may be any spec key (`noise=0.5`, `split="held_out"`, `material="low"`, ...) or
    a `SimConfig` field (`pool_size=512`, `substeps=8`), which goes into the spec's `sim`.
    Raises ValueError naming an unknown task id or override key.
    """
    s = spec(task_id)
    sim_over = dict(s.pop("sim", {}))
    for k, v in overrides.items():
        if k == "sim":
            if not isinstance(v, dict):
                raise ValueError(f"override sim must be a dict of SimConfig fields, got {type(v).__name__}")
            sim_over.update(v)
        elif k in _SIM_FIELDS and k != "material":
            sim_over[k] = v
        elif k in SPEC_KEYS and k not in ("base", "task"):
            s[k] = v
        else:
            raise ValueError(
                f"make({task_id!r}): unknown override {k!r}; allowed: spec keys "
                f"{[x for x in SPEC_KEYS if x not in ('base', 'task', 'description')]} or SimConfig fields"
            )
    bad = sorted(set(sim_over) - set(_SIM_FIELDS))
    if bad:
        raise ValueError(f"task {task_id!r}: unknown sim fields {bad}; allowed: {list(_SIM_FIELDS)}")
    from diwbench.envs.print_env import InfillEnv, OutlineEnv

    classes = {"outline": OutlineEnv, "infill": InfillEnv}
    task = s.pop("task", None)
    if task not in classes:
        raise ValueError(f"task {task_id!r}: 'task' must be one of {sorted(classes)}, got {task!r}")
    s.pop("description", None)
    s.pop("id")
    if "split" in s:
        from diwbench.data.splits import canonical_split

        s["split"] = canonical_split(s["split"])
    try:
        sim = SimConfig(**sim_over)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"task {task_id!r}: bad sim settings {sim_over}: {exc}") from None
    return classes[task](sim=sim, task_id=task_id, **s)


def register_with_brax() -> None:
    """Register every task id with Brax's registry as "diwbench/<id>", plus the classes as
    "diwbench/outline" and "diwbench/infill"."""
    from brax import envs

    from diwbench.envs.print_env import InfillEnv, OutlineEnv

    envs.register_environment("diwbench/outline", OutlineEnv)
    envs.register_environment("diwbench/infill", InfillEnv)
    for tid in task_ids():
        envs.register_environment(f"diwbench/{tid}", functools.partial(make, tid))
