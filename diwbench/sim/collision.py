"""Hard constraints on particle positions: the plate and the deposited heightfield as lower
bounds, the bed's side walls, and the nozzle as the inequality (p - q_c) . n_c >= r (the DIW-RL
paper's form, with q_c the closest point on the nozzle surface and n_c its outward normal).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from diwbench.sim import heightfield as hf
from diwbench.sim.config import SimConfig
from diwbench.sim.nozzle import nozzle_radius_at, nozzle_sdf


def project_surface(x, heightfield, config: SimConfig):
    """Lift particles (P, 3) to z >= h(x, y) + r and keep them inside the bed's walls.
    Returns (x, touching (P,) bool: resting on the plate or deposit)."""
    r = config.particle_radius_mm
    lo, hi = r, config.bed_size_mm - r
    xy = jnp.clip(x[:, :2], lo, hi)
    floor = hf.sample(heightfield, xy, config.cell_mm) + r
    z = jnp.clip(x[:, 2], floor, config.max_height_mm)
    touching = x[:, 2] <= floor + 0.05 * r
    return jnp.concatenate([xy, z[:, None]], axis=1), touching


def plate_friction(x, x_old, x_pred, heightfield, config: SimConfig):
    """Coulomb friction of particles on the plate and deposit, position-based: a particle the
    surface held up by a depth d this substep (it was predicted d below its floor) loses up to
    mu * d of its sideways displacement, mu = material.plate_friction. Only resting particles
    are held, and no more than friction allows, so density corrections still spread a pile."""
    r = config.particle_radius_mm
    floor = hf.sample(heightfield, jnp.clip(x[:, :2], r, config.bed_size_mm - r), config.cell_mm) + r
    depth = jnp.maximum(floor - x_pred[:, 2], 0.0)
    resting = x[:, 2] <= floor + 0.05 * r
    slide = x[:, :2] - x_old[:, :2]
    norm = jnp.sqrt(jnp.sum(slide * slide, axis=1) + 1e-20)
    keep = jnp.where(resting, jnp.maximum(0.0, 1.0 - config.material.plate_friction * depth / norm), 1.0)
    return x.at[:, :2].set(x_old[:, :2] + keep[:, None] * slide)


def project_nozzle(x, tip, config: SimConfig):
    """Push particles out of the nozzle to a clearance r along the nozzle's outward normal."""
    sdf, n = nozzle_sdf(x, tip, config.nozzle)
    push = jnp.maximum(config.particle_radius_mm - sdf, 0.0)
    return x + push[:, None] * n


def project_nozzle_radial(x, tip, config: SimConfig):
    """Where a particle is trapped between the nozzle's tip face and the deposit, the way out is
    sideways: move it radially to a clearance r outside the wall at its own height."""
    r = config.particle_radius_mm
    sdf, _ = nozzle_sdf(x, tip, config.nozzle)
    rel = x[:, :2] - tip[:2]
    rho = jnp.sqrt(jnp.sum(rel * rel, axis=1) + 1e-20)
    unit = jnp.where(rho[:, None] > 1e-9, rel / rho[:, None], jnp.array([1.0, 0.0]))
    zp = x[:, 2] - tip[2]
    # Outside the wall by r, measured along the wall's normal (the taper tilts it).
    k = config.nozzle.taper
    need = nozzle_radius_at(zp + r, config.nozzle) + r * jnp.sqrt(1.0 + k * k)
    inside = sdf < r * (1.0 - 1e-3)
    new_xy = jnp.where(inside[:, None], tip[:2] + unit * jnp.maximum(rho, need)[:, None], x[:, :2])
    return jnp.concatenate([new_xy, x[:, 2:3]], axis=1)


def project_all(x, tip, heightfield, config: SimConfig, exit_iterations: int = 6):
    """All constraints, ending with both holding: surface, then the nozzle along its normal;
    then, for particles the surface pushed back into the nozzle (trapped between the tip and a
    deposit), radial exits alternated with the surface. Each lift next to the tapered wall
    costs at most taper * lift of clearance, so the alternation converges geometrically."""
    x, _ = project_surface(x, heightfield, config)
    x = project_nozzle(x, tip, config)
    x, touching = project_surface(x, heightfield, config)

    # A loop, not an unrolled chain: XLA fused the unrolled chain into one expression and
    # recomputed its shared terms (7.6 ms against 0.9 ms for 4 x 256 particles on the CPU).
    def exit_once(_, carry):
        x, _ = carry
        return project_surface(project_nozzle_radial(x, tip, config), heightfield, config)

    return jax.lax.fori_loop(0, exit_iterations, exit_once, (x, touching))
