"""A hand-written closed-loop reference: the path planner's plan with the speed set by the bead
width that the in-situ view shows just behind the nozzle.

It measures how much closed-loop gain the outline task offers to a controller that sees only
the observation, so that a learned policy's gain can be put next to it:

    w    = mean over the window's columns of (covered rows x pixel size)       (mm)
    v    = v_planner * (w / w_planned) ** gain                                 (mm/s)
    a    = (action_for(v), offset 0)

The window spans `window_mm` of the view behind the masked centre (the bead laid in the last
one or two 0.315 mm steps), `band_mm` to either side of the path. A wider bead than planned
means more flow than planned, so the nozzle speeds up; a narrower one slows it down. Bead
width grows about as (flow / speed) ** 0.48 in the simulator (diwbench/control/calibration.json), so
gain 0.5 cancels about a third of a slow flow deviation; larger gains overshoot, since the
window sees beads laid at the speeds this law set. The gain was chosen on the train split
(docs/results.md). Outline tasks only (in the infill views the neighbouring lines fill the
band); with the outline's default coverage view (0/1) the channel is used as it is, with a
`deposit_view="height"` view it is thresholded at the env's coverage height first, which gives
the same coverage (both views threshold after sampling).

`integral_policy` is the same measurement with memory: it reads the speed it commanded last
from the observation's "state" vector (the env's `observe_action`) and moves it by the width
error, so that a slow flow deviation is cancelled in full rather than in part:

    v    = v_last * clip(w / w_planned, 0.8, 1.25) ** gain
           (v_last held where the window shows less than half the planned width: no bead yet)

The clip keeps a window spoilt by a corner or a neighbouring ring (which reads far too narrow
or too wide) from walking the speed away: with a wider clip, [0.5, 2], the narrow readings
pulled the speed down more than the wide ones pushed it up, and the law over-deposited
(docs/results.md).

No library offers a controller of our observation; it is a few lines of JAX on the view.
"""

from __future__ import annotations

from typing import Callable

import jax.numpy as jnp
import numpy as np

from diwbench.control import calibration
from diwbench.control.law_inputs import checked_near, checked_number, state_vector
from diwbench.envs.observation import MASK_FRACTION, PIXELS_KEY, STATE_KEY, VIEW_MM, mask_bounds, view_offsets_mm
from diwbench.envs.observation import VIEW_PIXELS as PIXELS
from diwbench.envs.print_env import MAX_SPEED_MM_S, MIN_SPEED_MM_S, action_speed, speed_action

DEFAULT_GAIN = 0.5
DEFAULT_INTEGRAL_GAIN = 0.25  # chosen on 16 training slices (docs/results.md)


def _nonneg(name: str, value, hi: float) -> float:
    return checked_number(name, value, 0.0, hi)


def window_mask(window_mm: float = 0.5, band_mm: float = 0.5) -> np.ndarray:
    """(84, 84) float32 0/1: the view pixels within `window_mm` behind the masked centre (along
    travel, u < 0) and within `band_mm` of the path (|v|), mm."""
    window_mm = _nonneg("window_mm", window_mm, VIEW_MM / 2)
    band_mm = _nonneg("band_mm", band_mm, VIEW_MM / 2)
    if window_mm == 0.0 or band_mm == 0.0:
        raise ValueError(f"window_mm and band_mm must be > 0, got {window_mm}, {band_mm}")
    u, v = view_offsets_mm(VIEW_MM, PIXELS)
    lo, _ = mask_bounds(PIXELS, MASK_FRACTION)
    u_mask = (lo + 0.5 - PIXELS / 2.0) * VIEW_MM / PIXELS  # centre u of the first masked column
    inside = (u < u_mask) & (u >= u_mask - window_mm) & (np.abs(v) <= band_mm)
    return inside.astype(np.float32)


def observed_width_mm(pixels: jnp.ndarray, mask: np.ndarray, coverage_level: float | None = None) -> jnp.ndarray:
    """Bead width (mm) in the window: covered pixels / window columns x pixel size.

    pixels: (..., 84, 84, 3) views; channel 0 is coverage (0/1), or, with `coverage_level`,
    a height view whose values above coverage_level count as covered. Returns shape (...)."""
    cols = float(np.count_nonzero(mask.any(axis=0)))
    deposit = pixels[..., 0]
    if coverage_level is not None:
        deposit = (deposit > coverage_level).astype(jnp.float32)
    covered = jnp.sum(deposit * jnp.asarray(mask), axis=(-2, -1))
    return covered / cols * (VIEW_MM / PIXELS)


def feedback_policy(speed_mm_s: float, planned_width_mm: float, gain: float = DEFAULT_GAIN,
                    window_mm: float = 0.5, band_mm: float = 0.5, coverage_level: float | None = None) -> Callable:
    """policy_fn(obs, key) -> (..., 2) actions of the width-feedback law around `speed_mm_s`;
    `coverage_level`: see `observed_width_mm` (None for a coverage view)."""
    if not MIN_SPEED_MM_S <= float(speed_mm_s) <= MAX_SPEED_MM_S:
        raise ValueError(f"speed_mm_s must be in [{MIN_SPEED_MM_S}, {MAX_SPEED_MM_S}] mm/s, got {speed_mm_s}")
    if not float(planned_width_mm) > 0:
        raise ValueError(f"planned_width_mm must be > 0, got {planned_width_mm}")
    gain = _nonneg("gain", gain, 4.0)
    mask = window_mask(window_mm, band_mm)

    def policy(obs, key=None):
        del key
        pixels = obs[PIXELS_KEY] if isinstance(obs, dict) else obs
        if pixels.shape[-3:] != (PIXELS, PIXELS, 3):
            raise ValueError(f"obs[{PIXELS_KEY!r}] must end in ({PIXELS}, {PIXELS}, 3), got {pixels.shape}")
        ratio = jnp.clip(observed_width_mm(pixels, mask, coverage_level) / planned_width_mm, 0.25, 4.0)
        v = jnp.clip(speed_mm_s * ratio ** gain, MIN_SPEED_MM_S, MAX_SPEED_MM_S)
        a0 = speed_action(v)
        return jnp.stack([a0, jnp.zeros_like(a0)], axis=-1).astype(jnp.float32)

    return policy


def integral_policy(planned_width_mm: float, gain: float = DEFAULT_INTEGRAL_GAIN, window_mm: float = 0.5,
                    band_mm: float = 0.5, coverage_level: float | None = None, min_seen: float = 0.5,
                    max_ratio: float = 1.25) -> Callable:
    """policy_fn(obs, key) -> (..., 2) actions of the integral width-feedback law (module doc).

    obs: {"pixels/view": (..., 84, 84, 3), "state": (..., 2)} with "state" the last executed
    action (an env made with observe_action=True; after a reset it holds the planned speed).
    Where the window's width is below `min_seen` x planned (no bead behind the nozzle yet: the
    start of a run, a tight turn) the last speed is kept. The width ratio is clipped to
    [1 / max_ratio, max_ratio] per step, symmetric in log, so that a window spoilt by a corner
    moves the speed no more than a true width error of that size would."""
    if not float(planned_width_mm) > 0:
        raise ValueError(f"planned_width_mm must be > 0, got {planned_width_mm}")
    gain = _nonneg("gain", gain, 4.0)
    min_seen = _nonneg("min_seen", min_seen, 1.0)
    max_ratio = _checked_max_ratio(max_ratio)
    mask = window_mask(window_mm, band_mm)

    def policy(obs, key=None):
        del key
        if not isinstance(obs, dict) or STATE_KEY not in obs:
            raise ValueError(f"the integral width-feedback controller reads the last action from obs[{STATE_KEY!r}]: "
                             "make the env with observe_action=True (--env observe_action=true)")
        pixels, last = obs[PIXELS_KEY], obs[STATE_KEY]
        if pixels.shape[-3:] != (PIXELS, PIXELS, 3) or last.shape[-1:] != (2,):
            raise ValueError(f"obs must hold {PIXELS_KEY!r} (..., {PIXELS}, {PIXELS}, 3) and {STATE_KEY!r} (..., 2), "
                             f"got {pixels.shape} and {last.shape}")
        ratio = observed_width_mm(pixels, mask, coverage_level) / planned_width_mm
        return _integral_action(last, ratio, gain, min_seen, max_ratio)

    return policy


def _checked_max_ratio(max_ratio) -> float:
    return checked_number("max_ratio", max_ratio, 1.0, 4.0)


def _integral_action(last, ratio, gain: float, min_seen: float, max_ratio: float):
    """(..., 2) the integral law's action from the last action (..., 2) and the width ratio (...)."""
    v_last = action_speed(last[..., 0])
    step = jnp.where(ratio < min_seen, 1.0, jnp.clip(ratio, 1.0 / max_ratio, max_ratio) ** gain)
    v = jnp.clip(v_last * step, MIN_SPEED_MM_S, MAX_SPEED_MM_S)
    a0 = speed_action(v)
    return jnp.stack([a0, jnp.zeros_like(a0)], axis=-1).astype(jnp.float32)


PATH_NEAR_POINTS = 4  # bead-profile points the path-reading law averages: 0.31 to 0.69 mm behind


def path_integral_policy(gain: float = DEFAULT_INTEGRAL_GAIN, near: int = PATH_NEAR_POINTS, min_seen: float = 0.5,
                         max_ratio: float = 1.25) -> Callable:
    """policy_fn(obs, key) -> (..., 2): the integral law with the width read across the path
    (the env's `observe_bead` profile) instead of a window of view columns, so that it follows
    the bead around turns.

    obs["state"]: (..., 2 + 12) from an env made with observe_action=True (action_history 1)
    and observe_bead=True in its coverage view: the last action, then the bead's width over the
    planned width at 12 distances behind the nozzle; the law averages the `near` nearest
    (0.31 to 0.69 mm behind for 4, the span of the column window)."""
    from diwbench.envs.print_env import BEAD_POINTS

    gain = _nonneg("gain", gain, 4.0)
    min_seen = _nonneg("min_seen", min_seen, 1.0)
    near = checked_near(near)
    max_ratio = _checked_max_ratio(max_ratio)
    size = 2 + BEAD_POINTS

    def policy(obs, key=None):
        del key
        state = state_vector(obs, size, "path-reading integral law", "the last action and the bead profile",
                             "observe_action=True, observe_bead=True (--env observe_action=true --env observe_bead=true)")
        ratio = jnp.mean(state[..., 2:2 + near], axis=-1)
        return _integral_action(state[..., :2], ratio, gain, min_seen, max_ratio)

    return policy


def make_path_integral_policy(env, gain: float = DEFAULT_INTEGRAL_GAIN) -> Callable:
    """`path_integral_policy` for an outline env in its coverage view, made with
    observe_action=True (action_history 1) and observe_bead=True; ValueError naming what is missing."""
    if _coverage_level(env) is not None:
        raise ValueError("the path-reading integral law reads widths: it needs the coverage view "
                         "(deposit_view=coverage, the outline's default)")
    if not getattr(env, "observe_action", False) or not getattr(env, "observe_bead", False) \
            or getattr(env, "action_history", 1) != 1:
        raise ValueError("the path-reading integral law needs the env's observe_action and observe_bead, "
                         "action_history 1 (--env observe_action=true --env observe_bead=true)")
    return path_integral_policy(gain)


def _coverage_level(env) -> float | None:
    if getattr(env, "task", None) != "outline":
        raise ValueError(f"the width-feedback controller needs an outline task (coverage view), "
                         f"got task {getattr(env, 'task', None)!r}")
    return env.coverage_threshold_mm / env.height_scale_mm if env.deposit_view == "height" else None


def make_policy(env, gain: float = DEFAULT_GAIN, calibration_file=None) -> Callable:
    """The width-feedback controller for an outline env, around its calibrated planner speed."""
    level = _coverage_level(env)
    return feedback_policy(calibration.speed_for(env, calibration_file), env.bead_width_mm, gain,
                           coverage_level=level)


def make_integral_policy(env, gain: float = DEFAULT_INTEGRAL_GAIN) -> Callable:
    """The integral width-feedback controller for an outline env made with observe_action=True;
    it starts from the env's initial last action (the planned speed, `planned_speed_mm_s`)."""
    level = _coverage_level(env)
    if not getattr(env, "observe_action", False):
        raise ValueError("the integral width-feedback controller needs the env's observe_action "
                         "(diwbench.make(..., observe_action=True), --env observe_action=true)")
    return integral_policy(env.bead_width_mm, gain, coverage_level=level)
