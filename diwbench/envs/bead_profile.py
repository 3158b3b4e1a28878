"""The bead read across the planned path behind the nozzle, from the in-situ view.

A band fixed behind the nozzle holds the bead only where the path runs straight; on a turn the
bead curves out of it. `bead_profile` reads the view across the path itself, at D distances
behind the nozzle (every PROFILE_STEP_MM from the masked centre's edge to the view's edge,
1.75 mm): at arc s - d the view's deposit channel is sampled bilinearly along the path's normal,
within `band_mm` of the path, at the view's pixel spacing, and the samples are summed x spacing.
On a coverage channel (0/1) that is the bead's width there (mm); on a height channel (height /
height scale) x height scale, its cross-section (mm^2).

Where the path comes back beside material it laid earlier (a hairpin, a thin wall printed out
and back) the band holds that material as well, and the read-out is no longer this bead's:
`overlapped_points` finds those points from the planned path alone.

It reads only the view and the planned path, which a controller on a printer has (the path is
its plan, the view's third channel shows it): the env's `observe_bead` adds it to the
observation, `studies.flow_probe --along path` regresses the flow on it. Our own code, since
it is one small gather per env and step inside the jitted env step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from diwbench.envs import route as route_lib
from diwbench.envs.observation import MASK_FRACTION, VIEW_MM, VIEW_PIXELS, mask_bounds

PROFILE_STEP_MM = 0.125  # spacing of the read-out along the path behind the nozzle (mm)
PIXEL_MM = VIEW_MM / VIEW_PIXELS


def profile_distances_mm() -> np.ndarray:
    """(D,) = (12,) arc distances (mm) behind the nozzle that `bead_profile` reads at."""
    lo, hi = mask_bounds(VIEW_PIXELS, MASK_FRACTION)
    mask_half_mm = (hi - lo) / 2 * PIXEL_MM
    return np.arange(mask_half_mm + PROFILE_STEP_MM / 2, VIEW_MM / 2, PROFILE_STEP_MM, dtype=np.float32)


def bead_profile(channel: jax.Array, route, s, nozzle_xy: jax.Array, heading_rad, *, band_mm: float = 0.5,
                 threshold: float | None = None, scale: float = 1.0) -> jax.Array:
    """(D,) the bead across the path at `profile_distances_mm` behind the nozzle (module doc).

    channel: the view's deposit channel (84, 84), rows v (left of travel), columns u (along
    travel). route: one route (`route.take`); s: the nozzle's arc length on it (mm);
    nozzle_xy: (2,) mm, the view's centre; heading_rad: the view's turn (its +u, rad), as the
    env computed it for the view. threshold: if given, samples count as 1 above it
    (a width from a height channel). scale: multiplies the sum (1: width in mm; the height
    scale: cross-section in mm^2). One env; vmap for a batch.
    """
    half = int(round(float(band_mm) / PIXEL_MM))
    across = jnp.asarray(np.arange(-half, half + 1, dtype=np.float32) * PIXEL_MM)  # (W,)
    behind = jnp.asarray(profile_distances_mm())  # (D,)
    cos_h, sin_h = jnp.cos(heading_rad), jnp.sin(heading_rad)
    points, dirs = jax.vmap(lambda d: route_lib.point_at(route, s - d))(behind)  # (D, 2) each
    normals = jnp.stack([-dirs[:, 1], dirs[:, 0]], axis=-1)
    rel = points[:, None, :] + across[None, :, None] * normals[:, None, :] - nozzle_xy  # (D, W, 2)
    u = rel[..., 0] * cos_h + rel[..., 1] * sin_h
    v = -rel[..., 0] * sin_h + rel[..., 1] * cos_h
    coords = [v / PIXEL_MM + VIEW_PIXELS / 2 - 0.5, u / PIXEL_MM + VIEW_PIXELS / 2 - 0.5]
    values = jax.scipy.ndimage.map_coordinates(channel, coords, order=1, mode="constant", cval=0.0)
    if threshold is not None:
        values = (values > threshold).astype(jnp.float32)
    return jnp.sum(values, axis=-1) * (PIXEL_MM * scale)


def overlapped_points(route, s, *, band_mm: float = 0.5, bead_width_mm: float) -> jax.Array:
    """(D,) bool: the `profile_distances_mm` points behind arc s whose band (+-band_mm across
    the path) may hold material the route laid earlier, i.e. whose clearance to the route
    printed before them (`route.clearance_to_earlier_print`) is under band_mm + bead_width_mm.
    The stretch of 2 x that reach just laid leading to each point is not "earlier", so straight
    runs and turns up to about 120 degrees are not flagged. From the plan only; one env."""
    reach = float(band_mm) + float(bead_width_mm)
    behind = jnp.asarray(profile_distances_mm())
    clearance = jax.vmap(lambda d: route_lib.clearance_to_earlier_print(route, s - d, 2.0 * reach))(behind)
    return clearance < reach
