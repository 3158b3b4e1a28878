"""A PPO run: `train(cfg, out)` trains (or, with resume, continues) a run in directory `out` with
Brax's `ppo.train`, in the annealing segments of `schedule.plan_segments`, and writes its record
(config.json, summary.json), logs (`run_log`) and Brax checkpoints (see the package docstring)."""

from __future__ import annotations

import json
import math
import os
import time
from typing import Any, Callable

import numpy as np

from baselines.brax_ppo.config import PPOConfig
from baselines.brax_ppo.networks import network_factory
from baselines.brax_ppo.run_log import RunLog
from baselines.brax_ppo.schedule import LinearLR, _legs, plan_segments
from diwbench.benchmark.guard import refuse_held_out
from diwbench.control import brax_compat
from diwbench.control.checkpoint import center_controller, latest_checkpoint, list_checkpoints
from diwbench.jsonio import write_json


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {}
    for name in ("jax", "jaxlib", "brax", "flax", "optax", "orbax-checkpoint", "mujoco-mjx", "diwbench"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    return out


def _device_info() -> dict[str, Any]:
    import jax

    devs = jax.local_devices()
    return {"local_device_count": len(devs), "device_count": jax.device_count(), "process_count": jax.process_count(),
            "process_index": jax.process_index(),
            "platform": devs[0].platform, "device_kind": getattr(devs[0], "device_kind", devs[0].platform),
            "devices": [str(d) for d in devs]}


def make_env(task: str, split: str = "train", **overrides):
    """`diwbench.make(task, split=split, **overrides)` (a `split` among the overrides wins)."""
    import diwbench

    return diwbench.make(task, **{"split": split, **overrides})


def default_wrap_env_fn():
    from diwbench.envs.wrappers import wrap_for_training

    return wrap_for_training


def train(cfg: PPOConfig, out: str, resume: bool = False, env=None, wrap_env_fn: Callable | None = None,
          progress: bool = True, console=None) -> dict[str, Any]:
    """Train (or, with resume, continue) a run in directory `out`; returns the summary dict.

    env: a Brax env to train on instead of `diwbench.make(cfg.task, split="train", ...)`;
    wrap_env_fn: Brax's `wrap_env_fn` (default `diwbench.envs.wrappers.wrap_for_training`)."""
    return train_with_params(cfg, out, resume, env, wrap_env_fn, progress, console)[0]


def train_with_params(cfg: PPOConfig, out: str, resume: bool = False, env=None, wrap_env_fn: Callable | None = None,
                      progress: bool = True, console=None):
    """`train`, also returning Brax's final (normaliser, policy, value) parameters (None when
    nothing was left to train)."""
    brax_compat.apply()
    from brax.training.agents.ppo import train as ppo
    from rich.console import Console

    console = console or Console(stderr=True)
    out = os.path.abspath(out)  # Orbax writes checkpoints only to absolute paths
    cfg_path = os.path.join(out, "config.json")
    done = 0
    restore_path = None
    saved = None  # the record of the run being resumed
    if resume:
        if not os.path.isfile(cfg_path):
            raise ValueError(f"--resume: no config.json in {out}; start the run without --resume")
        with open(cfg_path) as f:
            saved = json.load(f)
        cfg = PPOConfig.from_json(saved["hyperparameters"])
        found = list_checkpoints(os.path.join(out, "checkpoints"))
        if found:
            done, restore_path = found[-1]
    elif list_checkpoints(os.path.join(out, "checkpoints")):
        raise ValueError(f"out: {out} already holds checkpoints of a run; pass --resume to continue it, "
                         "or choose a new --out")
    devices = _device_info()
    cfg.validate(devices["device_count"])  # every device of every process steps num_envs / devices envs
    lead = devices["process_index"] == 0  # process 0 writes the run's files (Brax checkpoints on it alone)
    console.print(f"[bold]brax_ppo[/bold] task {cfg.task}: {devices['device_count']} device(s) "
                  f"({devices['device_kind']}) in {devices['process_count']} process(es), {cfg.num_envs} envs "
                  f"({cfg.num_envs // devices['device_count']} per device)")

    t_build = time.perf_counter()
    if env is None:
        env = make_env(cfg.task, **{"split": "train", **cfg.env_overrides})
    build_s = time.perf_counter() - t_build
    refuse_held_out(env, f"training on {cfg.task}")  # no tuning on the benchmark's test set
    # a resumed run keeps the centre it started with, whatever the calibration says now
    center = (saved or {}).get("action_center_value") or action_center_for(cfg, env)
    law = saved.get("action_center_law") if saved is not None else action_center_law(cfg, env)
    scale = (saved or {}).get("action_scale_value") or action_scale_for(cfg, env)
    if law is not None or any(c != 0.0 for c in center) or any(k != 1.0 for k in scale):
        from diwbench.envs.wrappers import ResidualActionWrapper

        env = ResidualActionWrapper(env, center if law is None else center_controller(law), scale)
    if wrap_env_fn is None:
        wrap_env_fn = default_wrap_env_fn()
    episode_length = int(env.episode_limit)
    obs_size = {k: list(v) for k, v in env.observation_size.items()}
    from diwbench.envs.observation import STATE_KEY

    factory = network_factory(cfg, STATE_KEY if STATE_KEY in env.observation_size else "")
    segments = plan_segments(cfg)
    total = segments[-1]["start_step"] + segments[-1]["steps"]
    spu = cfg.steps_per_training_step / (cfg.num_minibatches * cfg.num_updates_per_batch)
    config_record = {
        "task": cfg.task, "hyperparameters": cfg.to_json(), "devices": devices, "versions": _versions(),
        "observation_size": obs_size, "action_size": int(env.action_size), "episode_length": episode_length,
        "action_center_value": list(center), "action_center_law": law, "action_scale_value": list(scale),
        "steps_per_training_step": cfg.steps_per_training_step, "total_steps": total, "segments": segments,
        "annealing": ("learning rate: linear to 0 per minibatch update (optax schedule given to Brax's Adam); "
                      "entropy cost: constant per segment at the linear schedule's midpoint value"),
        "network": "make_ppo_networks_vision: conv %s kernels %s strides %s VALID, flatten, dense %s, ReLU, %s actions%s%s"
                   % (list(cfg.conv_channels), list(cfg.conv_kernels), list(cfg.conv_strides), list(cfg.hidden_sizes),
                      cfg.action_distribution.replace("_", "-"),
                      f" (initial std {cfg.init_action_std:g}, state-independent, clipped to [-1, 1] by the env)"
                      if cfg.action_distribution == "normal" else "",
                      f"; actions added to the {cfg.action_center.replace('_', ' ')} action" if cfg.action_center != "zero" else "")
                   + (f" at {cfg.center_speed_factor:g}x its speed" if cfg.center_speed_factor != 1.0 else "")
                   + (f", scaled by {list(scale)} per channel" if any(k != 1.0 for k in scale) else ""),
    }
    os.makedirs(out, exist_ok=True)
    if not lead:
        pass
    elif saved is None:
        write_json(cfg_path, config_record)
    else:  # keep the original record; note where and on what the run was continued
        saved.setdefault("resumes", []).append({"from_step": done, "devices": devices, "versions": _versions(),
                                                "time": time.strftime("%Y-%m-%dT%H:%M:%S")})
        write_json(cfg_path, saved)
    legs = _legs(segments, done)
    if resume:
        console.print(f"resuming at step {done:,} of {total:,} ({len(legs)} training call(s) left)"
                      + (f" from {restore_path}" if restore_path else " (no checkpoint yet: from the start)"))

    log = RunLog(out, total, done, console=console, progress=progress) if lead else None
    t0 = time.perf_counter()
    params = None
    train_walltime = 0.0
    last_metrics: dict[str, Any] = {}
    try:
        for leg in legs:
            lr = LinearLR(cfg.learning_rate, leg["leg_start"], total, spu)
            start, seg_i, ent = leg["leg_start"], leg["index"], leg["entropy_cost"]

            def progress_fn(step, metrics, start=start, seg_i=seg_i, ent=ent, lr=lr):
                if log is None:  # Brax calls it on process 0 only
                    return
                g = start + int(step)
                log.record(g, metrics, {"segment": seg_i, "learning_rate": lr.at(g), "entropy_cost": ent})
                if any(k.startswith("training/") for k in metrics):
                    log.flush(plot=False)  # the epoch's checkpoint is written: keep the CSV in step

            epochs = leg["leg_epochs"]
            kwargs = dict(
                environment=env, num_timesteps=leg["leg_steps"], wrap_env=True, vision=True,
                num_envs=cfg.num_envs, episode_length=episode_length, action_repeat=1, wrap_env_fn=wrap_env_fn,
                learning_rate=lr, entropy_cost=ent, discounting=cfg.discounting,
                unroll_length=cfg.unroll_length, batch_size=cfg.batch_size, num_minibatches=cfg.num_minibatches,
                num_updates_per_batch=cfg.num_updates_per_batch, normalize_observations=False,
                reward_scaling=cfg.reward_scaling, clipping_epsilon=cfg.clipping_epsilon, gae_lambda=cfg.gae_lambda,
                max_grad_norm=cfg.max_grad_norm, normalize_advantage=cfg.normalize_advantage,
                vf_loss_coefficient=cfg.vf_loss_coefficient, network_factory=factory,
                seed=cfg.seed + 1_000_003 * (start // cfg.steps_per_training_step),
                num_evals=1 if epochs == 1 else epochs + 1, run_evals=cfg.num_eval_envs > 0,
                num_eval_envs=max(cfg.num_eval_envs, 1), deterministic_eval=True,
                log_training_metrics=True, progress_fn=progress_fn,
                save_checkpoint_path=os.path.join(out, "checkpoints", f"leg_{start:012d}"),
            )
            if params is not None:
                kwargs["restore_params"] = params
            elif restore_path is not None:
                kwargs["restore_checkpoint_path"] = restore_path
            _, params, metrics = ppo.train(**kwargs)
            last_metrics = {k: float(np.asarray(v)) for k, v in metrics.items() if np.ndim(v) == 0}
            train_walltime += last_metrics.get("training/walltime", 0.0)
            if log is not None:
                log.flush(plot=leg is not legs[-1])
    finally:
        if log is not None:
            log.close()
    wall = time.perf_counter() - t0
    steps_run = total - done
    last_step, last_dir = latest_checkpoint(os.path.join(out, "checkpoints")) if lead else (None, None)
    summary = {
        "task": cfg.task, "out": os.path.abspath(out), "total_steps": total, "steps_this_call": steps_run,
        "resumed_from_step": done, "wall_s": wall, "env_build_s": build_s,
        "steps_per_s": steps_run / wall if wall > 0 else None,
        "train_walltime_s": train_walltime,
        "train_steps_per_s": steps_run / train_walltime if train_walltime > 0 else None,
        "devices": devices["device_count"], "local_devices": devices["local_device_count"],
        "processes": devices["process_count"], "process_index": devices["process_index"],
        "steps_per_s_per_device": steps_run / wall / devices["device_count"] if wall > 0 else None,
        "device_kind": devices["device_kind"], "platform": devices["platform"], "segments": len(segments),
        "final_episode_reward": log.reward if log is not None and math.isfinite(log.reward) else None,
        "final_metrics": last_metrics, "checkpoint": last_dir, "checkpoint_step": last_step,
    }
    if lead:
        write_json(os.path.join(out, "summary.json"), summary)
    return summary, params


def action_center_for(cfg: PPOConfig, env) -> list[float]:
    """The action (env units, [-1, 1] each) that the policy's actions are added to: for
    "path_planner" the calibrated path planner's (speed from `diwbench.control.calibration` times
    cfg.center_speed_factor, offset 0), for "zero" zeros; for "flow_estimate" the law's action
    where it estimates the planned flow (the same; `action_center_law` gives the law). ValueError naming the option when the
    task has no calibration or the scaled speed leaves the env's range."""
    if cfg.action_center == "zero":
        return [0.0] * int(env.action_size)
    from diwbench.control import calibration
    from diwbench.control.planner import action_for

    try:
        speed = calibration.speed_for(env)
    except (ValueError, AttributeError) as err:  # AttributeError: not a diwbench print env
        raise ValueError(f"action_center 'path_planner' needs the path planner's calibrated speed of the task "
                         f"({err}); or train with --action-center zero") from None
    speed *= cfg.center_speed_factor
    try:
        action = action_for(speed, 0.0)
    except ValueError as err:
        raise ValueError(f"center_speed_factor {cfg.center_speed_factor}: the centre's speed {speed:.3f} mm/s is out "
                         f"of range ({err})") from None
    return [float(a) for a in np.asarray(action)]


def action_center_law(cfg: PPOConfig, env) -> dict[str, Any] | None:
    """For action_center "flow_estimate", the law the policy's actions are added to as a JSON
    record (`diwbench.control.flow_estimate.centre_record`, centred on cfg.center_speed_factor x the
    calibrated planner speed; config.json's `action_center_law`); None for a fixed centre."""
    if cfg.action_center != "flow_estimate":
        return None
    from diwbench.control import flow_estimate

    try:
        return flow_estimate.centre_record(env, centre_factor=cfg.center_speed_factor)
    except AttributeError as err:  # not a diwbench print env
        raise ValueError(f"action_center 'flow_estimate' needs a diwbench outline env ({err})") from None


def action_scale_for(cfg: PPOConfig, env) -> list[float]:
    """The per-channel scale of the policy's action (`ResidualActionWrapper`): cfg.action_scale,
    or 1 for every channel. ValueError if its length is not the env's action size."""
    n = int(env.action_size)
    if cfg.action_scale is None:
        return [1.0] * n
    if len(cfg.action_scale) != n:
        raise ValueError(f"action_scale has {len(cfg.action_scale)} values, but the task's env has {n} action "
                         f"channels (speed, offset): give one per channel, e.g. --action-scale 1,0")
    return [float(k) for k in cfg.action_scale]
