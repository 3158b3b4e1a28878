"""The environments' reward, after Piovarci et al. 2022: the whole-bed score and the three
reward forms built on it. Pure JAX, jit / vmap safe.

C is the deposit coverage (heightmap > threshold, 0/1), T the filled target (0/1), both (R, R).
Areas are pixel counts times `pixel_area` (mm^2), so scores are in mm^2:

    outline:  S = area(C*T) - area(C*(1-T))
    infill:   S = area(C*T) - area(C*(1-T)) - std_weight * std(heights on C*T pixels)

and the dense reward of a step is r_{t+1} = S_{t+1} - S_t, so the rewards of an episode sum to
S_final - S_initial. That is the `privileged` reward form (`REWARD_FORMS`): it sees the whole
bed, and with it every later motion of the material. The `immediate` form scores only the bed
the camera's view covers after the step (`view_window`), so material that moves after the view
has passed it is never scored; the `delayed` form pays the episode's whole score once, at its
end. See docs/observation_reward.md.
"""

from __future__ import annotations

import numbers

import jax
import jax.numpy as jnp

DEFAULT_STD_WEIGHT = 1.0
"""Default weight (mm^2 per mm of height std) of the infill height-std term: the paper's
unweighted sum. With areas in mm^2 this term is small; envs may pass a larger std_weight."""


REWARD_FORMS = ("privileged", "immediate", "delayed")
"""The reward forms of the print envs (their `reward` option, a task spec's `reward` key):
  privileged: r = (S(D_t+1) - S(D_t)) / a, S the whole-bed score of the deposit D (heightfield
    plus the particles still in flight), a one step's bead area (the default);
  immediate: r = (S_W(D_t+1) - S_W(D_t)) / a over the bed pixels W inside the camera's view
    after the step (`view_window`), what the camera sees now; material that moves later,
    outside the view, is not scored;
  delayed: r = S(D_T) / a at the episode's last step T (the path's end, or the episode_limit-th
    step if that comes first), 0 at every other step: the episode's total, paid once."""


def check_reward_form(value) -> str:
    """`value` if it names a reward form (`REWARD_FORMS`); ValueError naming the key otherwise."""
    if not isinstance(value, str) or value not in REWARD_FORMS:
        raise ValueError(f"reward must be one of {list(REWARD_FORMS)}, got {value!r}")
    return value


def view_window(resolution: int, bed_size_mm: float, centre_xy, heading_rad, view_mm: float) -> jax.Array:
    """(R, R) float32 0/1: the bed pixels whose centres lie in the square view of side `view_mm`
    (mm) centred on `centre_xy` (2,) mm and turned by `heading_rad` (the in-situ view's frame,
    diwbench.envs.observation), edges included; R = `resolution`, bed [0, bed_size_mm]^2.
    centre_xy and heading_rad may be traced; the rest is static."""
    _check_positive("bed_size_mm", bed_size_mm)
    _check_positive("view_mm", view_mm)
    px = float(bed_size_mm) / int(resolution)
    c = (jnp.arange(int(resolution), dtype=jnp.float32) + 0.5) * jnp.float32(px)
    dx = c[None, :] - jnp.asarray(centre_xy, jnp.float32)[0]  # columns: x
    dy = c[:, None] - jnp.asarray(centre_xy, jnp.float32)[1]  # rows: y
    h = jnp.asarray(heading_rad, jnp.float32)
    u = dx * jnp.cos(h) + dy * jnp.sin(h)  # along the heading
    v = -dx * jnp.sin(h) + dy * jnp.cos(h)  # left of it
    half = 0.5 * float(view_mm)
    return ((jnp.abs(u) <= half) & (jnp.abs(v) <= half)).astype(jnp.float32)


def _same_shape(**arrays) -> None:
    shapes = {name: jnp.shape(a) for name, a in arrays.items()}
    if len(set(shapes.values())) != 1:
        raise ValueError(f"{', '.join(shapes)} must have the same shape, got {shapes}")
    for name, shape in shapes.items():
        if len(shape) != 2:
            raise ValueError(f"{name} must be a 2-D (R, R) bed image, got shape {shape}")


def _check_positive(name: str, value) -> None:
    """Reject non-positive concrete numbers; traced values pass unchecked."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool) and not value > 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")


def pixel_area_mm2(bed_size_mm: float, resolution: int) -> float:
    """Area (mm^2) of one bed pixel: (bed_size_mm / resolution)^2."""
    _check_positive("bed_size_mm", bed_size_mm)
    if (isinstance(resolution, bool) or not isinstance(resolution, numbers.Integral)
            or resolution < 1):
        raise ValueError(f"resolution must be an integer >= 1, got {resolution!r}")
    return (float(bed_size_mm) / int(resolution)) ** 2


def coverage(heightmap: jax.Array, threshold_mm: float) -> jax.Array:
    """Deposit coverage C = (heightmap > threshold_mm) as float32 0/1, same shape (mm input)."""
    return (jnp.asarray(heightmap) > threshold_mm).astype(jnp.float32)


def height_std_mm(heightmap: jax.Array, C: jax.Array, T: jax.Array) -> jax.Array:
    """Population std (ddof=0, mm) of the heightmap over pixels where C*T = 1; 0 if none."""
    _same_shape(heightmap=heightmap, C=C, T=T)
    h = jnp.asarray(heightmap, jnp.float32)
    m = jnp.asarray(C, jnp.float32) * jnp.asarray(T, jnp.float32)
    n = jnp.maximum(jnp.sum(m), 1.0)
    mean = jnp.sum(m * h) / n
    var = jnp.sum(m * jnp.square(h - mean)) / n
    return jnp.sqrt(var)


def outline_score(C: jax.Array, T: jax.Array, pixel_area: float) -> jax.Array:
    """Outline score area(C*T) - area(C*(1-T)), mm^2, float32 scalar."""
    _same_shape(C=C, T=T)
    _check_positive("pixel_area", pixel_area)
    C = jnp.asarray(C, jnp.float32)
    T = jnp.asarray(T, jnp.float32)
    return (jnp.sum(C * T) - jnp.sum(C * (1.0 - T))) * jnp.float32(pixel_area)


def infill_score(
    C: jax.Array,
    T: jax.Array,
    heightmap: jax.Array,
    pixel_area: float,
    *,
    std_weight: float = DEFAULT_STD_WEIGHT,
) -> jax.Array:
    """Infill score: outline_score - std_weight * height_std_mm(heightmap, C, T), float32 scalar.

    std_weight is in mm^2 per mm, so the score stays in mm^2.
    """
    std = height_std_mm(heightmap, C, T)
    return outline_score(C, T, pixel_area) - jnp.float32(std_weight) * std


def dense_reward(prev_score: jax.Array, new_score: jax.Array) -> jax.Array:
    """Dense step reward new_score - prev_score (mm^2); telescopes to final - initial score."""
    return jnp.asarray(new_score, jnp.float32) - jnp.asarray(prev_score, jnp.float32)
