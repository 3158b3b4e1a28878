"""The emitter: a rectangle at the nozzle tip that releases particles into free pool slots.

As in the DIW-RL paper, floor(n_dot dt) particles leave per substep and the fraction is carried
to the next substep; here n_dot = Q / s^3 for the flow command Q (mm^3/s, the paper's
"pressure" P in our units), and the particles leave downwards at the mean exit speed Q / A of
the rectangle's area A (the paper writes the exit velocity as (0, 0, -2P) in its own units).
Emission never drops volume: what does not fit this substep (more than max_emit_per_substep, or
no free slot) stays in the carry.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from diwbench.sim.config import SimConfig


def slot_pattern(config: SimConfig) -> np.ndarray:
    """Emission spots (S, 2) mm relative to the nozzle axis: the bore's square lattice of spacing
    s, visited in a fixed low-discrepancy order so consecutive particles land apart."""
    s = config.spacing_mm
    side = max(1, int(math.floor(config.nozzle.bore_diameter_mm / s)))
    coords = (np.arange(side) - (side - 1) / 2.0) * s
    grid = np.stack(np.meshgrid(coords, coords, indexing="xy"), axis=-1).reshape(-1, 2)
    order = np.argsort(np.array([_van_der_corput(i) for i in range(len(grid))]))
    return grid[order].astype(np.float32)


def emitter_area_mm2(config: SimConfig) -> float:
    side = max(1, int(math.floor(config.nozzle.bore_diameter_mm / config.spacing_mm)))
    return (side * config.spacing_mm) ** 2


def _van_der_corput(i: int, base: int = 2) -> float:
    v, denom = 0.0, 1.0
    while i:
        i, rem = divmod(i, base)
        denom *= base
        v += rem / denom
    return v


def emit(key, x, v, active, age, carry, next_slot, tip, flow, dt, config: SimConfig):
    """Release new particles below the tip. x, v: (P, 3); active: (P,) bool; age (P,) s;
    carry: particles owed (float); next_slot: int32 index into the slot pattern; tip (3,) mm;
    flow Q (mm^3/s); dt (s). Returns (x, v, active, age, carry, next_slot, n_emitted)."""
    p = x.shape[0]
    pattern = jnp.asarray(slot_pattern(config))
    n_slots = pattern.shape[0]
    owed = carry + jnp.maximum(flow, 0.0) * dt / config.particle_volume_mm3
    free = ~active
    n_free = jnp.sum(free.astype(jnp.int32))
    n = jnp.minimum(jnp.floor(owed).astype(jnp.int32), jnp.minimum(config.max_emit_per_substep, n_free))
    rank = jnp.cumsum(free.astype(jnp.int32)) - 1  # order of each free slot
    chosen = free & (rank < n)
    spot = (next_slot + rank) % n_slots
    jitter = 0.05 * config.spacing_mm * jax.random.uniform(key, (p, 2), minval=-1.0, maxval=1.0)
    xy = tip[:2] + pattern[spot] + jitter
    z = tip[2] - config.particle_radius_mm - 1e-4  # just clear of the tip face
    new_x = jnp.concatenate([xy, jnp.broadcast_to(z, (p,))[:, None]], axis=1)
    exit_speed = jnp.maximum(flow, 0.0) / emitter_area_mm2(config)
    new_v = jnp.zeros((p, 3), x.dtype).at[:, 2].set(-exit_speed)
    x = jnp.where(chosen[:, None], new_x, x)
    v = jnp.where(chosen[:, None], new_v, v)
    age = jnp.where(chosen, 0.0, age)
    active = active | chosen
    return x, v, active, age, owed - n, (next_slot + n) % n_slots, n
