"""A hand-written observer controller: the flow factor estimated from the bead just laid and the
speeds that laid it, and the speed set to follow it.

The width laws (diwbench.control.width_feedback) move the speed by how wide the bead looks, but a
bead's size shows flow / speed, and the bead in view was laid at speeds the law itself chose.
This law reads both: the bead's cross-section across the planned path (the env's
`observe_bead`, height view) at the profile points 0.31 to 0.94 mm behind the nozzle, and the
speed that laid each point (the env's `action_history`). A bead laid at speed v_i with flow
factor f has the cross-section f Q / v_i, so with r_i = area_i / (Q / v_planned), the
read-out `observe_bead` gives,

    f_i  = r_i * v_i / v_planned                 (the flow factor where point i was laid)
    f    = mean of f_i over the points that show a bead (r_i >= min_seen)
    v    = v_centre * clip(f, 1 / max_factor, max_factor) ** gain        (mm/s)
           (where no point shows a bead, the fallback: the last speed held (a gap, the start),
           or, in an env made with bead_mask_overlap, v_centre)

v_centre is `centre_factor` x the calibrated planner speed (default 1). Gain 1 sets the speed in
proportion to the estimated flow, so the cross-section laid is the planned one where the
estimate is right; it follows the flow with the delay of the beads it reads (1 to 3 steps,
0.3 to 0.9 mm), which the flow oracle's delayed runs show costs little (docs/results.md). It reads only what a printer's controller has: the camera's view, the path it
planned and the speeds it sent.

Where the path runs back beside its own earlier bead (a hairpin, a thin wall printed out and
back) the read-out holds both beads and the estimate runs high; an env made with
`bead_mask_overlap=True` reports those points as showing no bead, and the law then prints at
v_centre there instead of holding the last speed, since such stretches run for millimetres and
the speed held is whatever the last estimate said (docs/results.md).

No library offers a controller of our observation; it is a few lines of JAX on the state.
"""

from __future__ import annotations

import numbers
from typing import Callable

import jax.numpy as jnp
import numpy as np

from diwbench.control.law_inputs import checked_near, checked_number, state_vector
from diwbench.envs.bead_profile import profile_distances_mm
from diwbench.envs.print_env import BEAD_POINTS, MAX_SPEED_MM_S, MIN_SPEED_MM_S, STEP_MM, action_speed, speed_action

DEFAULT_GAIN = 1.0
# x the planner's calibrated speed. The estimate averages about 1.14 on the outline prints (at
# 1.115 the law's mean speed was 1.53 mm/s on train and held-out slices alike), so 1.0 gives
# about 1.39 mm/s, near the flow oracle's best 1.35 (docs/results.md)
DEFAULT_CENTRE_FACTOR = 1.0
NEAR_POINTS = 6  # profile points read: 0.31 to 0.94 mm behind the nozzle, laid 1 to 3 steps ago
HISTORY = 6  # executed actions the env must observe: enough for every profile point (`laying_steps`)
ENV_OVERRIDES = {"observe_action": True, "action_history": HISTORY, "observe_bead": True, "deposit_view": "height"}
"""What the law needs of its env (`diwbench.make` overrides; the tools add them themselves)."""
FALLBACKS = ("hold", "centre")
"""The speed where no profile point shows a bead: the last one held, or the centre speed."""


def laying_steps(history: int = HISTORY) -> np.ndarray:
    """(12,) int: for each bead-profile point, which executed action laid it (0: the last one).

    The point at arc distance d behind the nozzle was laid floor(d / 0.315 mm) steps ago; a
    point older than the history is given the oldest action observed."""
    if isinstance(history, bool) or not isinstance(history, numbers.Integral) or history < 1:
        raise ValueError(f"history must be an integer >= 1, got {history!r}")
    steps = np.floor(profile_distances_mm() / STEP_MM).astype(np.int32)
    return np.minimum(steps, int(history) - 1)


def estimated_flow(state, planned_speed_mm_s: float, history: int = HISTORY, near: int = NEAR_POINTS,
                   min_seen: float = 0.5):
    """(f (...), seen (...) bool): the flow factor estimated from obs["state"] (..., 2 history + 12)
    (the executed actions, newest first, then the bead profile of the height view), and whether
    any of the `near` nearest points shows a bead (r >= min_seen)."""
    actions = state[..., :2 * history].reshape(state.shape[:-1] + (history, 2))
    ratio = state[..., 2 * history:2 * history + near]
    laid_at = action_speed(actions[..., laying_steps(history)[:near], 0])
    factor = ratio * laid_at / planned_speed_mm_s
    seen = ratio >= min_seen
    count = jnp.sum(seen, axis=-1)
    f = jnp.sum(jnp.where(seen, factor, 0.0), axis=-1) / jnp.maximum(count, 1)
    return f, count > 0


def estimate_policy(centre_speed_mm_s: float, planned_speed_mm_s: float, gain: float = DEFAULT_GAIN,
                    near: int = NEAR_POINTS, history: int = HISTORY, min_seen: float = 0.5,
                    max_factor: float = 2.0, fallback: str = "hold") -> Callable:
    """policy_fn(obs, key) -> (..., 2) actions of the law (module doc), offset 0.

    obs["state"]: (..., 2 history + 12) from an env made with `ENV_OVERRIDES` (history 6);
    planned_speed_mm_s: the env's `planned_speed_mm_s`, which its bead read-out is relative to;
    centre_speed_mm_s: the speed at the estimated factor 1; fallback: one of `FALLBACKS`, the
    speed where no point shows a bead."""
    if fallback not in FALLBACKS:
        raise ValueError(f"fallback must be one of {list(FALLBACKS)}, got {fallback!r}")
    centre = checked_number("centre_speed_mm_s", centre_speed_mm_s, MIN_SPEED_MM_S, MAX_SPEED_MM_S)
    planned = checked_number("planned_speed_mm_s", planned_speed_mm_s, MIN_SPEED_MM_S, MAX_SPEED_MM_S)
    gain = checked_number("gain", gain, 0.0, 4.0)
    min_seen = checked_number("min_seen", min_seen, 0.0, 1.0)
    max_factor = checked_number("max_factor", max_factor, 1.0, 4.0)
    near = checked_near(near)
    laying_steps(history)  # checks history
    size = 2 * history + BEAD_POINTS

    def policy(obs, key=None):
        del key
        state = state_vector(obs, size, "flow-estimate law", f"the last {history} actions and the bead profile",
                             f"observe_action=True, action_history={history}, observe_bead=True, deposit_view='height'")
        f, seen = estimated_flow(state, planned, history, near, min_seen)
        v = centre * jnp.clip(f, 1.0 / max_factor, max_factor) ** gain
        v = jnp.where(seen, v, action_speed(state[..., 0]) if fallback == "hold" else centre)
        a0 = speed_action(jnp.clip(v, MIN_SPEED_MM_S, MAX_SPEED_MM_S))
        return jnp.stack([a0, jnp.zeros_like(a0)], axis=-1).astype(jnp.float32)

    return policy


def centre_record(env, gain: float = DEFAULT_GAIN, centre_factor: float = DEFAULT_CENTRE_FACTOR,
                  calibration_file=None) -> dict:
    """The law for an outline env made with `ENV_OVERRIDES`, centred on `centre_factor` x its
    calibrated planner speed, as a JSON record (a PPO run's config.json `action_center_law`)
    that `from_record` turns into the law without the env; ValueError naming what the env lacks.
    Its fallback is "centre" if the env masks overlapped bead points (`bead_mask_overlap`),
    else "hold"."""
    from diwbench.control import calibration

    if getattr(env, "task", None) != "outline":
        raise ValueError(f"the flow-estimate law needs an outline task, got task {getattr(env, 'task', None)!r}")
    have = {key: getattr(env, key, None) for key in ENV_OVERRIDES}
    if have != ENV_OVERRIDES:
        wanted = " ".join(f"--env {k}={str(v).lower()}" for k, v in ENV_OVERRIDES.items())
        raise ValueError(f"the flow-estimate law needs the env's {ENV_OVERRIDES} ({wanted}), got {have}")
    centre = checked_number("centre_factor", centre_factor, 0.5, 1.5) * calibration.speed_for(env, calibration_file)
    rec = {"law": "flow_estimate", "centre_speed_mm_s": float(centre),
           "planned_speed_mm_s": float(env.planned_speed_mm_s), "gain": float(gain), "near": NEAR_POINTS,
           "history": HISTORY, "fallback": "centre" if getattr(env, "bead_mask_overlap", False) else "hold"}
    from_record(rec)  # checks the numbers
    return rec


def from_record(rec: dict) -> Callable:
    """The law's policy_fn(obs, key=None) -> (..., 2) from a `centre_record`; ValueError naming
    the field if the record is not one."""
    if not isinstance(rec, dict) or rec.get("law") != "flow_estimate":
        raise ValueError(f"not a flow-estimate law record (law: 'flow_estimate'): {rec!r}")
    try:
        return estimate_policy(rec["centre_speed_mm_s"], rec["planned_speed_mm_s"], rec["gain"], rec["near"],
                               rec["history"], fallback=rec.get("fallback", "hold"))  # records without a fallback held the last speed
    except KeyError as err:
        raise ValueError(f"flow-estimate law record: missing field {err}") from None


def make_policy(env, gain: float = DEFAULT_GAIN, centre_factor: float = DEFAULT_CENTRE_FACTOR,
                calibration_file=None) -> Callable:
    """`estimate_policy` for an outline env made with `ENV_OVERRIDES` (`centre_record`)."""
    return from_record(centre_record(env, gain, centre_factor, calibration_file))
