"""Print a log's commands again in the simulator and say where the two prints differ.

    log = read_print_log("logs/outline-3.mcap")
    rep = replay_log(log)                    # the log's task, slice, env overrides and seed
    rep["first_divergence_step"]             # None: the simulation reproduces the recording

The recorded actions are played open loop, step by step, on the log's task and slice (from its
metadata). With `noise="seed"` the flow noise is the draw of the recorded seed (a simulated log
then replays exactly); with `noise="off"` the flow is nominal (what a printer log is compared
with when its flow is unknown). Per step it compares the nozzle position (mm), the in-situ
view's deposit channel (mean absolute difference over the view, in the channel's [0, 1] units)
and, where the log knows it, the flow factor.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from diwbench.recording.reader import PrintLog, PrintLogError
from diwbench.recording.simulated import rollout

NOISE_MODES = ("seed", "off")
NOZZLE_TOL_MM = 1e-3
"""Nozzle positions further apart than this (mm) count as a divergence."""
VIEW_TOL = 2.0 / 255.0
"""A deposit channel differing by more than this on average (two grey levels) counts as a divergence."""


def env_for_log(log: PrintLog, noise: str):
    """(env, slice index) of the task, overrides and slice a log's metadata records, the flow
    noise off for noise "off"; PrintLogError naming what is missing or does not fit."""
    import diwbench

    meta = log.metadata
    missing = [k for k in ("task", "slice") if k not in meta]
    if missing:
        raise PrintLogError(f"{log.path}: replay needs the metadata {missing} (the task and slice the print followed)")
    overrides = dict(meta.get("env_overrides") or {})
    if not isinstance(overrides, dict):
        raise PrintLogError(f"{log.path}: metadata env_overrides must be a JSON object, got {overrides!r}")
    if noise == "off":
        overrides["noise"] = 0.0
    try:
        env = diwbench.make(str(meta["task"]), **overrides)
    except ValueError as err:
        raise PrintLogError(f"{log.path}: cannot build the log's environment: {err}") from None
    if "split" in meta and env.split != meta["split"]:
        raise PrintLogError(f"{log.path}: the log's split is {meta['split']!r} but its task and overrides give "
                            f"{env.split!r}")
    index = meta["slice"]
    if not isinstance(index, int) or not 0 <= index < env.n_slices:
        raise PrintLogError(f"{log.path}: metadata slice must be an index in [0, {env.n_slices}), got {index!r}")
    return env, index


def replay_log(log: PrintLog, *, noise: str = "seed", env=None) -> dict[str, Any]:
    """Replay `log` (see the module docstring). Returns per-step arrays (T,): "nozzle_err_mm",
    "view_diff" (deposit channel), "flow_diff" (NaN where the log has no flow factor), the
    replay's "nozzle_mm" (T, 3) and "views" (T, 84, 84, 3) uint8; "first_divergence_step" and
    "worst_step" (the step of the largest view difference; None when nothing diverges / no view differs); the replay's final "metrics" and the log's
    ("log_metrics", from its summary). `env`: the environment to replay in (default: the
    log's task with its recorded overrides)."""
    if noise not in NOISE_MODES:
        raise ValueError(f"replay_log: noise must be one of {list(NOISE_MODES)}, got {noise!r}")
    if log.steps == 0:
        raise PrintLogError(f"{log.path}: the log has no steps to replay")
    if env is None:
        env, index = env_for_log(log, noise)
    else:
        index = int(log.metadata.get("slice", 0))
    seed = log.metadata.get("seed", 0) if noise == "seed" else 0
    if not isinstance(seed, int):
        raise PrintLogError(f"{log.path}: metadata seed must be an integer, got {seed!r}")
    from diwbench.evaluation.rollout import episode_keys

    key = episode_keys(jax.random.PRNGKey(seed), [index])[0]
    fields, metrics = rollout(env, key, index, log.action)
    nozzle_err = np.linalg.norm(fields["nozzle_mm"] - log.nozzle_mm, axis=-1)
    if log.views is not None:
        if log.views.shape[1:] != fields["view"].shape[1:]:
            raise PrintLogError(f"{log.path}: views are {log.views.shape[1:]}, the replay's {fields['view'].shape[1:]}")
        view_diff = np.abs(log.views[..., 0].astype(np.float64) - fields["view"][..., 0]).mean(axis=(1, 2)) / 255.0
    else:
        view_diff = np.full(log.steps, np.nan)
    flow_diff = np.asarray(fields["flow_factor"], np.float64) - log.flow_factor
    diverged = (nozzle_err > NOZZLE_TOL_MM) | (np.nan_to_num(view_diff) > VIEW_TOL)
    first = int(np.argmax(diverged)) if diverged.any() else None
    worst = int(np.nanargmax(view_diff)) if np.nan_to_num(view_diff).max() > 0 else None
    log_metrics = {k: log.summary.get(k) for k in ("average_offset_mm", "under_mm", "over_mm", "height_std_um")
                   if log.summary.get(k) is not None} if log.summary else {}
    return {
        "noise": noise, "seed": seed, "slice": index, "steps": log.steps,
        "nozzle_err_mm": nozzle_err, "view_diff": view_diff, "flow_diff": flow_diff,
        "nozzle_mm": fields["nozzle_mm"], "views": fields["view"], "time_s": fields["time_s"],
        "first_divergence_step": first, "worst_step": worst,
        "metrics": {k: float(v) for k, v in metrics.items() if k != "height_std_um" or env.task == "infill"},
        "log_metrics": log_metrics,
    }


def replay_summary(rep: dict[str, Any]) -> dict[str, Any]:
    """`replay_log`'s result without its per-step arrays, with their maxima, JSON-ready."""
    def peak(a):
        a = np.asarray(a, np.float64)
        return float(np.nanmax(np.abs(a))) if np.isfinite(a).any() else None

    return {
        "noise": rep["noise"], "seed": rep["seed"], "slice": rep["slice"], "steps": rep["steps"],
        "first_divergence_step": rep["first_divergence_step"], "worst_step": rep["worst_step"],
        "max_nozzle_err_mm": peak(rep["nozzle_err_mm"]), "max_view_diff": peak(rep["view_diff"]),
        "max_flow_diff": peak(rep["flow_diff"]), "metrics": rep["metrics"], "log_metrics": rep["log_metrics"],
        "tolerances": {"nozzle_mm": NOZZLE_TOL_MM, "view": VIEW_TOL},
    }
