"""The settled deposit as a heightfield over the bed: sampling, baking particles into it, and
thin-film spreading.

Grid: (n, n) float32 heights (mm) indexed [iy, ix]; cell (iy, ix) is centred at
((ix + 0.5) c, (iy + 0.5) c) with c = bed_size / n. Volume = sum(h) * c^2 (mm^3).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from diwbench.sim.config import SimConfig


def sample(heightfield: jnp.ndarray, xy: jnp.ndarray, cell_mm: float) -> jnp.ndarray:
    """Bilinear height (mm) at points xy (..., 2) mm; clamped to the edge cells outside."""
    n = heightfield.shape[0]
    g = xy / cell_mm - 0.5
    g = jnp.clip(g, 0.0, n - 1.0)
    i0 = jnp.clip(jnp.floor(g).astype(jnp.int32), 0, n - 2)
    f = g - i0
    ix, iy = i0[..., 0], i0[..., 1]
    fx, fy = f[..., 0], f[..., 1]
    h00 = heightfield[iy, ix]
    h01 = heightfield[iy, ix + 1]
    h10 = heightfield[iy + 1, ix]
    h11 = heightfield[iy + 1, ix + 1]
    return (h00 * (1 - fx) + h01 * fx) * (1 - fy) + (h10 * (1 - fx) + h11 * fx) * fy


def splat_radius_cells(config: SimConfig) -> int:
    """Half-width (cells) of the stencil a baked particle spreads its volume over."""
    return max(1, int(math.ceil(config.spacing_mm / config.cell_mm)))


def splat(heightfield: jnp.ndarray, xy: jnp.ndarray, weight: jnp.ndarray, config: SimConfig):
    """Add `weight` particle volumes at each point xy (K, 2) mm as a separable tent of half-width
    s = 2r (a column of the particle's own height s). Weights inside the bed are normalised to
    sum to 1, so each particle adds exactly weight * s^3 mm^3 (volume is conserved at edges).
    """
    n = heightfield.shape[0]
    c = config.cell_mm
    m = splat_radius_cells(config)
    offs = jnp.arange(-m, m + 1, dtype=jnp.int32)
    centre = jnp.floor(xy / c).astype(jnp.int32)  # (K, 2)
    ix = centre[:, 0:1] + offs[None, :]  # (K, S)
    iy = centre[:, 1:2] + offs[None, :]
    wx = jnp.maximum(0.0, 1.0 - jnp.abs((ix + 0.5) * c - xy[:, 0:1]) / config.spacing_mm)
    wy = jnp.maximum(0.0, 1.0 - jnp.abs((iy + 0.5) * c - xy[:, 1:2]) / config.spacing_mm)
    wx = jnp.where((ix >= 0) & (ix < n), wx, 0.0)
    wy = jnp.where((iy >= 0) & (iy < n), wy, 0.0)
    w2 = wy[:, :, None] * wx[:, None, :]  # (K, S, S)
    w2 = w2 / jnp.maximum(jnp.sum(w2, axis=(1, 2), keepdims=True), 1e-12)
    dh = w2 * (weight * config.particle_volume_mm3 / (c * c))[:, None, None]
    iyy = jnp.broadcast_to(jnp.clip(iy, 0, n - 1)[:, :, None], dh.shape)
    ixx = jnp.broadcast_to(jnp.clip(ix, 0, n - 1)[:, None, :], dh.shape)
    return heightfield.at[iyy.ravel(), ixx.ravel()].add(dh.ravel())


def spread(heightfield: jnp.ndarray, dt: jnp.ndarray, config: SimConfig) -> jnp.ndarray:
    """Advance the film by dt (s) with the gravity-driven thin-film (lubrication) equation and a
    Bingham yield stress,

        dh/dt = div( h^3 / (3 mu) * rho g grad h * max(0, 1 - tau_y / (rho g h |grad h|)) ),

    in flux form with zero flux through the bed's edges, so volume is conserved exactly (up to
    rounding). The film is stepped on a grid `spread_coarsening` (f) times coarser than the
    heightfield (block means); each cell is then its block's new mean plus its old detail
    (cell minus block mean), the detail scaled down where the block lost material and relaxed
    at the fine grid's rate for sub-block modes (see the code), so every block keeps exactly
    its coarse volume and no cell goes negative. Why: explicit steps are limited to
    dt_i <= c^2 / (4 D_max), so a grid f times coarser needs f^2 fewer steps of f^2 fewer
    cells; spreading the whole bed had been the costliest part of a control step.

    Explicit steps are sub-cycled: as many as the stability limit needs for the film's current
    largest diffusivity D_max = rho g h_max^3 / (3 mu), at most `max_spread_iterations` (a
    `while_loop`: under vmap the batch runs the largest count). If that bound binds, each
    face's diffusivity is capped at the limit, which keeps h >= 0 and only slows the runniest
    films (see docs).
    """
    if config.max_spread_iterations == 0:
        return heightfield
    f = config.spread_coarsening
    if f == 1:
        return _film_steps(heightfield, dt, config.cell_mm, config)
    n = heightfield.shape[0]
    m = n // f
    blocks = heightfield.reshape(m, f, m, f)
    coarse = jnp.mean(blocks, axis=(1, 3))
    new = _film_steps(coarse, dt, f * config.cell_mm, config)
    up = lambda a: a[:, None, :, None]  # noqa: E731 (block value -> its f x f cells)
    # The block's detail (cell minus block mean, zero sum per block) is carried over, scaled
    # down where the block lost material (so no cell goes negative) and relaxed at the rate of
    # the slowest sub-block mode of the fine grid's film law, 4 D / c^2 with D at the block's
    # mean height, where the detail's own slope beats the yield stress.
    detail = blocks - up(coarse)
    keep = jnp.where(new < coarse, new / jnp.maximum(coarse, 1e-30), 1.0)
    mat = config.material
    rho_g = mat.density_g_mm3 * config.gravity_mm_s2
    c = config.cell_mm
    diff = rho_g * coarse**3 / (3.0 * mat.viscosity_pa_s)
    if mat.yield_stress_pa > 0:
        # the fine model's yield test on the block's inner faces: the detail flows if any does
        tau_x = rho_g * 0.5 * (blocks[:, :, :, 1:] + blocks[:, :, :, :-1]) * jnp.abs(jnp.diff(blocks, axis=3)) / c
        tau_y = rho_g * 0.5 * (blocks[:, 1:] + blocks[:, :-1]) * jnp.abs(jnp.diff(blocks, axis=1)) / c
        tau = jnp.maximum(jnp.max(tau_x, axis=(1, 3)), jnp.max(tau_y, axis=(1, 3)))
        yielded = jnp.maximum(0.0, 1.0 - mat.yield_stress_pa / jnp.maximum(tau, 1e-20))
    else:  # a Newtonian ink: the detail always flows (the test above would give exactly 1)
        yielded = 1.0
    relax = jnp.exp(-4.0 * diff * yielded * jnp.maximum(dt, 0.0) / (c * c))
    # = new block mean + scaled detail, written so that a block at rest stays exactly as it was
    out = blocks + up(new - coarse) + detail * up(keep * relax - 1.0)
    return jnp.maximum(out, 0.0).reshape(n, n)


def _film_steps(heightfield: jnp.ndarray, dt: jnp.ndarray, c: float, config: SimConfig) -> jnp.ndarray:
    """The explicit, sub-cycled thin-film steps of `spread` on a grid of cell size c (mm)."""
    mat = config.material
    rho_g = mat.density_g_mm3 * config.gravity_mm_s2
    h_max = jnp.max(heightfield)
    d_max = rho_g * h_max**3 / (3.0 * mat.viscosity_pa_s)
    stable_dt = 0.9 * c * c / (4.0 * jnp.maximum(d_max, 1e-12))
    n_iter = jnp.clip(jnp.ceil(dt / stable_dt), 1, config.max_spread_iterations).astype(jnp.int32)
    n_iter = jnp.where(dt > 0, n_iter, 0)
    dti = dt / jnp.maximum(n_iter, 1)
    d_cap = 0.9 * c * c / (4.0 * jnp.maximum(dti, 1e-12))

    def face_flux(h_a, h_b):
        # flux from a to b across their shared face, volume per unit length per s (mm^2/s)
        hf = 0.5 * (h_a + h_b)
        grad = (h_b - h_a) / c
        diff = jnp.minimum(rho_g * hf**3 / (3.0 * mat.viscosity_pa_s), d_cap)
        tau = rho_g * hf * jnp.abs(grad)
        yield_factor = jnp.maximum(0.0, 1.0 - mat.yield_stress_pa / jnp.maximum(tau, 1e-20))
        return -diff * grad * yield_factor

    def one(_, h):
        fx = face_flux(h[:, :-1], h[:, 1:])  # (n, n-1), from ix to ix+1
        fy = face_flux(h[:-1, :], h[1:, :])  # (n-1, n), from iy to iy+1
        div = (jnp.pad(fx, ((0, 0), (0, 1))) - jnp.pad(fx, ((0, 0), (1, 0)))
               + jnp.pad(fy, ((0, 1), (0, 0))) - jnp.pad(fy, ((1, 0), (0, 0))))
        return jnp.maximum(h - dti * div / c, 0.0)

    return jax.lax.fori_loop(0, n_iter, one, heightfield)


def volume(heightfield: jnp.ndarray, config: SimConfig) -> jnp.ndarray:
    """Heightfield volume (mm^3)."""
    return jnp.sum(heightfield) * config.cell_mm**2


def plow(heightfield: jnp.ndarray, tip: jnp.ndarray, config: SimConfig) -> jnp.ndarray:
    """The nozzle pushes settled material aside: inside the footprint of its tip (radius
    R0 + r) the deposit is cut down to one particle spacing s below the tip (room for the
    material leaving the emitter), and the cut volume is laid on the ring
    just outside (R0 + r to R0 + r + 2s), so volume is conserved. Works on a window around the
    tip, so its cost does not grow with the bed."""
    n = heightfield.shape[0]
    c = config.cell_mm
    r_foot = 0.5 * config.nozzle.tip_outer_diameter_mm + config.particle_radius_mm
    r_ring = r_foot + 2.0 * config.spacing_mm
    half = int(math.ceil(r_ring / c)) + 1
    w = min(2 * half + 1, n)
    ix0 = jnp.clip(jnp.floor(tip[0] / c).astype(jnp.int32) - half, 0, n - w)
    iy0 = jnp.clip(jnp.floor(tip[1] / c).astype(jnp.int32) - half, 0, n - w)
    patch = jax.lax.dynamic_slice(heightfield, (iy0, ix0), (w, w))
    xs = (ix0 + jnp.arange(w) + 0.5) * c - tip[0]
    ys = (iy0 + jnp.arange(w) + 0.5) * c - tip[1]
    rho = jnp.sqrt(ys[:, None] ** 2 + xs[None, :] ** 2)
    cap = jnp.maximum(tip[2] - config.spacing_mm, 0.0)
    foot = rho < r_foot
    cut = jnp.where(foot, jnp.maximum(patch - cap, 0.0), 0.0)
    ring = ((rho >= r_foot) & (rho < r_ring)).astype(patch.dtype)
    patch = patch - cut + ring * (jnp.sum(cut) / jnp.maximum(jnp.sum(ring), 1.0))
    return jax.lax.dynamic_update_slice(heightfield, patch, (iy0, ix0))
