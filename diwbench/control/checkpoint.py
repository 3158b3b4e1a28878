"""Trained policies by file: the checkpoints of a PPO run directory (Brax's Orbax format) and
the policy bundles exported from them (`diwbench.control.bundle`), loaded as a `Policy`.

    policy = load_policy("runs/outline")           # a run dir, its checkpoints/, a step dir or a bundle
    action = policy(obs)                           # one observation {"pixels/view": (84, 84, 3), ...}
    actions = policy.batched(obs_batch, key)       # (n, 2)

A run directory, as `python -m baselines.brax_ppo` writes it, holds config.json (the run's
record: task, env overrides, action centre and scale, observation size) and Brax checkpoints
under checkpoints/leg_<first step>/<steps into the leg>/, each with its ppo_network_config.json.
The library reads them without the trainer, so that `diwbench run`, `diwbench evaluate` and a
printer's controller take any policy that was trained or exported.
"""

from __future__ import annotations

import json
import os
import re
from typing import Any, Callable, Sequence

import numpy as np

from diwbench.control import brax_compat

_LEG_RE = re.compile(r"^leg_(\d+)$")
_STEP_RE = re.compile(r"^\d+$")
CHECKPOINT_CONFIG = "ppo_network_config.json"
"""The file Brax writes into every checkpoint step folder (the network's settings)."""


def list_checkpoints(path: str) -> list[tuple[int, str]]:
    """(global env step, step directory) of every checkpoint under `path`, sorted by step.

    `path` may be a run directory, its checkpoints/ folder, a leg folder or a step folder
    (anything holding Brax `<step>/ppo_network_config.json` folders)."""
    path = os.path.abspath(path)
    if os.path.isfile(os.path.join(path, CHECKPOINT_CONFIG)):
        return [(_global_step(path), path)]
    found = []
    for root, dirs, files in os.walk(path):
        if CHECKPOINT_CONFIG in files and _STEP_RE.match(os.path.basename(root)):
            found.append((_global_step(root), root))
            dirs[:] = []
    return sorted(found)


def _global_step(step_dir: str) -> int:
    local = int(os.path.basename(step_dir))
    m = _LEG_RE.match(os.path.basename(os.path.dirname(step_dir)))
    return local + (int(m.group(1)) if m else 0)


def latest_checkpoint(path: str) -> tuple[int, str]:
    """(global step, step directory) of the last checkpoint under `path`; ValueError if none."""
    found = list_checkpoints(path)
    if not found:
        raise ValueError(f"checkpoint: no Brax PPO checkpoint (a <step>/{CHECKPOINT_CONFIG} folder) under {path}")
    return found[-1]


def run_env_overrides(run: dict[str, Any] | None) -> dict[str, Any]:
    """The `diwbench.make` overrides (`--env`) that a run's config.json records, less the split
    (which the caller sets); {} for None or a run without any."""
    overrides = dict(((run or {}).get("hyperparameters") or {}).get("env_overrides") or {})
    overrides.pop("split", None)
    return overrides


def find_run(path: str) -> tuple[str, dict[str, Any]] | None:
    """(run directory, its config.json) of the run that `path` (a run, checkpoints, leg or step
    dir) belongs to; None if there is none within four folders up."""
    p = os.path.abspath(path)
    for _ in range(4):
        cand = os.path.join(p, "config.json")
        if os.path.isfile(cand):
            d = _read_json(cand)
            if isinstance(d, dict) and "hyperparameters" in d:
                return p, d
        p = os.path.dirname(p)
    return None


def _read_json(path: str) -> Any:
    """The JSON in file `path`; ValueError naming the file if it is not valid JSON."""
    try:
        with open(path) as f:
            return json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err}); the run's record is damaged") from None
    except OSError as err:
        raise ValueError(f"{path}: cannot be read ({err.strerror or err})") from None


def find_run_config(path: str) -> dict[str, Any] | None:
    """The config.json of the run that `path` belongs to: a run directory or a folder inside one
    (`find_run`), or a policy bundle (`diwbench.control.bundle`); None if it has none."""
    from diwbench.control import bundle as policy_bundle

    if policy_bundle.is_bundle(path):
        return policy_bundle.read_run_config(path)
    found = find_run(path)
    return None if found is None else found[1]


class Policy:
    """A trained policy: `policy(obs) -> action` (2,) in [-1, 1] for one unbatched observation
    dict {"pixels/view": (84, 84, 3)}, jit-compiled; `batched(obs, key) -> actions` (n, 2).
    Actions are clipped to [-1, 1] as the environment clips them (a Gaussian policy's mean or
    samples may lie outside; a tanh-normal's never do). A residual policy's network output is
    scaled by `action_scale` (2,) and added to `action_center` (2,) first, or, for a run centred
    on a law (`center_law`, config.json's `action_center_law`), to that law's action on the same
    observation, as `ResidualActionWrapper` did in training."""

    def __init__(self, infer: Callable, step_dir: str, step: int, observation_size: Any, deterministic: bool,
                 action_center: Sequence[float] | None = None, action_scale: Sequence[float] | None = None,
                 run: dict[str, Any] | None = None, center_law: dict[str, Any] | None = None):
        import jax
        import jax.numpy as jnp

        from diwbench.envs.wrappers import residual_action

        self.step_dir, self.step, self.observation_size, self.deterministic = step_dir, step, observation_size, deterministic
        self.run = run  # the run's config.json (None if it has none): task, env overrides
        self.action_center = None if action_center is None else np.asarray(action_center, np.float32)
        center = 0.0 if action_center is None else jnp.asarray(self.action_center)
        self.center_law = center_law
        law = None if center_law is None else center_controller(center_law)
        self.action_scale = None if action_scale is None else np.asarray(action_scale, np.float32)
        scale = 1.0 if action_scale is None else jnp.asarray(self.action_scale)
        key0 = jax.random.PRNGKey(0)

        def act(obs, key):
            return residual_action(infer(obs, key)[0], center if law is None else law(obs), scale)

        def single(obs):
            batched = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32)[None], obs)
            return act(batched, key0)[0]

        self._single = jax.jit(single)
        self.batched = jax.jit(act)

    def __call__(self, obs):
        return self._single(obs)

    def check_env(self, env) -> None:
        """ValueError naming the keys if `env`'s observations lack one this policy reads, or give
        it another shape (a run trained with `--env observe_action=true` needs that env), or if
        `env` blanks other view channels than the run was trained with (`hide_views`, which
        keeps the shape)."""
        from diwbench.envs.observation import check_hide_views

        trained = (run_env_overrides(self.run) or {}).get("hide_views", [])
        if hasattr(env, "hide_views") and tuple(env.hide_views) != tuple(check_hide_views(trained)):
            raise ValueError(f"checkpoint {self.step_dir} was trained with hide_views={list(check_hide_views(trained))}, "
                             f"but the env hides {list(env.hide_views)}: make the env with the run's overrides "
                             f"(--env 'hide_views={json.dumps(list(check_hide_views(trained)))}')")
        if not isinstance(self.observation_size, dict) or not isinstance(env.observation_size, dict):
            return
        have = {k: tuple(v) for k, v in env.observation_size.items()}
        wrong = {k: tuple(v) for k, v in self.observation_size.items() if have.get(k) != tuple(v)}
        if wrong:
            raise ValueError(f"checkpoint {self.step_dir} reads observations {wrong}, which the env does not "
                             f"give (it gives {have}); make the env with the overrides the run was trained with "
                             "(its config.json's env_overrides, e.g. --env observe_action=true)")


def load_policy(checkpoint: str, deterministic: bool = True, action_scale: Sequence[float] | None = None) -> Policy:
    """The policy of the last checkpoint under `checkpoint` (run dir, checkpoints dir or a step
    dir), or of a policy bundle file (`export`); deterministic = the mode of the action
    distribution (its mean, or tanh of it). action_scale: (2,) in [0, 1] instead of the run's, a
    diagnostic (1,0: the policy's speed with the offset on the path; 0,1: its offset at the
    planner's speed)."""
    from diwbench.control import bundle as policy_bundle

    if policy_bundle.is_bundle(checkpoint):
        with policy_bundle.unpacked(checkpoint) as run_dir:  # the parameters are read into memory
            return _load_policy_dir(run_dir, deterministic, action_scale, source=os.path.abspath(checkpoint))
    if os.path.isfile(checkpoint):
        raise ValueError(f"checkpoint {checkpoint}: a file that is not a policy bundle (a .tar.gz written by "
                         "`diwbench export`); give a run directory or a bundle")
    return _load_policy_dir(checkpoint, deterministic, action_scale)


def _load_policy_dir(checkpoint: str, deterministic: bool, action_scale: Sequence[float] | None,
                     source: str | None = None) -> Policy:
    """`load_policy` of a run directory (or a folder inside one); `source`: what the Policy names
    as its step_dir instead of the step folder (the bundle it was unpacked from)."""
    brax_compat.apply()
    step, step_dir = latest_checkpoint(checkpoint)
    _read_json(os.path.join(step_dir, CHECKPOINT_CONFIG))  # a damaged network config: named, not a JSON traceback
    run = find_run_config(step_dir)
    obs_size = None
    if run is not None and run.get("observation_size"):
        obs_size = {k: tuple(v) for k, v in run["observation_size"].items()}
    try:
        infer = brax_compat.load_policy(step_dir, deterministic=deterministic, observation_size=obs_size)
        if obs_size is None:
            obs_size = brax_compat.saved_observation_size(brax_compat.load_config(step_dir).to_dict())
    except (KeyError, TypeError, FileNotFoundError) as err:  # a config without a field Brax needs, no parameters
        raise ValueError(f"checkpoint {step_dir}: not a Brax PPO checkpoint this version reads "
                         f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}; "
                         f"{CHECKPOINT_CONFIG} and the saved parameters must both be there)") from None
    center = (run or {}).get("action_center_value")  # absent: a run from before residual policies
    scale = (run or {}).get("action_scale_value")  # absent: a run from before action scales (all 1)
    if action_scale is not None:
        from diwbench.envs.wrappers import checked_action_scale

        scale = checked_action_scale(action_scale, 2, "action_scale").tolist()
    return Policy(infer, source or step_dir, step, obs_size, deterministic, action_center=center, action_scale=scale,
                  run=run, center_law=(run or {}).get("action_center_law"))




def center_controller(law: dict[str, Any]) -> Callable:
    """center(obs) -> (..., 2): the action of the law a run's actions are added to, from its
    config.json record (`action_center_law`); ValueError naming the record if it is unknown."""
    from diwbench.control import flow_estimate

    if isinstance(law, dict) and law.get("law") == "flow_estimate":
        return flow_estimate.from_record(law)
    raise ValueError(f"action_center_law {law!r}: unknown law (this version knows 'flow_estimate')")


def export(checkpoint: str, out: str | None = None) -> dict[str, Any]:
    """Write the last checkpoint under `checkpoint` (a run directory, or a folder inside one) as
    a policy bundle at `out` (default <run>/policy.tar.gz; `diwbench.control.bundle`): the
    normaliser and policy parameters only, the run's config.json and the network's settings.
    Returns {bundle, bytes, sha256, step, task, source}. ValueError naming the path when it holds
    no checkpoint or no run config.json."""
    import shutil
    import tempfile

    from brax.training import checkpoint as brax_checkpoint
    from flax.training import orbax_utils
    from orbax import checkpoint as ocp

    from diwbench.control import bundle

    if bundle.is_bundle(checkpoint):
        raise ValueError(f"checkpoint {checkpoint}: already a policy bundle")
    step, step_dir = latest_checkpoint(checkpoint)
    found = find_run(step_dir)
    if found is None:
        raise ValueError(f"checkpoint: no run config.json above {step_dir}; a bundle needs the run's config "
                         f"(env overrides, action centre and scale)")
    run_dir, run = found
    out = os.path.abspath(out if out is not None else os.path.join(run_dir, bundle.DEFAULT_NAME))
    if not os.path.isdir(os.path.dirname(out)):
        raise ValueError(f"--out {out}: its folder does not exist")
    _read_json(os.path.join(step_dir, CHECKPOINT_CONFIG))
    brax_compat.apply()
    try:
        params = brax_checkpoint.load(step_dir)
    except (FileNotFoundError, ValueError) as err:  # orbax: no parameters there, or not a checkpoint it reads
        raise ValueError(f"checkpoint {step_dir}: its parameters cannot be read ({type(err).__name__}: "
                         f"{str(err).splitlines()[0] if str(err) else ''})") from None
    rel = os.path.relpath(step_dir, run_dir)
    with tempfile.TemporaryDirectory(prefix="diwbench_export_") as tmp:
        dst = os.path.join(tmp, rel)
        os.makedirs(os.path.dirname(dst))
        policy_only = [params[0], params[1]]  # normaliser, policy: what inference reads
        ocp.PyTreeCheckpointer().save(os.path.abspath(dst), policy_only,
                                      save_args=orbax_utils.save_args_from_target(policy_only))
        shutil.copy2(os.path.join(step_dir, CHECKPOINT_CONFIG), os.path.join(dst, CHECKPOINT_CONFIG))
        manifest = {"task": run.get("task"), "step": step, "source": os.path.abspath(step_dir), "checkpoint": rel,
                    "value_network": False}
        bundle.write(out, manifest, run, tmp, rel.split(os.sep)[0])  # checkpoints/, as the trainer writes them
    return {"bundle": out, "bytes": os.path.getsize(out), "sha256": bundle.sha256(out), "step": step,
            "task": run.get("task"), "source": os.path.abspath(step_dir)}
