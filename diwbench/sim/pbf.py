"""Position-based fluids (Macklin & Mueller 2013): the density projection of the particle phase.

Kernels in units of the kernel radius H (q = r / H): poly6 for density, the spiky gradient for
the constraint gradients, with the rest density rho0 taken from a cubic lattice of the particle
spacing s, so C_i = rho_i / rho0 - 1 is dimensionless and 0 for particles packed at spacing s.
The constraint is one-sided below -cohesion (C_i = max(C_i, -cohesion)): free surfaces are not
pulled together, compressed regions are pushed apart.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from diwbench.sim import collision
from diwbench.sim.config import SimConfig

_POLY6 = 315.0 / (64.0 * math.pi)
_SPIKY_GRAD = 45.0 / math.pi


def poly6(q2):
    """Poly6 kernel times H^3 as a function of q^2 = (r/H)^2."""
    return _POLY6 * jnp.maximum(1.0 - q2, 0.0) ** 3


def rest_density(config: SimConfig) -> float:
    """Kernel-sum density (times H^3, unit mass) of a cubic lattice of spacing s, self included."""
    n = int(math.ceil(config.kernel_factor)) + 1
    g = np.arange(-n, n + 1) * (config.spacing_mm / config.kernel_radius_mm)
    q2 = g[:, None, None] ** 2 + g[None, :, None] ** 2 + g[None, None, :] ** 2
    return float(np.sum(_POLY6 * np.maximum(1.0 - q2, 0.0) ** 3))


def _pair_geometry(x, candidates, config: SimConfig):
    """Offsets to candidates in units of H as three (P, M) arrays (x, y, z), their q^2, and
    the valid-pair mask. x: (P, 3) mm.

    One gather of 3-vectors, then struct-of-arrays arithmetic: the (P, M) arrays keep M as
    their fastest axis. Measured on one H100 at 1024 particles x 1024 envs (2026-12-13,
    docs/benchmarks.md): the whole simulator ran 8.66 ms per substep this way, against 10.62
    ms with three per-component gathers and 9.04 ms with (P, M, 3) arithmetic throughout (whose
    transposes and reductions over the axis of 3 XLA ran as kernels of their own).
    """
    inv_h = 1.0 / config.kernel_radius_mm
    p = x.shape[0]
    far = jnp.full((1, 3), -1e6, x.dtype)
    xj = jnp.concatenate([x, far])[candidates]  # (P, M, 3): one gather of 3-vectors
    d = [(x[:, axis, None] - xj[..., axis]) * inv_h for axis in range(3)]  # (P, M) each
    q2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    valid = (q2 < 1.0) & (candidates != jnp.arange(p, dtype=candidates.dtype)[:, None])
    return d, q2, valid


def density(x, candidates, config: SimConfig):
    """Normalised density rho_i / rho0 (P,) from the candidate lists."""
    _, q2, valid = _pair_geometry(x, candidates, config)
    rho = poly6(0.0) + jnp.sum(jnp.where(valid, poly6(q2), 0.0), axis=1)
    return rho / rest_density(config)


def project_density(x, active, candidates, tip, heightfield, config: SimConfig):
    """`pbf_iterations` Jacobi iterations of the density constraint, each followed by the
    surface and nozzle constraints. x: (P, 3) mm predicted positions; returns the new x."""
    h = config.kernel_radius_mm
    rho0 = rest_density(config)
    eps = config.relaxation

    def iteration(x, _):
        d, q2, valid = _pair_geometry(x, candidates, config)
        q = jnp.sqrt(q2 + 1e-12)
        rho = (poly6(0.0) + jnp.sum(jnp.where(valid, poly6(q2), 0.0), axis=1)) / rho0
        c = jnp.maximum(rho - 1.0, -config.cohesion)
        # grad_j C_i in units of 1/H: -(1/rho0) * spiky'(q) * d/|d|, per component (P, M)
        gmag = jnp.where(valid, _SPIKY_GRAD * (1.0 - q) ** 2 / rho0, 0.0)
        scale = -gmag / q
        grad = [scale * da for da in d]  # d C_i / d x_i contributions
        sum_sq = sum(jnp.sum(g, axis=1) ** 2 for g in grad) + jnp.sum(gmag * gmag, axis=1)
        lam = jnp.where(active, -c / (sum_sq + eps), 0.0)
        lam_j = jnp.concatenate([lam, jnp.zeros((1,), lam.dtype)])[candidates]
        pair = lam[:, None] + lam_j
        dx = jnp.stack([jnp.sum(pair * g, axis=1) for g in grad], axis=1) * h  # (P, 3) mm
        x = jnp.where(active[:, None], x + dx, x)
        x_new, _ = collision.project_surface(x, heightfield, config)
        x_new = collision.project_nozzle(x_new, tip, config)
        return jnp.where(active[:, None], x_new, x), None

    x, _ = jax.lax.scan(iteration, x, None, length=config.pbf_iterations)
    return x
