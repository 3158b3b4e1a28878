"""`python -m diwbench.bench sim`: substeps per second of the deposition simulator over a grid of
particle-pool sizes and batch sizes (vmap over envs), after warm-up.

Each env prints a straight bead at 1 mm/s with its pool three-quarters full of particles laid
as a bead around the nozzle (so neighbour lists and the PBF projection do real work), on the
default 18 mm bed with its 512 x 512 heightfield. One timed call is one move of `substeps`
substeps; the median over repeats is reported.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from diwbench.bench.common import device_info, time_call
from diwbench.jsonio import write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--particles", type=int, nargs="+", help="pool sizes (default: 256 1024 4096 on GPU, 256 on CPU)")
    parser.add_argument("--envs", type=int, nargs="+", help="batch sizes (default: 1 64 256 1024 4096 on GPU, 1 4 16 on CPU)")
    parser.add_argument("--bed-cells", type=int, default=512, help="heightfield cells per side (default 512)")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per cell (median)")
    parser.add_argument("--max-cells-s", type=float, default=float("inf"),
                        help="skip the remaining cells once the benchmark has run this long (s)")
    parser.add_argument("--pipeline", default="particle", choices=["particle", "full"], help="MJX step variant")
    parser.add_argument("--breakdown", action="store_true",
                        help="also time each stage of one substep (at the first pool size and batch size)")
    parser.add_argument("--profile", metavar="DIR",
                        help="also trace one move of the first cell with jax.profiler into DIR and report its "
                             "kernels by source line (diwbench.bench.kernel_profile); switches XLA's GPU command "
                             "buffers off for the whole run, so every kernel is seen (time without --profile "
                             "for the headline figure)")
    parser.add_argument("--profile-top", type=int, default=30, help="rows of the kernel profile (default 30)")


def initial_bead(config, n: int, start_xy) -> np.ndarray:
    """n particle positions (n, 3) mm: a bead of 6 x 2 lattice columns along +x from start_xy."""
    s, r = config.spacing_mm, config.particle_radius_mm
    per_slice = 12
    k = np.arange(n)
    along = k // per_slice
    across = (k % per_slice) % 6
    layer = (k % per_slice) // 6
    x = start_xy[0] - along * s
    y = start_xy[1] + (across - 2.5) * s
    z = r + layer * s
    return np.stack([x, y, z], axis=1).astype(np.float32)


def run(args: argparse.Namespace) -> dict:
    if args.profile:
        _command_buffers_off()
    import jax
    import jax.numpy as jnp

    from diwbench.sim.config import SimConfig
    from diwbench.sim.simulator import Simulator

    gpu = jax.devices()[0].platform != "cpu"
    pools = args.particles or ([256, 1024, 4096] if gpu else [256])
    batches = args.envs or ([1, 64, 256, 1024, 4096] if gpu else [1, 4, 16])
    info = device_info()
    cells = []
    t_start = time.perf_counter()
    from rich.console import Console

    console = Console(stderr=True)
    n_cells, done = len(pools) * len(batches), 0
    for p in pools:
        cfg = SimConfig(pool_size=p, bed_cells=args.bed_cells, mjx_pipeline=args.pipeline).validate()
        t0 = time.perf_counter()
        sim = Simulator(cfg)
        build_s = time.perf_counter() - t0
        start = np.array([12.0, 9.0, cfg.print_height_mm], np.float32)
        bead = initial_bead(cfg, int(0.75 * p), start[:2])
        base = sim.init_with_particles(jax.random.PRNGKey(0), bead, nozzle_pos=start)
        for e in batches:
            if time.perf_counter() - t_start > args.max_cells_s:
                cells.append({"particles": p, "envs": e, "skipped": "time budget"})
                continue
            done += 1
            console.print(f"[dim]cell {done}/{n_cells}: {p} particles x {e} envs (compiling, then timing)[/dim]")
            states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (e,) + x.shape), base)
            states = states.replace(key=jax.random.split(jax.random.PRNGKey(1), e))
            targets = jnp.broadcast_to(jnp.asarray(start + np.array([0.315, 0, 0], np.float32)), (e, 3))
            step = jax.jit(jax.vmap(lambda st, tg: sim.move(st, tg, 1.0, 1.0, 0.12)))
            t0 = time.perf_counter()
            try:
                out = step(states, targets)
                jax.block_until_ready(out)
            except Exception as err:  # out of memory at the largest cells: record, go on
                cells.append({"particles": p, "envs": e, "skipped": f"{type(err).__name__}: {str(err)[:200]}"})
                continue
            compile_s = time.perf_counter() - t0
            sec = time_call(lambda: jax.block_until_ready(step(states, targets)), args.repeats)
            substeps = e * cfg.substeps / sec
            cells.append({
                "particles": p, "envs": e, "device": info["device"],
                "env_substeps_per_s": substeps, "particle_substeps_per_s": substeps * p,
                "seconds_per_substep": sec / cfg.substeps, "compile_s": compile_s, "build_s": build_s,
                "active_particles_after": int(np.asarray(out.active).sum() / e),
                "neighbor_overflow": int(np.asarray(out.neighbor_overflow).max()),
            })
            if args.breakdown and not any("stages_ms" in c for c in cells):
                console.print("[dim]timing the stages of one substep[/dim]")
                cells[-1]["stages_ms"] = stage_times(sim, states, start, args.repeats)
            if args.profile and not any("profile" in c for c in cells):
                console.print(f"[dim]tracing one move into {args.profile}[/dim]")
                prof = profile_move(step, states, targets, args.profile, args.profile_top)
                cells[-1]["profile"] = prof
                print_profile(console, prof, cfg.substeps)
            out = states = None  # free the batch before the next cell
            if args.json:  # keep what is measured if a later, larger cell runs out of time
                write_json(args.json, _result(info, args, cells, partial=True))
    return _result(info, args, cells, partial=False)


def _command_buffers_off() -> None:
    """XLA on GPUs replays groups of kernels as CUDA graphs ("command buffers"), which a trace
    shows as one event each, with no source line. Off before JAX starts its back end."""
    import os
    import sys

    flag = "--xla_gpu_enable_command_buffer="
    if flag not in os.environ.get("XLA_FLAGS", ""):
        bridge = sys.modules.get("jax._src.xla_bridge")  # XLA_FLAGS is read when a back end starts
        if bridge is not None and bridge.backends_are_initialized():
            print("warning: a JAX back end is already running; command buffers may stay on for the profile",
                  file=sys.stderr)
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()


def profile_move(step, states, targets, log_dir: str, top: int) -> dict:
    """Kernel time of one move (ms), by source line and by kernel (see kernel_profile)."""
    import jax

    from diwbench.bench.kernel_profile import kernel_profile

    compiled = step.lower(states, targets).compile()
    return kernel_profile(compiled, lambda: jax.block_until_ready(compiled(states, targets)), log_dir,
                          calls=3, top=top)


def print_profile(console, prof: dict, substeps: int) -> None:
    """The by-source table of a kernel profile, in ms per move and per substep."""
    from rich.table import Table

    table = Table(title=f"kernel time by source line: {prof['kernel_ms_per_call']:.2f} ms per move "
                        f"({prof['events_from']} events)")
    for col in ("source", "ms/move", "ms/substep", "share", "launches"):
        table.add_column(col, justify="left" if col == "source" else "right")
    for row in prof["by_source"]:
        table.add_row(row["source"], f"{row['ms']:.3f}", f"{row['ms'] / substeps:.3f}",
                      f"{100 * row['share']:.1f}%", str(row["launches"]))
    console.print(table)


def stage_times(sim, states, tip, repeats: int) -> dict:
    """Median ms of each stage of `Simulator.substep` for a batch of states (vmapped), dt 0.02 s."""
    import jax
    import jax.numpy as jnp

    from diwbench.sim import collision, emitter, neighbors, pbf
    from diwbench.sim import heightfield as hf

    cfg = sim.config
    tip = jnp.asarray(tip)
    dt = 0.02
    model = sim.mjx_model.tree_replace({"opt.timestep": jnp.asarray(dt)})

    def cand(st):
        grid = neighbors.grid_candidates(st.positions, st.active, cfg)[0]
        return neighbors.compact_candidates(st.positions, grid, cfg)[0]

    stages = {
        "bake": lambda st: sim._bake(st.positions, st.velocities, st.active, st.age, st.heightfield, tip)[0],
        # once per move (spreads_per_move = 1), by the whole move: 0.315 mm at 1 mm/s
        "spread_once_per_move": lambda st: hf.spread(st.heightfield, jnp.asarray(0.315), cfg),
        "plow": lambda st: hf.plow(st.heightfield, tip, cfg),
        "emit": lambda st: emitter.emit(st.key, st.positions, st.velocities, st.active, st.age, st.emit_carry,
                                        st.emit_slot, tip, 0.12, dt, cfg)[0],
        "mjx_step": lambda st: sim._mjx_step(model, st.data.replace(mocap_pos=tip[None])).qpos,
        "neighbor_grid_and_compaction": cand,
        "pbf_projection_incl_grid": lambda st: pbf.project_density(st.positions, st.active, cand(st), tip, st.heightfield, cfg),
        "collisions": lambda st: collision.project_all(
            collision.plate_friction(st.positions, st.positions, st.positions, st.heightfield, cfg), tip, st.heightfield, cfg)[0],
        "deposit_splat": lambda st: sim.deposit(st),
    }
    out = {}
    for name, fn in stages.items():
        f = jax.jit(jax.vmap(fn))
        jax.block_until_ready(f(states))
        out[name] = 1e3 * time_call(lambda: jax.block_until_ready(f(states)), repeats)
    return out


def _result(info, args, cells, partial: bool) -> dict:
    from diwbench.sim.config import SimConfig

    return {
        "benchmark": "sim", **info, "bed_cells": args.bed_cells, "substeps_per_move": SimConfig().substeps,
        "pipeline": args.pipeline, "partial": partial, "cells": cells,
        **({"xla_gpu_command_buffers": "off (--profile)"} if args.profile else {}),
    }
