"""The in-situ view re-rendered from a replay's deposit under camera effects, without replaying.

The camera does not change the ink: a replay's deposit (kept around the nozzle at every step,
`ColumnResult.crops`) rendered by the env's own view (`diwbench.envs.observation.insitu_view`)
at the nozzle plus a camera offset, then read through a gain and bias, is the view the env
would give with those camera effects on. The render is differentiable in the camera's
parameters, so the camera effects are fitted by least squares with its Jacobian
(`diwbench.mismatch.fit`). A coverage view thresholds the height, whose derivative is zero
almost everywhere; its Jacobian is taken through a smooth step (a logistic of width
SMOOTH_FRACTION of the threshold) instead, the residual itself through the exact view.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from diwbench.envs.observation import insitu_view

SMOOTH_FRACTION = 0.25
"""Width of the smooth step standing in for the coverage threshold in the Jacobian, as a fraction
of the threshold."""
_HEIGHT_RANGE_MM = 20.0  # heights rendered as height / this, unclipped for any deposit


def render(env, crops, origins, nozzle_xy, heading, camera, smooth: bool = False):
    """Views (T, 84, 84) of the deposit channel from crops (T, W, W) mm with origins (T, 2)
    cells, nozzle positions (T, 2) mm and headings (T,) rad, under camera (4,): offset x, y
    (mm), gain, bias. Rounded to 1/255 as a log stores views, unless `smooth` (the Jacobian's
    differentiable stand-in). Traceable; jit it through `render_fn`."""
    cfg = env.sim.config
    W = crops.shape[-1]
    zeros = jnp.zeros((W, W), jnp.float32)
    coverage = env.deposit_view == "coverage"

    def one(crop, origin, xy, h):
        centre = xy + camera[:2] - origin.astype(jnp.float32) * cfg.cell_mm
        if coverage and smooth:
            raw = insitu_view(crop, zeros, zeros, centre, h, bed_size_mm=W * cfg.cell_mm,
                              height_scale_mm=_HEIGHT_RANGE_MM)[..., 0] * _HEIGHT_RANGE_MM
            thr = env.coverage_threshold_mm
            ch = jax.nn.sigmoid((raw - thr) / (SMOOTH_FRACTION * thr)) * (raw > 0)
        else:
            ch = insitu_view(crop, zeros, zeros, centre, h, bed_size_mm=W * cfg.cell_mm,
                             height_threshold_mm=env.coverage_threshold_mm if coverage else None,
                             height_scale_mm=env.height_scale_mm)[..., 0]
        return ch

    views = jax.vmap(one)(crops, origins, nozzle_xy, heading)
    keep = _keep_mask(views.shape[-1])
    out = jnp.where(keep, camera[2] * views + camera[3], views)
    if smooth:
        return out
    return jnp.round(jnp.clip(out, 0.0, 1.0) * 255.0) / 255.0


def _keep_mask(pixels: int) -> np.ndarray:
    """(P, P) bool: the view outside the nozzle's mask (a constant, numpy)."""
    from diwbench.envs.observation import MASK_FRACTION, mask_bounds

    lo, hi = mask_bounds(pixels, MASK_FRACTION)
    keep = np.ones((pixels, pixels), bool)
    keep[lo:hi, lo:hi] = False
    return keep


@functools.lru_cache(maxsize=8)
def render_fn(env, smooth: bool):
    """jit(render) for `env` (cached)."""
    return jax.jit(functools.partial(render, env, smooth=smooth))
