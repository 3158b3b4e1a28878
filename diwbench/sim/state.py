"""The simulator's state: one pytree per print (vmap it for a batch)."""

from __future__ import annotations

import flax.struct
import jax.numpy as jnp
from mujoco import mjx


@flax.struct.dataclass
class SimState:
    """State of one print. P = pool size, n = bed cells.

    data: the MJX data; particle i's position (mm) is data.qpos[3i:3i+3], velocity (mm/s)
      data.qvel[3i:3i+3]; the nozzle tip is data.mocap_pos[0].
    active: (P,) bool, slot holds a free-flowing particle.
    age: (P,) s since the particle left the nozzle.
    heightfield: (n, n) mm, the settled deposit, indexed [iy, ix].
    nozzle_pos: (3,) mm, the tip centre.  nozzle_speed: () mm/s along the current move.
    emit_carry: () particles owed by the emitter.  emit_slot: () int32 next emitter spot.
    emitted, baked: () int32 totals of particles emitted and baked into the heightfield.
    neighbor_overflow: () int32, the most candidates a grid row ever dropped (0 = none).
    time: () s.  key: PRNG key.
    """

    data: mjx.Data
    active: jnp.ndarray
    age: jnp.ndarray
    heightfield: jnp.ndarray
    nozzle_pos: jnp.ndarray
    nozzle_speed: jnp.ndarray
    emit_carry: jnp.ndarray
    emit_slot: jnp.ndarray
    emitted: jnp.ndarray
    baked: jnp.ndarray
    neighbor_overflow: jnp.ndarray
    time: jnp.ndarray
    key: jnp.ndarray

    @property
    def positions(self) -> jnp.ndarray:
        """(P, 3) particle positions (mm)."""
        return self.data.qpos.reshape(-1, 3)

    @property
    def velocities(self) -> jnp.ndarray:
        """(P, 3) particle velocities (mm/s)."""
        return self.data.qvel.reshape(-1, 3)
