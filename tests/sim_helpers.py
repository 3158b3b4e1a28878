"""Shared small simulators for the simulator tests (CPU-sized: a 6 mm bed, 256 particles)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from diwbench.sim.config import SimConfig
from diwbench.sim.printing import MoveTable, run_moves
from diwbench.sim.printing import line_table as printing_line_table
from diwbench.sim.simulator import Simulator

SMALL = SimConfig(pool_size=256, bed_size_mm=6.0, bed_cells=160)


@functools.lru_cache(maxsize=None)
def small_sim(**overrides) -> Simulator:
    return Simulator(SMALL.replace(**overrides) if overrides else SMALL)


def line_table(sim: Simulator, start, end, feed, flow, settle_s=0.0) -> MoveTable:
    """Print the line start -> end at `feed` and `flow`, lift 1 mm, settle for `settle_s`."""
    return printing_line_table(sim.config, start, end, feed, flow, settle_s)


def print_line(sim: Simulator, start, end, feed, flow, settle_s=0.0, seed=0):
    state = jax.jit(sim.init)(jax.random.PRNGKey(seed), jnp.array([*start, sim.config.print_height_mm]))
    return run_moves(sim, state, line_table(sim, start, end, feed, flow, settle_s), chunk=8)
