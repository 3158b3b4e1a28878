"""A policy scored on a benchmark suite: the submission record a leaderboard ranks.

Every slice of the suite is printed by the path planner (the reference) and by the policy
under the same fixed flow-noise draws (draw d of slice i: episode key fold_in(PRNGKey(d), i)),
all in one batch of 2 x draws x slices envs (`diwbench.evaluation.paired.grouped_policy`),
split over every local device. Per print: the paper's average offset O (mm) and, for infill,
the height std (um); per slice and draw the improvement planner - policy. The score is the mean
improvement of O over every print (mm), with a bootstrap 95% interval over slices, the IQM of
the per-slice improvement, the fraction of slices improved, and paired t-tests
(`diwbench.evaluation.stats.suite_score`); the under- and over-deposition distributions of
both (`diwbench.evaluation.deposition`) with their std and skewness.

The record names everything that fixes the numbers: the policy and its digest, the task's
resolved spec, the suite's id and the content hash of the slices as built here (and whether it
is the frozen one), the draws, the code version (package version, git commit), the device, the
date, and the command that reproduces it.

    record = evaluate_on_suite("flow-estimate", "Outline-Noisy-v1", "procedural-heldout")
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import shlex
import subprocess
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

FORMAT = "diwbench-submission"
VERSION = 1
DEFAULT_DRAWS = (0, 1, 2, 3, 4)
REFERENCE = "baseline"


def code_version() -> dict[str, Any]:
    """The package version and, where the package sits in a git checkout, its commit and
    whether the working tree had changes ($DIWBENCH_COMMIT names the commit of a copy without
    its .git folder)."""
    import diwbench

    out: dict[str, Any] = {"diwbench": diwbench.__version__, "git_commit": None, "git_dirty": None}
    root = Path(diwbench.__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        if commit.returncode == 0:
            out["git_commit"] = commit.stdout.strip()
            status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                    capture_output=True, text=True, timeout=10)
            out["git_dirty"] = bool(status.stdout.strip())
    except (OSError, subprocess.TimeoutExpired):
        pass
    if out["git_commit"] is None and os.environ.get("DIWBENCH_COMMIT"):  # a copy of a checkout without .git
        out["git_commit"] = os.environ["DIWBENCH_COMMIT"]
    return out


def policy_digest(spec: str, info: dict[str, Any]) -> str:
    """sha256 of what the policy is: a bundle file's bytes, a run directory's last checkpoint
    files, a user module's source (in `info`), or a built-in controller's name and settings."""
    if info.get("digest"):
        return str(info["digest"])
    h = hashlib.sha256()
    if info.get("policy") == "checkpoint":
        path = info["checkpoint"]
        if os.path.isfile(path):
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            return h.hexdigest()
        from diwbench.control.checkpoint import latest_checkpoint

        _, step_dir = latest_checkpoint(path)
        for root, dirs, files in sorted(os.walk(step_dir)):
            dirs.sort()
            for name in sorted(files):
                h.update(name.encode())
                with open(os.path.join(root, name), "rb") as f:
                    h.update(f.read())
        return h.hexdigest()
    h.update(json.dumps({"spec": spec, **info}, sort_keys=True, default=str).encode())
    return h.hexdigest()


def suite_env(task: str, suite, data_dir=None, env_overrides: dict[str, Any] | None = None, progress=None):
    """(env of `task` printing the suite's slices of the task's family, build check).
    `env_overrides` may only change what a policy observes (`registry.OBSERVATION_KEYS`);
    ValueError naming the key otherwise."""
    import diwbench
    from diwbench.benchmark.suites import build_suite
    from diwbench.geometry.config import SliceConfig
    from diwbench.registry import OBSERVATION_KEYS, sim_config, spec

    overrides = dict(env_overrides or {})
    bad = sorted(set(overrides) - set(OBSERVATION_KEYS))
    if bad:
        raise ValueError(f"env overrides {bad} would change the task scored on; a submission may set only what its "
                         f"policy observes: {list(OBSERVATION_KEYS)}")
    family = spec(task)["task"]
    cfg = sim_config(task)
    config = SliceConfig(bed_size_mm=cfg.bed_size_mm, resolution=cfg.bed_cells, print_height_mm=cfg.print_height_mm)
    batch, check = build_suite(suite, config, data_dir, family, progress)
    return diwbench.make(task, slices=batch, **overrides), check


def _device() -> dict[str, Any]:
    import jax

    devs = jax.local_devices()
    return {"platform": devs[0].platform, "kind": getattr(devs[0], "device_kind", devs[0].platform),
            "local_devices": len(devs), "jax": jax.__version__}


def evaluate_on_suite(policy: str, task: str, suite: str, draws: Sequence[int] = DEFAULT_DRAWS,
                      data_dir: str | os.PathLike | None = None, env_overrides: dict[str, Any] | None = None,
                      max_slices: int | None = None, console=None, progress: bool = True) -> dict[str, Any]:
    """The submission record of `policy` (a POLICY string, `diwbench.control.spec`) on `suite`
    (a name or manifest path) for `task`, over flow-noise `draws` (module doc). `max_slices`:
    only the first N slices (a quick look; the record says so and no leaderboard takes it)."""
    return evaluate_group([policy], task, suite, draws, data_dir, env_overrides, max_slices, console, progress)[0]


def evaluate_group(policies: Sequence[str], task: str, suite: str, draws: Sequence[int] = DEFAULT_DRAWS,
                   data_dir: str | os.PathLike | None = None, env_overrides: dict[str, Any] | None = None,
                   max_slices: int | None = None, console=None, progress: bool = True) -> list[dict[str, Any]]:
    """`evaluate_on_suite` of several policies at once: the planner and every policy in one batch
    of (1 + k) x draws x slices envs, each policy paired with the planner's same prints; one
    record per policy. The policies must need the same observation options of the env."""
    import jax
    from rich.console import Console

    from diwbench.benchmark.suites import load_suite
    from diwbench.control.spec import env_overrides_for, parse_policy
    from diwbench.evaluation import deposition
    from diwbench.evaluation.paired import grouped_policy
    from diwbench.evaluation.rollout import draw_keys, print_slices, progress_bar
    from diwbench.evaluation.stats import suite_score
    from diwbench.registry import OBSERVATION_KEYS, spec

    console = console or Console(stderr=True)
    policies = [str(p) for p in policies]
    if not policies or len(set(policies)) != len(policies) or REFERENCE in policies and len(policies) > 1:
        raise ValueError(f"policies must be one or more distinct POLICY strings (the planner, {REFERENCE!r}, is the "
                         f"reference of every record), got {policies}")
    draws = [int(d) for d in draws]
    if not draws or len(set(draws)) != len(draws) or min(draws) < 0:
        raise ValueError(f"draws must be distinct non-negative integers, got {draws}")
    suite_obj = load_suite(suite)
    needed = {p: env_overrides_for([REFERENCE, p], env_overrides) for p in policies}
    observed = {}
    for p, over in needed.items():
        if set(over) - set(OBSERVATION_KEYS):
            raise ValueError(f"policy {p!r} was trained with env overrides {sorted(set(over) - set(OBSERVATION_KEYS))} "
                             f"that change the task; it can only be scored on a task that has them")
        for k, v in over.items():
            if observed.setdefault(k, v) != v:
                raise ValueError(f"the policies need different values of the env's {k!r} ({observed[k]!r}, {v!r}): "
                                 f"evaluate them in separate groups")
    code = code_version()  # read before the run: the checkout may move on while it prints
    t_build = time.perf_counter()
    env, check = suite_env(task, suite_obj, data_dir, observed)
    build_s = time.perf_counter() - t_build
    n = env.n_slices if max_slices is None else min(env.n_slices, int(max_slices))
    ref_fn, ref_info = parse_policy(REFERENCE, env)
    parsed = [parse_policy(p, env) for p in policies]
    idx = np.arange(n)
    per = n * len(draws)
    groups = 1 + len(policies)
    keys = draw_keys(idx, draws)
    console.print(f"[bold]evaluate[/bold] {', '.join(policies)} on {task}, suite {suite_obj.id}: {n} slices x "
                  f"{len(draws)} draws, with the planner in one batch of {groups * per}")
    t0 = time.perf_counter()
    with progress_bar(console, int(env.episode_limit), groups * per, enabled=progress) as on_chunk:
        res = print_slices(env, grouped_policy((ref_fn, *[fn for fn, _ in parsed]), per),
                           np.tile(idx, groups * len(draws)), jax.random.PRNGKey(0),
                           keys=np.concatenate([keys] * groups), keep_deposit=True, on_chunk=on_chunk)
    wall = time.perf_counter() - t0
    errors = deposition.print_errors_um(res, env)
    del res["deposit"], res["target"]

    def grid(name, g):  # (draws, slices) of a per-print metric of group g (0: the planner)
        return np.asarray(res[name], np.float64)[g * per:(g + 1) * per].reshape(len(draws), n)

    common = {
        "reference": {"spec": REFERENCE, **ref_info},
        "task": {"id": task, "family": env.task, "spec": spec(task), "env_overrides": observed,
                 "episode_limit": int(env.episode_limit)},
        "suite": {"id": suite_obj.id, "name": suite_obj.name, "version": suite_obj.version,
                  "content_hash": suite_obj.content_hash, "built_hash": check["content_hash"],
                  "matches_manifest": check["matches_manifest"], "n_slices": n, "complete": n == env.n_slices},
        "draws": draws, "code": code, "device": _device(),
        "date": datetime.date.today().isoformat(), "wall_s": wall, "build_s": build_s,
        "batch": {"policies": [REFERENCE, *policies], "envs": groups * per},
        "command": reproduce_command(policies, task, str(suite), draws, observed if env_overrides else None,
                                     max_slices),
    }
    ref_off = grid("average_offset_mm", 0)
    ref_err = errors[:per]
    records = []
    for g, (policy, (_, info)) in enumerate(zip(policies, parsed), start=1):
        off = grid("average_offset_mm", g)
        score = suite_score(ref_off, off)
        pol_err = errors[g * per:(g + 1) * per]
        record: dict[str, Any] = {
            "format": FORMAT, "version": VERSION,
            "policy": {"spec": policy, **info, "digest": policy_digest(policy, info)}, **common,
            "score": {k: v for k, v in score.items() if k != "per_slice_improvement"},
        }
        if env.task == "infill":
            h = suite_score(grid("height_std_um", 0), grid("height_std_um", g))
            record["height_std_um"] = {k: v for k, v in h.items() if k != "per_slice_improvement"}
        record["deposition"] = {
            "reference": deposition.distribution(np.concatenate(ref_err)),
            "policy": deposition.distribution(np.concatenate(pol_err)),
            "mean_print_std_um": {"reference": _mean_stat(ref_err, "std_um"), "policy": _mean_stat(pol_err, "std_um")},
            "mean_print_skewness": {"reference": _mean_stat(ref_err, "skewness"),
                                    "policy": _mean_stat(pol_err, "skewness")}}
        steps, done = grid("steps", g), grid("done", g)
        record["slices"] = [{
            "id": env.slices.names[i], "digest": check["digests"][i],
            "reference_offset_mm": ref_off[:, i].tolist(), "policy_offset_mm": off[:, i].tolist(),
            "improvement_mm": (ref_off - off)[:, i].tolist(),
            **({"reference_height_std_um": grid("height_std_um", 0)[:, i].tolist(),
                "policy_height_std_um": grid("height_std_um", g)[:, i].tolist()} if env.task == "infill" else {}),
            "policy_steps": steps[:, i].astype(int).tolist(), "policy_finished": done[:, i].astype(bool).tolist(),
        } for i in range(n)]
        records.append(record)
    return records


def _mean_stat(per_print: list[np.ndarray], key: str) -> float:
    from diwbench.evaluation import deposition

    values = [deposition.distribution(e)[key] for e in per_print]
    values = [v for v in values if np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def reproduce_command(policies: Sequence[str], task: str, suite: str, draws, env_overrides=None,
                      max_slices=None) -> str:
    """The `diwbench evaluate` command line that makes the records again (the same batch), as a
    POSIX shell reads it."""
    parts = ["diwbench", "evaluate"]
    for p in policies:
        parts += ["--policy", p]
    parts += ["--task", task, "--suite", suite]
    if list(draws) != list(DEFAULT_DRAWS):
        parts += ["--draws", ",".join(str(d) for d in draws)]
    for k, v in (env_overrides or {}).items():  # quoted where the shell would change it (a JSON list)
        parts += ["--env", shlex.quote(f"{k}={json.dumps(v, separators=(',', ':'))}")]
    if max_slices is not None:
        parts += ["--slices", str(max_slices)]
    return " ".join(parts)


def load_records(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The submission records of a JSON file (one record, or a list of them as `diwbench
    evaluate` writes for several policies); ValueError naming the file if it holds none."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{p}: not a readable JSON submission record ({err})") from None
    return [_checked(rec, p) for rec in (data if isinstance(data, list) else [data])]


def _checked(rec, p: Path) -> dict[str, Any]:
    if not isinstance(rec, dict) or rec.get("format") != FORMAT:
        raise ValueError(f"{p}: not a diwbench submission record (format {FORMAT!r})")
    if rec.get("version") != VERSION:
        raise ValueError(f"{p}: submission record version {rec.get('version')!r}; this diwbench reads {VERSION}")
    for key in ("policy", "task", "suite", "score", "draws"):
        if key not in rec:
            raise ValueError(f"{p}: submission record without {key!r}")
    return rec
