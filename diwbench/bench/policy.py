"""`python -m diwbench.bench policy --checkpoint DIR`: latency of a trained PPO policy on one
observation, as a closed-loop controller calls it (batch of one, jit-compiled).

Two timings, after `--warmup` calls (the first compiles): "host" is a numpy observation in and
a numpy action out (host-to-device copy, network, device-to-host copy: what a printer's control
loop sees); "device" is the network alone on an observation already on the device, until its
result is ready. p50 / p99 / mean / max in ms over `--repeats` calls. The observation is a
fixed pseudo-random image of the checkpoint's observation shape ({"pixels/view": (84, 84, 3)}).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from diwbench.bench.common import device_info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True,
                        help="PPO run dir, its checkpoints/ dir, a checkpoint step dir (the latest is used) or a "
                             "policy bundle (brax_ppo export)")
    parser.add_argument("--repeats", type=int, default=1000, help="timed calls (default 1000)")
    parser.add_argument("--warmup", type=int, default=20, help="untimed calls first (default 20)")
    parser.add_argument("--stochastic", action="store_true", help="sample the action instead of its mode")


def _stats_ms(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds, np.float64) * 1e3
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean()), "max_ms": float(ms.max()), "calls": int(ms.size)}


def run(args: argparse.Namespace) -> dict:
    import jax
    import jax.numpy as jnp

    from diwbench.control.checkpoint import load_policy

    if args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {args.repeats}")
    if args.warmup < 1:
        raise ValueError(f"--warmup must be >= 1 (the first call compiles), got {args.warmup}")
    t0 = time.perf_counter()
    policy = load_policy(args.checkpoint, deterministic=not args.stochastic)
    load_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    obs_host = {k: rng.random(tuple(shape), dtype=np.float32) for k, shape in policy.observation_size.items()}
    t0 = time.perf_counter()
    action = np.asarray(policy(obs_host))
    compile_s = time.perf_counter() - t0
    for _ in range(args.warmup - 1):
        np.asarray(policy(obs_host))

    host = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        np.asarray(policy(obs_host))
        host.append(time.perf_counter() - t)

    obs_dev = jax.device_put({k: jnp.asarray(v) for k, v in obs_host.items()})
    jax.block_until_ready(policy(obs_dev))
    device = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        jax.block_until_ready(policy(obs_dev))
        device.append(time.perf_counter() - t)

    host_stats, device_stats = _stats_ms(host), _stats_ms(device)
    return {
        "benchmark": "policy", **device_info(), "checkpoint": policy.step_dir, "checkpoint_step": policy.step,
        "observation_size": {k: list(v) for k, v in policy.observation_size.items()},
        "deterministic": policy.deterministic, "action_example": action.tolist(),
        "load_s": load_s, "compile_s": compile_s,
        "p50_ms": host_stats["p50_ms"], "p99_ms": host_stats["p99_ms"],
        "host_roundtrip": host_stats, "device_only": device_stats,
    }
