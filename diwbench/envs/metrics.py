"""Evaluation metrics of Piovarci et al. 2022: average offset (mm) and infill height std.

C is the deposit coverage (0/1), T the filled target (0/1), both (R, R); `pixel_area` is the
area of one pixel in mm^2 and `outline_length_mm` the target's outline length l in mm:

    under = area((1-C)*T) / l,  over = area(C*(1-T)) / l,  O = under + over   (all mm)

Pure JAX, jit / vmap safe.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from diwbench.envs.reward import _check_positive, _same_shape, height_std_mm


def average_offset(
    C: jax.Array, T: jax.Array, outline_length_mm: float, pixel_area: float
) -> dict[str, jax.Array]:
    """Average offset O and its parts, mm: {"average_offset_mm", "under_mm", "over_mm"}.

    under_mm: missing target area per outline length; over_mm: excess area per outline length.
    """
    _same_shape(C=C, T=T)
    _check_positive("outline_length_mm", outline_length_mm)
    _check_positive("pixel_area", pixel_area)
    C = jnp.asarray(C, jnp.float32)
    T = jnp.asarray(T, jnp.float32)
    scale = jnp.float32(pixel_area) / jnp.asarray(outline_length_mm, jnp.float32)
    under = jnp.sum((1.0 - C) * T) * scale
    over = jnp.sum(C * (1.0 - T)) * scale
    return {"average_offset_mm": under + over, "under_mm": under, "over_mm": over}


def height_std_um(heightmap: jax.Array, C: jax.Array, T: jax.Array) -> jax.Array:
    """Infill height std in micrometres: 1000 * std of heightmap (mm) over C*T pixels (ddof=0)."""
    return 1000.0 * height_std_mm(heightmap, C, T)
