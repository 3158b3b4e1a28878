"""Every hyper-parameter of a PPO run, checked (`PPOConfig`), and what a run's actions are added to
(`ACTION_CENTERS`)."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any


@dataclasses.dataclass
class PPOConfig:
    """Every hyper-parameter of a run (units: environment steps unless named otherwise)."""

    task: str
    num_timesteps: int = 4_000_000
    num_envs: int = 256
    seed: int = 0
    learning_rate: float = 3e-4  # annealed linearly to 0
    entropy_cost: float = 0.01  # annealed linearly (stepped per segment) to 0
    discounting: float = 0.99
    gae_lambda: float = 0.95
    clipping_epsilon: float = 0.2
    unroll_length: int = 32
    batch_size: int = 256
    num_minibatches: int = 8
    num_updates_per_batch: int = 4
    reward_scaling: float = 1.0
    max_grad_norm: float | None = 0.5
    vf_loss_coefficient: float = 0.5
    normalize_advantage: bool = True
    anneal_segments: int = 10
    epochs_per_segment: int = 1  # checkpoints and epoch metrics per segment
    num_eval_envs: int = 0  # > 0: also run Brax's deterministic evaluator after each epoch
    conv_channels: tuple[int, ...] = (32, 64, 64)
    conv_kernels: tuple[int, ...] = (8, 4, 3)
    conv_strides: tuple[int, ...] = (4, 2, 1)
    hidden_sizes: tuple[int, ...] = (512,)
    action_distribution: str = "normal"  # or "tanh_normal" (see network_factory)
    init_action_std: float = 0.3  # the "normal" policy's std at the start (actions in [-1, 1])
    policy_init_scale: float | None = 0.01  # orthogonal init gain of the action head; None: Brax's
    action_center: str = "path_planner"  # residual around the calibrated path planner, "flow_estimate" or "zero"
    center_speed_factor: float = 1.0  # the centre's speed, x the calibrated speed (not with "zero")
    action_mean_clip: float | None = 1.0  # "normal": mean soft-saturated into (-c, c); None: unbounded
    action_scale: tuple[float, ...] | None = None  # per-channel reach of the policy's action, [0, 1]; None: 1
    env_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)

    def validate(self, device_count: int = 1) -> "PPOConfig":
        """Raise ValueError naming the first bad field; returns self."""
        positive = ["num_timesteps", "num_envs", "unroll_length", "batch_size", "num_minibatches",
                    "num_updates_per_batch", "anneal_segments", "epochs_per_segment"]
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.num_eval_envs < 0:
            raise ValueError(f"num_eval_envs must be >= 0, got {self.num_eval_envs}")
        if self.learning_rate <= 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        if self.entropy_cost < 0:
            raise ValueError(f"entropy_cost must be >= 0, got {self.entropy_cost}")
        if not 0.0 < self.discounting <= 1.0:
            raise ValueError(f"discounting must be in (0, 1], got {self.discounting}")
        n = len(self.conv_channels)
        if n == 0 or len(self.conv_kernels) != n or len(self.conv_strides) != n:
            raise ValueError("conv_channels, conv_kernels and conv_strides must be non-empty and of equal length, got "
                             f"{self.conv_channels}, {self.conv_kernels}, {self.conv_strides}")
        if not self.hidden_sizes:
            raise ValueError("hidden_sizes must name at least one dense layer")
        if self.action_distribution not in ("normal", "tanh_normal"):
            raise ValueError(f"action_distribution must be 'normal' or 'tanh_normal', got {self.action_distribution!r}")
        if self.action_center not in ACTION_CENTERS:
            raise ValueError(f"action_center must be one of {list(ACTION_CENTERS)}, got {self.action_center!r}")
        f = self.center_speed_factor
        if not (isinstance(f, (int, float)) and not isinstance(f, bool) and 0.5 <= f <= 1.5):
            raise ValueError(f"center_speed_factor must be in [0.5, 1.5] (the residual centre's speed as a multiple "
                             f"of the path planner's calibrated speed), got {f!r}")
        if f != 1.0 and self.action_center == "zero":
            raise ValueError(f"center_speed_factor ({f}) scales the path planner's speed: it needs "
                             f"action_center 'path_planner' or 'flow_estimate', got {self.action_center!r}")
        if self.action_center == "flow_estimate":
            from diwbench.control.flow_estimate import ENV_OVERRIDES

            missing = {k: v for k, v in ENV_OVERRIDES.items() if self.env_overrides.get(k) != v}
            if missing:
                flags = " ".join(f"--env {k}={json.dumps(v)}" for k, v in missing.items())
                raise ValueError(f"action_center 'flow_estimate' reads the bead profile and the last actions: "
                                 f"it needs the env overrides {ENV_OVERRIDES} (missing: {flags})")
        _check_positive_or_none("policy_init_scale", self.policy_init_scale,
                                "gain of the action head's orthogonal init", "None (Brax's lecun_uniform)")
        _check_positive_or_none("action_mean_clip", self.action_mean_clip, "bound of the Gaussian's mean", "None")
        if self.action_scale is not None:
            k = tuple(self.action_scale)
            if not k or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                                and 0.0 <= x <= 1.0 for x in k):
                raise ValueError(f"action_scale must be one value in [0, 1] per action channel (e.g. 1,0: the "
                                 f"policy moves the speed only), got {self.action_scale!r}")
            if not any(k):
                raise ValueError(f"action_scale: at least one channel must be > 0, got {self.action_scale!r}")
        if not 0.01 <= self.init_action_std <= 10.0:
            raise ValueError(f"init_action_std must be in [0.01, 10] (std of the actions in [-1, 1]), "
                             f"got {self.init_action_std}")
        if self.num_envs % device_count:
            raise ValueError(f"num_envs ({self.num_envs}) must be divisible by the number of devices "
                             f"({device_count}): each device steps num_envs / devices environments")
        if self.batch_size % device_count:
            raise ValueError(f"batch_size ({self.batch_size}) must be divisible by the number of devices "
                             f"({device_count}): each device takes batch_size / devices of every minibatch")
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ValueError(f"batch_size x num_minibatches ({self.batch_size} x {self.num_minibatches}) must be "
                             f"divisible by num_envs ({self.num_envs}) (Brax PPO)")
        return self

    @property
    def steps_per_training_step(self) -> int:
        """Environment steps of one Brax training step (one batch of rollouts)."""
        return self.batch_size * self.unroll_length * self.num_minibatches

    def to_json(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "PPOConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in names}
        kw.update({k: v for k, v in _LEGACY.items() if k not in d})
        return cls(**kw)


def _check_positive_or_none(name: str, value, meaning: str, off: str) -> None:
    """ValueError naming `name` unless `value` is None (off) or a number in (0, 10]."""
    if value is not None and not (isinstance(value, (int, float)) and 0.0 < value <= 10.0):
        raise ValueError(f"{name} must be in (0, 10] ({meaning}) or {off}, got {value!r}")


ACTION_CENTERS = ("path_planner", "flow_estimate", "zero")
"""What the policy's action is added to (`ResidualActionWrapper`): the calibrated path
planner's action (a residual policy: an action of 0 prints as the baseline does), the action of
the flow-estimate law (`diwbench.control.flow_estimate`, computed from each observation: an action of 0
prints as that law does), or 0."""

_LEGACY = {"policy_init_scale": None, "action_center": "zero", "action_mean_clip": None}
"""The values of fields that runs written before them were trained with (read by from_json)."""
