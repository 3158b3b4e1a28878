"""Controllers by name, for the command-line tools (`diwbench run --policy`, `python -m
baselines.compare`): each POLICY string gives a batched policy_fn(obs, key) -> actions.

    baseline | planner            the calibrated path planner (baselines.path_planner)
    constant:SPEED_MM_S,OFFSET_MM a constant command
    width-feedback[:GAIN]         the width-feedback reference (baselines.width_feedback)
    DIR                           a checkpoint of `python -m baselines.brax_ppo`
"""

from __future__ import annotations

import os
from typing import Any, Callable

POLICY_HELP = "baseline | constant:SPEED,OFFSET | width-feedback[:GAIN] | CHECKPOINT_DIR"


def parse_policy(text: str, env) -> tuple[Callable, dict[str, Any]]:
    """(policy_fn(obs, key) -> actions, a JSON-ready description) for a POLICY string; ValueError
    naming the string and the accepted forms otherwise."""
    from baselines import path_planner

    if text in ("baseline", "planner"):
        return path_planner.make_policy(env), {"policy": "baseline"}
    if text.startswith("constant:"):
        try:
            speed, offset = (float(x) for x in text[len("constant:"):].split(","))
        except ValueError:
            raise ValueError(f"policy {text!r}: expected constant:SPEED_MM_S,OFFSET_MM, e.g. constant:1.0,0.0") from None
        return path_planner.constant_policy(speed, offset), {"policy": "constant", "speed_mm_s": speed, "offset_mm": offset}
    if text == "width-feedback" or text.startswith("width-feedback:"):
        from baselines import width_feedback

        gain = width_feedback.DEFAULT_GAIN
        if ":" in text:
            try:
                gain = float(text.split(":", 1)[1])
            except ValueError:
                raise ValueError(f"policy {text!r}: expected width-feedback:GAIN, e.g. width-feedback:0.5") from None
        return width_feedback.make_policy(env, gain), {"policy": "width-feedback", "gain": gain}
    if os.path.isdir(text):
        import jax

        from baselines.brax_ppo import load_policy

        policy = load_policy(text)  # deterministic: the key does not change its actions
        key0 = jax.random.PRNGKey(0)
        return ((lambda obs, key=None: policy.batched(obs, key0 if key is None else key)),
                {"policy": "checkpoint", "checkpoint": os.path.abspath(text)})
    raise ValueError(f"policy {text!r}: expected baseline, constant:SPEED,OFFSET, width-feedback[:GAIN] or an "
                     "existing checkpoint directory")
