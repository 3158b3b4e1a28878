"""The annealing plan of a run: the learning rate as an optax schedule, and the segments over
which the entropy cost steps down (one `ppo.train` call each; see the package docstring)."""

from __future__ import annotations

import math
from typing import Any

from baselines.brax_ppo.config import PPOConfig


class LinearLR(float):
    """Learning rate lr0 * (1 - step / total_steps), clipped at 0, as an optax schedule of the
    optimizer's update count inside one `ppo.train` call that starts at `start_step`.

    Its float value is the rate at `start_step` (Brax logs `jnp.array(learning_rate)`);
    `steps_per_update` = environment steps per minibatch update."""

    def __new__(cls, lr0: float, start_step: float, total_steps: float, steps_per_update: float):
        value = float(lr0) * max(0.0, 1.0 - float(start_step) / float(total_steps))
        self = super().__new__(cls, value)
        self.lr0, self.start_step = float(lr0), float(start_step)
        self.total_steps, self.steps_per_update = float(total_steps), float(steps_per_update)
        return self

    def __call__(self, count):
        import jax.numpy as jnp

        step = self.start_step + jnp.asarray(count, jnp.float32) * self.steps_per_update
        return self.lr0 * jnp.clip(1.0 - step / self.total_steps, 0.0, 1.0)

    def at(self, step: float) -> float:
        """The rate at global environment step `step` (host side, for logs)."""
        return self.lr0 * min(1.0, max(0.0, 1.0 - float(step) / self.total_steps))

    def __reduce__(self):
        return (LinearLR, (self.lr0, self.start_step, self.total_steps, self.steps_per_update))


def plan_segments(cfg: PPOConfig) -> list[dict[str, Any]]:
    """The K annealing segments: training steps, first step, epochs and entropy cost of each.

    The run takes T = ceil(num_timesteps / steps_per_training_step) training steps (each
    segment's count rounded up to a multiple of epochs_per_segment), so its total may exceed
    num_timesteps by less than one training step per segment."""
    spts = cfg.steps_per_training_step
    t_total = max(1, math.ceil(cfg.num_timesteps / spts))
    e = cfg.epochs_per_segment
    k = max(1, min(cfg.anneal_segments, t_total // e if t_total >= e else 1))
    counts = [t_total // k + (1 if i < t_total % k else 0) for i in range(k)]
    counts = [max(e, e * math.ceil(c / e)) for c in counts]
    total = sum(counts) * spts
    segments, start = [], 0
    for i, c in enumerate(counts):
        steps = c * spts
        mid = start + steps / 2
        segments.append({
            "index": i, "start_step": start, "steps": steps, "training_steps": c, "epochs": e,
            "entropy_cost": cfg.entropy_cost * max(0.0, 1.0 - mid / total),
            "learning_rate_start": cfg.learning_rate * (1.0 - start / total),
            "learning_rate_end": cfg.learning_rate * (1.0 - (start + steps) / total),
        })
        start += steps
    return segments


def _legs(segments: list[dict[str, Any]], done: int) -> list[dict[str, Any]]:
    """The `ppo.train` calls still to run after `done` environment steps."""
    legs = []
    for seg in segments:
        end = seg["start_step"] + seg["steps"]
        if end <= done:
            continue
        start = max(seg["start_step"], done)
        steps = end - start
        per_epoch = seg["steps"] // seg["epochs"]
        epochs = steps // per_epoch if steps % per_epoch == 0 else 1
        legs.append({**seg, "leg_start": start, "leg_steps": steps, "leg_epochs": max(1, epochs)})
    return legs
