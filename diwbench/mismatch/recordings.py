"""A set of print logs made ready for the mismatch tool: their environment, episode keys,
actions and recorded deposit views, checked.

    env, recs = prepare([read_print_log(p) for p in paths])

Every log of a set must print the same task with the same overrides (a set is prints of one
printer and ink, made on one day), may print different slices, and must hold its views.
"""

from __future__ import annotations

import dataclasses
import functools
import json

import jax
import numpy as np

from diwbench.envs.observation import VIEW_PIXELS
from diwbench.recording.reader import PrintLog, PrintLogError

MIN_STEPS = 6
"""A log needs this many steps at least: the fit holds windows of it out."""


@dataclasses.dataclass
class Recording:
    """One log as the tool reads it. T steps; views (T, 84, 84) float32 in [0, 1], the deposit
    channel; time_s (T,) s, nozzle_mm (T, 3) mm and flow_factor (T,) (NaN where unknown) as
    the log holds them; actions (T, 2); index: the slice; key: the episode key (2,) uint32."""

    log: PrintLog
    index: int
    key: np.ndarray
    actions: np.ndarray
    views: np.ndarray
    time_s: np.ndarray
    nozzle_mm: np.ndarray
    flow_factor: np.ndarray

    @property
    def T(self) -> int:
        return int(self.actions.shape[0])

    @property
    def path(self) -> str:
        return self.log.path


@functools.lru_cache(maxsize=8)
def _env(task: str, overrides: str):
    """The env of a task and JSON overrides, built once per set (its compiled replays are
    cached on it)."""
    import diwbench

    return diwbench.make(task, **json.loads(overrides))


def env_for(log: PrintLog):
    """The environment a log's metadata names (its task and overrides, flow noise off), and
    its slice index; PrintLogError naming the file and what is missing or does not fit."""
    meta = log.metadata
    missing = [k for k in ("task", "slice") if k not in meta]
    if missing:
        raise PrintLogError(f"{log.path}: the mismatch tool needs the metadata {missing} (the task and slice "
                            f"the print followed)")
    overrides = meta.get("env_overrides") or {}
    if not isinstance(overrides, dict):
        raise PrintLogError(f"{log.path}: metadata env_overrides must be a JSON object, got {overrides!r}")
    overrides = {**overrides, "noise": 0.0}
    try:
        env = _env(str(meta["task"]), json.dumps(overrides, sort_keys=True))
    except ValueError as err:
        raise PrintLogError(f"{log.path}: cannot build the log's environment: {err}") from None
    index = meta["slice"]
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < env.n_slices:
        raise PrintLogError(f"{log.path}: metadata slice must be an index in [0, {env.n_slices}), got {index!r}")
    if "split" in meta and env.split != meta["split"]:
        raise PrintLogError(f"{log.path}: the log's split is {meta['split']!r} but its task and overrides give "
                            f"{env.split!r}")
    return env, index


def prepare(logs: list[PrintLog], env=None) -> tuple[object, list[Recording]]:
    """(env, recordings) of a set of logs; `env` replaces the one their metadata names."""
    from diwbench.evaluation.rollout import episode_keys

    if not logs:
        raise ValueError("the mismatch tool needs at least one print log")
    recs, built = [], None
    for log in logs:
        if log.views is None:
            raise PrintLogError(f"{log.path}: the log has no views (/diw/view); the mismatch is measured on them")
        if log.views.shape[1:] != (VIEW_PIXELS, VIEW_PIXELS, 3):
            raise PrintLogError(f"{log.path}: views are {log.views.shape[1:]}, the tool reads the env's "
                                f"{(VIEW_PIXELS, VIEW_PIXELS, 3)} in-situ views")
        if log.steps < MIN_STEPS:
            raise PrintLogError(f"{log.path}: {log.steps} steps are too few to fit a model (at least {MIN_STEPS})")
        for name in ("time_s", "nozzle_mm"):
            if not np.isfinite(getattr(log, name)).all():
                raise PrintLogError(f"{log.path}: /diw/step field {name!r} holds values that are not finite numbers")
        if np.any(np.diff(log.time_s) < 0):
            raise PrintLogError(f"{log.path}: /diw/step time_s goes backwards (step "
                                f"{int(np.argmax(np.diff(log.time_s) < 0)) + 1}); it must be the print's clock")
        if env is None:
            e, index = env_for(log)
            if built is not None and e is not built[0]:
                raise PrintLogError(f"{log.path}: prints {log.metadata.get('task')!r} with overrides "
                                    f"{log.metadata.get('env_overrides') or {}}, {built[1]} prints another task or "
                                    f"overrides; a set must be prints of one task (run the tool once per task)")
            built = built or (e, log.path)
        else:
            index = int(log.metadata.get("slice", 0))
            if not 0 <= index < env.n_slices:
                raise PrintLogError(f"{log.path}: slice {index} is not in the env's [0, {env.n_slices})")
        seed = log.metadata.get("seed", 0)
        seed = seed if isinstance(seed, int) and not isinstance(seed, bool) else 0
        key = np.asarray(episode_keys(jax.random.PRNGKey(seed), [index])[0])
        recs.append(Recording(
            log=log, index=int(index), key=key, actions=np.asarray(log.action, np.float32),
            views=np.asarray(log.views[..., 0], np.float32) / 255.0, time_s=np.asarray(log.time_s, np.float64),
            nozzle_mm=np.asarray(log.nozzle_mm, np.float64), flow_factor=np.asarray(log.flow_factor, np.float64)))
    return (env if env is not None else built[0]), recs
