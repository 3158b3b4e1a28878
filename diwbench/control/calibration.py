"""Calibration of the path-planner baseline: the constant nozzle speed at which the simulated
bead is as wide as the path planner assumed (the slices' bead width, 0.6 mm).

At the task's flow Q the bead width falls with speed. We print straight lines (4 mm, or what
the bed allows) at a few speeds in one vmapped batch with the task's own simulator, let them
settle for the task's `final_settle_s`, measure the width on cross-sections
(`diwbench.sim.measure.bead_widths`), fit log w = a + b log v, and solve w(v*) = planned width.

Records are stored per task id in a JSON file, with the settings they depend on (material,
flow, pool, bed, substeps); `speed_for` refuses a calibration whose settings do not match the
environment's. The benchmark's own calibrations ship with the package
(diwbench/control/calibration.json): frozen, versioned data that no command rewrites.
`diwbench calibrate` writes a user's records to the file it is given, by default
calibration.json in the user cache (`diwbench.user_files.user_cache_dir`). The tools read
the shipped records, and over them those of the file that $DIWBENCH_CALIBRATION names.
"""

from __future__ import annotations

import datetime
import json
import os
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from diwbench.jsonio import write_json
from diwbench.sim.measure import bead_widths
from diwbench.sim.printing import line_table, volume_flow_mm3_s

SHIPPED_PATH = Path(__file__).resolve().parent / "calibration.json"
"""The benchmark's calibrations (frozen: commands never write it)."""
DEFAULT_SPEEDS = (0.6, 1.0, 1.6)
ENV_VAR = "DIWBENCH_CALIBRATION"


def user_path() -> Path:
    """Where `diwbench calibrate` stores records by default: calibration.json in the user cache."""
    from diwbench.user_files import user_cache_dir

    return user_cache_dir() / "calibration.json"


def sources() -> list[Path]:
    """The calibration files the tools read, later ones overriding earlier ones by task id: the
    shipped file, then the file $DIWBENCH_CALIBRATION names (if set)."""
    extra = os.environ.get(ENV_VAR)
    return [SHIPPED_PATH] + ([Path(extra).expanduser()] if extra else [])


def signature(env) -> dict[str, Any]:
    """The settings a calibration depends on."""
    cfg = env.sim.config
    return {
        "material": cfg.material.name, "flow_mm3_s": round(float(env.flow_mm3_s), 6),
        "pool_size": cfg.pool_size, "bed_size_mm": cfg.bed_size_mm, "bed_cells": cfg.bed_cells,
        "substeps": cfg.substeps, "bead_width_mm": env.bead_width_mm,
        "settle_s": env.final_settle_s,
    }


def _line_tables(env, speeds, flows, length_mm):
    cfg = env.sim.config
    c = 0.5 * cfg.bed_size_mm
    a, b = (c - 0.5 * length_mm, c), (c + 0.5 * length_mm, c)
    settle = max(env.final_settle_s, 0.32)
    tables = [line_table(cfg, a, b, float(v), float(q), settle) for v, q in zip(speeds, flows)]
    n = max(t.n_moves for t in tables)
    tables = [t.padded(n) for t in tables]
    a = np.array([*a, cfg.print_height_mm], np.float32)
    b = np.array([*b, cfg.print_height_mm], np.float32)
    stacked = jax.tree_util.tree_map(lambda *x: jnp.asarray(np.stack(x)), *tables)
    return stacked, a, b


def measure_widths(env, speeds=DEFAULT_SPEEDS, flows=None, seed: int = 0,
                   on_progress: Callable[[str], None] | None = None) -> np.ndarray:
    """Mean settled bead width (mm) of a straight line printed at each of `speeds` (mm/s),
    with the flows `flows` (mm^3/s; default the env's flow for every line), in one batch."""
    speeds = [float(v) for v in speeds]
    flows = [env.flow_mm3_s] * len(speeds) if flows is None else [float(q) for q in flows]
    if len(flows) != len(speeds):
        raise ValueError(f"flows: expected {len(speeds)} values (one per speed), got {len(flows)}")
    cfg = env.sim.config
    length = min(4.0, cfg.bed_size_mm - 2.0)
    if length < 2.5:
        raise ValueError(f"bed_size_mm={cfg.bed_size_mm} is too small for a calibration line")
    tables, a, b = _line_tables(env, speeds, flows, length)
    sim = env.sim

    def run(key, table):
        st = sim._init(key, jnp.asarray(a))

        def body(s, mv):
            return sim.move(s, mv.target, mv.feed, mv.exit_speed, mv.flow, mv.min_duration), None

        st, _ = jax.lax.scan(body, st, table)
        return sim.deposit(st)

    keys = jax.random.split(jax.random.PRNGKey(seed), len(speeds))
    if on_progress:
        on_progress(f"printing {len(speeds)} lines (compiling the simulator first)")
    deposits = np.asarray(jax.jit(jax.vmap(run))(keys, tables))
    margin = min(1.0, 0.25 * length)
    return np.array([bead_widths(d, cfg.cell_mm, a[:2], b[:2], margin_mm=margin).mean() for d in deposits])


def fit_power_law(x, widths, planned_width: float, decreasing: bool = True) -> tuple[float, float, float]:
    """Fit log w = a + b log x and solve for w(x*) = planned_width. Returns (x*, a, b).
    The width must fall with x (speed) if `decreasing`, else rise (flow)."""
    lx = np.log(np.asarray(x, float))
    w = np.log(np.maximum(np.asarray(widths, float), 1e-6))
    b, a = np.polyfit(lx, w, 1)
    if (b >= 0) if decreasing else (b <= 0):
        raise ValueError(f"bead widths {list(widths)} do not {'fall' if decreasing else 'rise'} with {list(x)}; cannot calibrate")
    return float(np.exp((np.log(planned_width) - a) / b)), float(a), float(b)


def flow_for_planned_speed(env, factors=(0.4, 0.6, 0.9), seed: int = 0, on_progress=None) -> dict[str, Any]:
    """The flow (mm^3/s) at which the bead printed at the env's planned speed is as wide as
    planned (for task authors: the task specs' `flow_mm3_s`). Lines at `factors` x the
    volume-based flow."""
    v = env.planned_speed_mm_s
    q0 = volume_flow_mm3_s(v, env.bead_width_mm, env.sim.config.print_height_mm)
    flows = [q0 * f for f in factors]
    widths = measure_widths(env, [v] * len(flows), flows, seed, on_progress)
    q, a, b = fit_power_law(flows, widths, env.bead_width_mm, decreasing=False)
    return {"flow_mm3_s": q, "planned_speed_mm_s": v, "flows_mm3_s": flows, "widths_mm": [float(w) for w in widths],
            "material": env.sim.config.material.name}


def calibrate(env, speeds=DEFAULT_SPEEDS, seed: int = 0, on_progress=None) -> dict[str, Any]:
    """Calibrate the baseline speed for `env`; returns the record stored by `save`."""
    from diwbench.envs.print_env import MAX_SPEED_MM_S, MIN_SPEED_MM_S

    widths = measure_widths(env, speeds, None, seed, on_progress)
    v, a, b = fit_power_law(speeds, widths, env.bead_width_mm)
    clipped = float(np.clip(v, MIN_SPEED_MM_S, MAX_SPEED_MM_S))
    return {
        "task_id": env.task_id, "speed_mm_s": clipped, "fitted_speed_mm_s": v,
        "speeds_mm_s": [float(s) for s in speeds], "widths_mm": [float(w) for w in widths],
        "fit": {"log_w_intercept": a, "log_w_slope": b},
        "planned_width_mm": env.bead_width_mm, "signature": signature(env),
        "device": f"{jax.devices()[0].platform}", "date": datetime.date.today().isoformat(),
    }


def load(path: str | os.PathLike | None = None) -> dict[str, Any]:
    """The stored calibrations {task_id: record} of the file `path` ({} if it does not exist),
    or, for None, of every file in `sources()` merged (a later file's record wins)."""
    if path is None:
        data: dict[str, Any] = {}
        for p in sources():
            if p != SHIPPED_PATH and not p.exists():
                raise ValueError(f"${ENV_VAR}={p}: no such calibration file")
            data.update(load(p))
        return data
    p = Path(path)
    if not p.exists():
        return {}
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not valid JSON ({exc})") from None
    if not isinstance(data, dict) or not all(isinstance(r, dict) for r in data.values()):
        raise ValueError(f"{p}: expected a JSON object of task id -> calibration record")
    return data


def save(record: dict[str, Any], path: str | os.PathLike | None = None) -> Path:
    """Add or replace `record` (by its task id) in the calibration file `path` (default
    `user_path()`); returns the path. ValueError if `path` is the shipped file."""
    from diwbench.user_files import writable_output

    p = writable_output(path if path is not None else user_path(), "baseline calibration")
    data = load(p)
    data[record["task_id"]] = record
    write_json(str(p), dict(sorted(data.items())))
    return p


def speed_for(env, path: str | os.PathLike | None = None) -> float:
    """The calibrated baseline speed (mm/s) of `env`'s task; ValueError if there is none or
    it was made for other settings."""
    data = load(path)
    rec = data.get(env.task_id)
    where = path or " + ".join(str(p) for p in sources())
    if rec is None:
        for other in data.values():  # a task differing only in noise / dataset / split shares it
            if other.get("signature") == signature(env):
                rec = other
                break
    if rec is None:
        raise ValueError(
            f"no baseline calibration for task {env.task_id!r} in {where}; run "
            f"`diwbench calibrate --task {env.task_id}` and point ${ENV_VAR} at the file it writes"
        )
    if rec.get("signature") != signature(env):
        raise ValueError(
            f"the calibration of {env.task_id!r} in {where} was made for {rec.get('signature')}, "
            f"not for this environment's {signature(env)}; rerun `diwbench calibrate --task {env.task_id}` and "
            f"point ${ENV_VAR} at the file it writes"
        )
    return float(rec["speed_mm_s"])
