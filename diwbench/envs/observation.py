"""In-situ observation: a rotated, bilinearly sampled view of the bed centred on the nozzle.

Pure JAX (jit / vmap safe, no SciPy). Units mm.

Bed convention: images are (R, R) arrays indexed [iy, ix]; pixel (iy, ix) has its centre at
x = (ix + 0.5) * L / R, y = (iy + 0.5) * L / R, L = `bed_size_mm`; the bed spans [0, L]^2.

View frame: view pixel (row r, column c), P = `pixels`, s = `view_mm` / P, has its centre at
view coordinates u = (c + 0.5 - P/2) * s (along travel) and v = (r + 0.5 - P/2) * s (left of
travel), i.e. at the bed point

    p = nozzle_xy + u * (cos h, sin h) + v * (-sin h, cos h),   h = heading_rad.

So column index increasing is the print direction, row index increasing is 90 degrees
counter-clockwise from it, and the nozzle sits at the view centre (for even P, the corner
shared by the four central pixels). See docs/observation_reward.md.
"""

from __future__ import annotations

import numbers
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

PIXELS_KEY = "pixels/view"
"""Observation-dict key of the view; brax's vision networks take every key starting 'pixels/'."""

STATE_KEY = "state"
"""Observation-dict key of the optional proprioceptive vector (brax `policy_obs_key`)."""

MASK_VALUE = 0.0
"""Value written to all channels of the masked central square (where the nozzle hides the bed)."""

DEFAULT_HEIGHT_SCALE_MM = 1.0
"""Default height (mm) that maps to 1.0 in the height channel (heights clip to [0, 1])."""

CHANNELS = ("height", "target", "path")
"""Channel order of the view's last axis."""

VIEWS = ("bed", "target", "path")
"""The view's channels as the observation ablations name them (PrintEnv's `hide_views`), in
CHANNELS order: "bed" is the deposit channel (coverage or height), "target" the target slice,
"path" the planned print path."""

VIEW_MM = 3.5
"""Side of the environments' in-situ view, mm."""

VIEW_PIXELS = 84
"""Pixels per side of the view."""

MASK_FRACTION = 1.0 / 7.0
"""Side of the masked central square (the nozzle) as a fraction of the view's side."""


def _positive_number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a positive real number (static), got {value!r}")
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return value


def check_hide_views(value: Any) -> tuple[str, ...]:
    """`value`, a list of names from VIEWS, each at most once, as a tuple in VIEWS order (static);
    ValueError naming `hide_views` and the allowed names otherwise."""
    names = list(value) if isinstance(value, (list, tuple)) else None
    if names is None or not all(isinstance(n, str) and n in VIEWS for n in names) or len(set(names)) != len(names):
        raise ValueError(f"hide_views must be a list of view names from {list(VIEWS)}, each at most once "
                         f"(e.g. hide_views=[\"bed\"]; [] hides none), got {value!r} ({type(value).__name__})")
    return tuple(n for n in VIEWS if n in names)


def hide_channels(view: jax.Array, hidden: tuple[str, ...]) -> jax.Array:
    """`view` (..., P, P, 3) with the channels named in `hidden` (static names from VIEWS) set
    to 0 everywhere, the others unchanged; float32."""
    keep = np.array([name not in check_hide_views(hidden) for name in VIEWS])
    return jnp.where(keep, jnp.asarray(view, jnp.float32), jnp.float32(0.0))


def mask_bounds(pixels: int, mask_fraction: float) -> tuple[int, int]:
    """[start, stop) row (and column) range of the masked central square of a pixels-wide view.

    Side m = round(pixels * mask_fraction), start = (pixels - m) // 2; 84 px, 1/7 -> (36, 48).
    """
    if isinstance(pixels, bool) or not isinstance(pixels, numbers.Integral) or pixels < 1:
        raise ValueError(f"pixels must be an integer >= 1, got {pixels!r}")
    if (
        isinstance(mask_fraction, bool)
        or not isinstance(mask_fraction, numbers.Real)
        or not 0.0 <= float(mask_fraction) <= 1.0
    ):
        raise ValueError(f"mask_fraction must be a number in [0, 1], got {mask_fraction!r}")
    side = int(round(int(pixels) * float(mask_fraction)))
    start = (int(pixels) - side) // 2
    return start, start + side


def view_offsets_mm(view_mm: float, pixels: int) -> tuple[np.ndarray, np.ndarray]:
    """View-frame coordinates (u, v) in mm of the view's pixel centres, each (pixels, pixels).

    u grows with the column index (along travel), v with the row index (left of travel).
    """
    view_mm = _positive_number("view_mm", view_mm)
    if isinstance(pixels, bool) or not isinstance(pixels, numbers.Integral) or pixels < 1:
        raise ValueError(f"pixels must be an integer >= 1, got {pixels!r}")
    step = view_mm / pixels
    centres = (np.arange(pixels, dtype=np.float64) + 0.5 - pixels / 2.0) * step
    v, u = np.meshgrid(centres, centres, indexing="ij")
    return u.astype(np.float32), v.astype(np.float32)


def _check_images(heightmap, target, path) -> int:
    shapes = {name: jnp.shape(image) for name, image in
              (("heightmap", heightmap), ("target", target), ("path", path))}
    for name, shape in shapes.items():
        if len(shape) != 2 or shape[0] != shape[1] or shape[0] < 1:
            raise ValueError(f"{name} must be a square 2-D (R, R) bed image, got shape {shape}")
    if len(set(shapes.values())) != 1:
        raise ValueError(f"heightmap, target and path must have the same shape, got {shapes}")
    return int(shapes["heightmap"][0])


def insitu_view(
    heightmap: jax.Array,
    target: jax.Array,
    path: jax.Array,
    nozzle_xy: jax.Array,
    heading_rad: jax.Array,
    *,
    bed_size_mm: float,
    view_mm: float = VIEW_MM,
    pixels: int = VIEW_PIXELS,
    mask_fraction: float = MASK_FRACTION,
    height_threshold_mm: float | jax.Array | None = None,
    height_scale_mm: float = DEFAULT_HEIGHT_SCALE_MM,
) -> jax.Array:
    """The in-situ view of the bed around the nozzle, float32 (pixels, pixels, 3).

    Args:
      heightmap: deposit heights, mm, (R, R) [iy, ix].
      target: filled target slice, 0/1, (R, R).
      path: planned print path, 0/1, (R, R).
      nozzle_xy: nozzle position (x, y) on the bed, mm, shape (2,).
      heading_rad: direction of travel in the bed's x-y plane, rad, scalar; becomes view +x.
      bed_size_mm: bed side L, mm (static).
      view_mm: side of the viewed square, mm (static).
      pixels: view side in pixels (static).
      mask_fraction: side of the masked central square as a fraction of the view (static).
      height_threshold_mm: if given (a number or scalar array, may be traced), the height
        channel is (sampled height > threshold) as 0/1 (outline task); else
        clip(sampled height / height_scale_mm, 0, 1).
      height_scale_mm: height (mm) that maps to 1.0 when not thresholding (static).

    Channels: [height, target, path]. Each is the bed image bilinearly interpolated at the
    view pixel centre (neighbour indices clamped to the image edge inside the bed); sample
    points outside [0, L]^2 read 0. The central mask square reads MASK_VALUE (0) in all channels.
    """
    resolution = _check_images(heightmap, target, path)
    bed_size_mm = _positive_number("bed_size_mm", bed_size_mm)
    height_scale_mm = _positive_number("height_scale_mm", height_scale_mm)
    if height_threshold_mm is not None and (
        isinstance(height_threshold_mm, bool) or jnp.ndim(height_threshold_mm) != 0
    ):
        raise ValueError(
            f"height_threshold_mm must be None or a scalar, got {height_threshold_mm!r}"
        )
    if jnp.shape(nozzle_xy) != (2,):
        raise ValueError(f"nozzle_xy must have shape (2,), got {jnp.shape(nozzle_xy)}")
    if jnp.shape(heading_rad) != ():
        raise ValueError(f"heading_rad must be a scalar, got shape {jnp.shape(heading_rad)}")
    u, v = view_offsets_mm(view_mm, pixels)
    lo, hi = mask_bounds(pixels, mask_fraction)

    nozzle_xy = jnp.asarray(nozzle_xy, jnp.float32)
    heading = jnp.asarray(heading_rad, jnp.float32)
    cos_h, sin_h = jnp.cos(heading), jnp.sin(heading)
    # Bed coordinates (mm) of every view pixel centre, (P, P).
    x = nozzle_xy[0] + u * cos_h - v * sin_h
    y = nozzle_xy[1] + u * sin_h + v * cos_h

    # Continuous pixel coordinates: pixel centre ix sits at fx = ix.
    inv_px = resolution / bed_size_mm
    fx = x * inv_px - 0.5
    fy = y * inv_px - 0.5
    x0 = jnp.floor(fx)
    y0 = jnp.floor(fy)
    wx = fx - x0
    wy = fy - y0
    ix0 = jnp.clip(x0.astype(jnp.int32), 0, resolution - 1)
    iy0 = jnp.clip(y0.astype(jnp.int32), 0, resolution - 1)
    ix1 = jnp.clip(x0.astype(jnp.int32) + 1, 0, resolution - 1)
    iy1 = jnp.clip(y0.astype(jnp.int32) + 1, 0, resolution - 1)
    # One gather of the 4 neighbours per sample: flat indices (P, P, 4).
    idx = jnp.stack([iy0 * resolution + ix0, iy0 * resolution + ix1,
                     iy1 * resolution + ix0, iy1 * resolution + ix1], axis=-1)
    inside = (x >= 0.0) & (x <= bed_size_mm) & (y >= 0.0) & (y <= bed_size_mm)
    keep = np.ones((pixels, pixels), dtype=bool)
    keep[lo:hi, lo:hi] = False
    weights = jnp.stack([(1 - wx) * (1 - wy), wx * (1 - wy), (1 - wx) * wy, wx * wy], axis=-1)
    weights = weights * inside[..., None]  # out of bed -> 0

    def sample(image: jax.Array) -> jax.Array:
        flat = jnp.asarray(image, jnp.float32).reshape(-1)
        corners = flat.at[idx].get(mode="promise_in_bounds")  # indices are clamped above
        return jnp.sum(weights * corners, axis=-1)

    height = sample(heightmap)
    if height_threshold_mm is None:
        height = jnp.clip(height / height_scale_mm, 0.0, 1.0)
    else:
        height = (height > height_threshold_mm).astype(jnp.float32) * inside
    view = jnp.stack([height, sample(target), sample(path)], axis=-1)
    return jnp.where(keep[..., None], view, jnp.float32(MASK_VALUE)).astype(jnp.float32)


def pixels_observation(
    heightmap: jax.Array,
    target: jax.Array,
    path: jax.Array,
    nozzle_xy: jax.Array,
    heading_rad: jax.Array,
    *,
    state: jax.Array | None = None,
    **view_kwargs: Any,
) -> dict[str, jax.Array]:
    """Observation dict for brax's vision PPO: {"pixels/view": (P, P, 3) float32}.

    If `state` (a 1-D float vector) is given it is added under "state"; pass
    `policy_obs_key="state"` / `value_obs_key="state"` to `make_ppo_networks_vision` to feed it
    to the networks. Keyword arguments are those of `insitu_view`.
    """
    obs = {PIXELS_KEY: insitu_view(heightmap, target, path, nozzle_xy, heading_rad, **view_kwargs)}
    if state is not None:
        if jnp.ndim(state) != 1:
            raise ValueError(f"state must be a 1-D vector, got shape {jnp.shape(state)}")
        obs[STATE_KEY] = jnp.asarray(state, jnp.float32)
    return obs
