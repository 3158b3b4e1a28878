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
    "coverage_threshold_mm", "height_scale_mm", "deposit_view", "observe_action", "action_history", "observe_bead",
    "bead_mask_overlap", "hide_views", "std_weight", "reward", "episode_limit", "effects", "score", "reference",
)
"""Keys a task spec (and an override of `make`) may set."""
NOT_ENV_KEYS = ("score", "reference")
"""Spec keys that describe how the benchmark scores a task, not how its env is built."""
OBSERVATION_KEYS = ("deposit_view", "height_scale_mm", "observe_action", "action_history", "observe_bead",
                    "bead_mask_overlap", "hide_views")
"""The overrides that change only what a policy observes: the ones a leaderboard submission may
set (every other key would change the task it is scored on). `reward` is not one: a reward form
changes the task a policy is trained on (`--env reward=immediate`), not what it observes."""

_SIM_FIELDS = tuple(f.name for f in dataclasses.fields(SimConfig))

_NUMBER, _INT, _BOOL, _STR, _TABLE = "a number", "an integer", "true or false", "a string", "a table"
_VIEWS = "a list of view names"  # checked by diwbench.envs.observation.check_hide_views
SPEC_TYPES = {
    "task": _STR, "description": _STR, "base": _STR, "sim": _TABLE, "material": _STR, "noise": _NUMBER,
    "dataset": _STR, "split": _STR, "dataset_kwargs": _TABLE, "flow_mm3_s": _NUMBER,
    "planned_speed_mm_s": _NUMBER, "travel_substeps": _INT, "final_settle_s": _NUMBER,
    "coverage_threshold_mm": _NUMBER, "height_scale_mm": _NUMBER, "deposit_view": _STR, "observe_action": _BOOL,
    "action_history": _INT, "observe_bead": _BOOL, "bead_mask_overlap": _BOOL, "hide_views": _VIEWS,
    "std_weight": _NUMBER, "reward": _STR, "episode_limit": _INT, "effects": _TABLE, "score": _STR,
    "reference": _TABLE,
}
"""What each spec key takes (a spec's value and an override of `make` alike)."""
_NULLABLE = ("flow_mm3_s", "effects")
"""Keys an override may set to None (null on the command line): their default is None."""
_SIM_TYPES = {f.name: {"int": _INT, "float": _NUMBER, "bool": _BOOL, "str": _STR}.get(str(f.type))
              for f in dataclasses.fields(SimConfig)}


def _type_error(value: Any, expected: str | None) -> str | None:
    """Why `value` is not of the kind `expected` (None if it is, or the kind is not checked)."""
    ok = {
        _NUMBER: isinstance(value, (int, float)) and not isinstance(value, bool),
        _INT: isinstance(value, int) and not isinstance(value, bool),
        _BOOL: isinstance(value, bool),
        _STR: isinstance(value, str),
        _TABLE: isinstance(value, dict),
    }.get(expected, True)
    return None if ok else f"must be {expected}, got {value!r} ({type(value).__name__})"


def check_spec_value(key: str, value: Any, *, nullable: bool = False) -> str | None:
    """Why `value` does not fit spec key `key` (or a SimConfig field), naming the key ("noise
    must be a number, got 'high' (str)"), or None if it fits."""
    if value is None and nullable and key in _NULLABLE:
        return None
    if SPEC_TYPES.get(key) == _VIEWS:
        from diwbench.envs.observation import check_hide_views  # the names, as the env checks them

        try:
            check_hide_views(value)
        except ValueError as exc:
            return str(exc)
        return None
    if key in SPEC_TYPES:
        problem = _type_error(value, SPEC_TYPES[key])
        if problem is None and key == "sim":
            for field, v in value.items():
                if field not in _SIM_TYPES or field == "material":
                    return f"sim: unknown field {field!r}; allowed: {[f for f in _SIM_FIELDS if f != 'material']}"
                inner = _type_error(v, _SIM_TYPES[field])
                if inner:
                    return f"sim.{field} {inner}"
        if problem is None and key == "reward":
            from diwbench.envs.reward import check_reward_form  # the env's own check

            try:
                check_reward_form(value)
            except ValueError as exc:
                return str(exc)
        if problem is None and key == "effects":
            from diwbench.envs.effects import check_effects  # names, numbers, ranges, as the env checks them

            try:
                check_effects(value)
            except ValueError as exc:
                return str(exc)
        return None if problem is None else f"{key} {problem}"
    if key in _SIM_TYPES:
        problem = _type_error(value, _SIM_TYPES[key])
        return None if problem is None else f"{key} {problem}"
    return None


def _spec_folder():
    """The folder of the shipped task specs (the package `diwbench.tasks`)."""
    return importlib.resources.files("diwbench.tasks")


def _spec_problem(spec: Any) -> str | None:
    if not isinstance(spec, dict):
        return f"expected a table of spec keys, got {spec!r}"
    bad = sorted(set(spec) - set(SPEC_KEYS))
    if bad:
        return f"unknown keys {bad}; allowed: {list(SPEC_KEYS)}"
    for key, value in spec.items():
        problem = check_spec_value(key, value)
        if problem:
            return problem
    return None


@functools.lru_cache(maxsize=1)
def _load() -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """(specs by id, errors by file of the files that could not be read at all). A spec with a
    problem is kept with its message under "_error", so that only that task fails, when used."""
    specs: dict[str, dict[str, Any]] = {}
    file_errors: dict[str, str] = {}
    for entry in sorted(_spec_folder().iterdir(), key=lambda p: p.name):
        if not entry.name.endswith(".toml"):
            continue
        where = f"tasks/{entry.name}"
        try:
            tables = tomllib.loads(entry.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError) as exc:
            file_errors[where] = f"{where}: not valid TOML: {exc}"
            continue
        for task_id, spec in tables.items():
            if task_id in specs:
                specs[task_id] = {"_file": entry.name,
                                  "_error": f"{where} [{task_id}]: task id {task_id!r} is defined twice "
                                            f"(also in tasks/{specs[task_id]['_file']})"}
                continue
            problem = _spec_problem(spec)
            if problem:
                specs[task_id] = {"_file": entry.name, "_error": f"{where} [{task_id}]: {problem}"}
            else:
                specs[task_id] = dict(spec, _file=entry.name)
    return specs, file_errors


def _raw_specs() -> dict[str, dict[str, Any]]:
    return _load()[0]


def spec_errors() -> dict[str, str]:
    """What is wrong with the task specs: {task id or spec file: message naming file, table and
    key}. Empty when every spec reads; a broken one fails only when its task is used."""
    specs, file_errors = _load()
    out = dict(file_errors)
    for task_id in specs:
        try:
            spec(task_id)
        except ValueError as exc:
            out[task_id] = str(exc)
    return out


def task_ids() -> list[str]:
    """Every registered task id, in file order (those of broken specs too: using one raises
    its error)."""
    return list(_raw_specs())


def _unknown(task_id: str) -> ValueError:
    close = difflib.get_close_matches(str(task_id), task_ids(), n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    unread = _load()[1]
    note = f"; note: {'; '.join(unread.values())}" if unread else ""
    return ValueError(f"unknown task id {task_id!r}{hint} (`diwbench tasks` lists them){note}")


def spec(task_id: str) -> dict[str, Any]:
    """The resolved spec of `task_id` (its `base` chain applied), as a plain dict. ValueError
    naming the file, table and key if the spec (or one it is based on) is broken."""
    raw = _raw_specs()
    if task_id not in raw:
        raise _unknown(task_id)
    chain, cur = [], task_id
    while cur is not None:
        if cur not in raw:
            raise ValueError(f"tasks/{raw[chain[-1]]['_file']} [{chain[-1]}]: base {cur!r} is not a task id")
        if cur in chain:
            raise ValueError(f"task {task_id!r}: its base chain loops ({' -> '.join(chain + [cur])})")
        if "_error" in raw[cur]:
            via = "" if cur == task_id else f"task {task_id!r} is based on {cur!r}, which is broken: "
            raise ValueError(via + raw[cur]["_error"])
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


def make(task_id: str, *, slices=None, **overrides):
    """Build the environment of a task, with keyword `overrides` of its spec.

    Overrides may be any spec key (`noise=0.5`, `split="held_out"`, `material="low"`, ...) or
    a `SimConfig` field (`pool_size=512`, `substeps=8`), which goes into the spec's `sim`.
    `slices`: a `diwbench.data.SliceBatch` to print instead of the spec's dataset and split
    (a benchmark suite's slices). Raises ValueError naming an unknown task id or override key.
    """
    s = spec(task_id)
    for key in NOT_ENV_KEYS:
        s.pop(key, None)
    sim_over = dict(s.pop("sim", {}))
    for k, v in overrides.items():
        if k == "sim":
            if not isinstance(v, dict):
                raise ValueError(f"override sim must be a dict of SimConfig fields, got {type(v).__name__}")
            sim_over.update(v)
        elif k in _SIM_FIELDS and k != "material":
            problem = check_spec_value(k, v)
            if problem:
                raise ValueError(f"make({task_id!r}): override {problem}")
            sim_over[k] = v
        elif k in SPEC_KEYS and k not in ("base", "task", *NOT_ENV_KEYS):
            problem = check_spec_value(k, v, nullable=True)
            if problem:
                raise ValueError(f"make({task_id!r}): override {problem}")
            s[k] = v
        else:
            raise ValueError(
                f"make({task_id!r}): unknown override {k!r}; allowed: spec keys "
                f"{[x for x in SPEC_KEYS if x not in ('base', 'task', 'description', *NOT_ENV_KEYS)]} or SimConfig fields"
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
    if slices is not None:
        for key in ("dataset", "split", "dataset_kwargs"):
            s.pop(key, None)
        s["slices"] = slices
    return classes[task](sim=sim, task_id=task_id, **s)


def sim_config(task_id: str) -> SimConfig:
    """The SimConfig of a task's spec (its `sim` table and material), without building the env."""
    s = spec(task_id)
    sim_over = dict(s.get("sim", {}))
    if "material" in s:
        sim_over["material"] = s["material"]
    try:
        return SimConfig(**sim_over)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"task {task_id!r}: bad sim settings {sim_over}: {exc}") from None


def register_with_brax() -> None:
    """Register every task id with Brax's registry as "diwbench/<id>", plus the classes as
    "diwbench/outline" and "diwbench/infill"."""
    from brax import envs

    from diwbench.envs.print_env import InfillEnv, OutlineEnv

    envs.register_environment("diwbench/outline", OutlineEnv)
    envs.register_environment("diwbench/infill", InfillEnv)
    for tid in task_ids():
        envs.register_environment(f"diwbench/{tid}", functools.partial(make, tid))
