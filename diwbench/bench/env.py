"""`python -m diwbench.bench env`: control steps per second of a task's environment, with
observations, rewards, metrics and fresh-slice auto-resets, batched over envs.

The env is wrapped as for training (`diwbench.envs.wrappers.wrap_for_training`); actions are
uniform in [-1, 1]^2. One timed call is a `lax.scan` of `--unroll` steps of all envs; the
median over repeats is reported (compilation is timed separately).
"""

from __future__ import annotations

import argparse
import time

from diwbench.bench.common import device_info, time_call
from diwbench.jsonio import write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="Outline-Noisy-v0", help="task id (default Outline-Noisy-v0)")
    parser.add_argument("--envs", type=int, nargs="+", default=None,
                        help="batch sizes (default: 1024 on GPU, 4 on CPU)")
    parser.add_argument("--unroll", type=int, default=16, help="steps per timed call (default 16)")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per batch size (median)")
    from diwbench.cli.arguments import env_override

    parser.add_argument("--env", "--override", type=env_override, action="append", default=[], metavar="KEY=VALUE",
                        dest="env", help="a task override for diwbench.make (JSON value), repeatable: --env substeps=8 "
                                         "--env pool_size=512")
    parser.add_argument("--breakdown", action="store_true",
                        help="also time the parts of one control step (first batch size only)")


def run(args: argparse.Namespace) -> dict:
    import jax
    import jax.numpy as jnp
    from rich.console import Console

    import diwbench
    from diwbench.envs.wrappers import wrap_for_training

    console = Console(stderr=True)
    gpu = jax.devices()[0].platform != "cpu"
    batches = args.envs or ([1024] if gpu else [4])
    env = diwbench.make(args.task, **dict(args.env))
    wrapped = wrap_for_training(env, episode_length=env.episode_limit, allow_held_out=True)  # times, trains nothing
    info = device_info()
    cells = []
    for n in batches:
        console.print(f"[dim]{args.task}: {n} envs (compiling, then timing)[/dim]")
        reset = jax.jit(wrapped.reset)

        def unroll(state, key):
            def body(st, k):
                act = jax.random.uniform(k, (n, 2), minval=-1.0, maxval=1.0)
                st = wrapped.step(st, act)
                return st, (st.reward, st.done)

            return jax.lax.scan(body, state, jax.random.split(key, args.unroll))

        unroll = jax.jit(unroll)
        t0 = time.perf_counter()
        state = reset(jax.random.split(jax.random.PRNGKey(0), n))
        state, (rew, done) = unroll(state, jax.random.PRNGKey(1))
        jax.block_until_ready(state)
        compile_s = time.perf_counter() - t0
        holder = {"state": state, "i": 2}

        def call():
            holder["state"], out = unroll(holder["state"], jax.random.PRNGKey(holder["i"]))
            holder["i"] += 1
            jax.block_until_ready(out)

        sec = time_call(call, args.repeats)
        steps_per_s = n * args.unroll / sec
        cells.append({
            "task": args.task, "envs": n, "device": info["device"], "control_steps_per_s": steps_per_s,
            "ms_per_batched_step": 1e3 * sec / args.unroll, "compile_s": compile_s,
            "observations_in_4M_s": 4e6 / steps_per_s,
            "mean_reward": float(jnp.mean(rew)), "episodes_done_in_first_unroll": int(jnp.sum(done)),
        })
        if args.breakdown and len(cells) == 1:
            console.print("[dim]timing the parts of one control step[/dim]")
            cells[-1]["stages_ms"] = stage_times(env, holder["state"], args.repeats)
        if args.json:
            write_json(args.json, _result(info, args, env, cells, partial=True))
    return _result(info, args, env, cells, partial=False)


def stage_times(env, state, repeats: int) -> dict:
    """Median ms of each part of one batched control step (vmapped over the batch of `state`).

    The parts sum to about one wrapped step: the simulator's substeps of a step, with every
    env printing only ("substeps_print") or printing and then travelling 1 mm
    ("substeps_print_and_travel"); "deposit_and_score" (deposit, coverage, score, metrics);
    "observation"; and the auto-reset's two ways of starting fresh episodes
    (`FreshAutoResetWrapper`): "reset_group", the group of max(1, N // 16) envs it resets on a
    step where that many or fewer are done, and "reset_whole_batch", all N envs, for a bigger
    burst (a step where none is done resets nothing). Each part is its own compiled call, so
    parts that write the heightfield also pay for copying it.
    """
    import jax
    import jax.numpy as jnp

    from diwbench.envs import route as route_lib

    ps = state.pipeline_state
    n = ps.s.shape[0]

    def advance(p, post):
        xy = p.sim.nozzle_pos[:2] + 1.0
        return env._advance(p.sim, p.sim.nozzle_pos + jnp.array([0.315, 0.0, 0.0]), 1.0, 1.0, env.flow_mm3_s,
                            xy, jnp.array(post), jnp.array(False), 0.0)

    def readout(p):
        route = route_lib.take(env.routes, p.slice_index)
        deposit, C, T, score = env._deposit_and_score(p.sim, route)
        return score, env._metrics(p, route, deposit, C, T, jnp.ones(()))

    def observe(p):
        route = route_lib.take(env.routes, p.slice_index)
        return env._observation(p, route, p.sim.heightfield, env._target(route))

    stages = {
        "substeps_print": (jax.vmap(lambda p: advance(p, False)), ps),
        "substeps_print_and_travel": (jax.vmap(lambda p: advance(p, True)), ps),
        "deposit_and_score": (jax.vmap(readout), ps),
        "observation": (jax.vmap(observe), ps),
        "reset_group": (jax.vmap(env.reset), jax.random.split(jax.random.PRNGKey(3), max(1, n // 16))),
        "reset_whole_batch": (jax.vmap(env.reset), jax.random.split(jax.random.PRNGKey(3), n)),
    }
    out = {}
    for name, (fn, arg) in stages.items():
        f = jax.jit(fn)
        jax.block_until_ready(f(arg))
        out[name] = 1e3 * time_call(lambda: jax.block_until_ready(f(arg)), repeats)
    return out


def _result(info, args, env, cells, partial):
    return {"benchmark": "env", **info, "env": env.describe(), "unroll": args.unroll, "partial": partial, "cells": cells}
