"""PPO baseline on the diwbench environments, trained with Brax's `ppo.train`, unchanged.

    python -m baselines.brax_ppo --task Outline-Noisy-v0 --out runs/outline   # train (default)
    python -m baselines.brax_ppo --out runs/outline --resume                   # continue a run
    python -m baselines.brax_ppo eval --checkpoint runs/outline --split heldout --json e.json --png e.png
    python -m baselines.brax_ppo export --checkpoint runs/outline             # -> runs/outline/policy.tar.gz

Defaults follow Piovarci et al. 2022: policy and value networks after Mnih et al. 2015
(conv 32 8x8 stride 4, conv 64 4x4 stride 2, conv 64 3x3 stride 1, no padding, flattened,
dense 512, ReLU; separate networks for policy and value) on the observation
{"pixels/view": (84, 84, 3) float32}; discount 0.99; learning rate 3e-4 and entropy cost 0.01,
both annealed linearly to 0; 4 million observations (environment steps). The other PPO
settings (GAE lambda 0.95, clip 0.2, 256 envs, unroll 32, minibatches 8 x 256, 4 epochs per
batch, gradient norm 0.5) are common PPO defaults, not the paper's.

Annealing. Brax 0.14.2's PPO has a constant learning rate (or an adaptive-KL one) and a
constant entropy cost. Without changing Brax:

* Learning rate, exact: Brax builds `optax.adam(learning_rate=learning_rate)`, and optax
  accepts a schedule there; Brax also does `jnp.array(learning_rate)` for a logged metric,
  so we pass `LinearLR`, a float (its value: the rate at the start of the training call)
  that is also callable (the schedule of the optimizer's update count). The rate falls
  linearly from 3e-4 at step 0 to 0 at the last step, per minibatch update.
* Entropy cost, stepped: it is a constant inside Brax's loss, so training runs in K
  segments (`--anneal-segments`, default 10), one `ppo.train` call each, and segment k uses
  the linear schedule's value at its midpoint, 0.01 (1 - (k + 1/2) / K) for equal segments:
  the same mean as the linear ramp, ending at 0.0005 rather than 0. Each segment starts from
  the previous one's policy, value and normaliser parameters (`restore_params`); Adam's
  moments and the environments' episodes restart at each segment, and each segment compiles
  anew (one compile per segment).

Residual policy (`--action-center`, default path_planner). The policy's action is added to
the calibrated path planner's (`ResidualActionWrapper`; the sum clipped to [-1, 1]) and its
action head starts near 0 (`--policy-init-scale`, orthogonal gain 0.01 as in Stable-Baselines3),
so training starts from the baseline it is scored against instead of from a random constant
controller, and explores around it; the Gaussian's mean is soft-saturated into (-1, 1)
(`--action-mean-clip`). `--action-center flow_estimate` adds them instead to the action of a
hand-written observer, the flow-estimate law (`baselines.flow_estimate`), computed from the
same observation: residual RL, where the policy learns what the law gets wrong. `--action-center
zero` gives absolute actions.

A run directory (--out) holds config.json (hyper-parameters, plan, devices, versions),
progress.csv and TensorBoard event files (tensorboard/), Brax's Orbax checkpoints
(checkpoints/leg_<first step>/<steps into the leg>/, one per epoch), training_curve.png and
summary.json. `--resume` continues after the run's last checkpoint with its config.json.
`export` writes the last policy as one file (`baselines.policy_bundle`), which `eval`,
`load_policy`, `baselines.compare --policy` and `diwbench.bench policy` take in place of the run.

Every local device is used (Brax's pmap data parallelism over `jax.local_devices()`);
num_envs and batch_size must be divisible by the device count.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import json
import math
import os
import re
import sys
import threading
import time
from typing import Any, Callable, Sequence

import numpy as np

from baselines import brax_compat

# --------------------------------------------------------------------------------------------
# configuration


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
            from baselines.flow_estimate import ENV_OVERRIDES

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
            raise ValueError(f"num_envs ({self.num_envs}) must be divisible by the number of local devices "
                             f"({device_count}): each device steps num_envs / devices environments")
        if self.batch_size % device_count:
            raise ValueError(f"batch_size ({self.batch_size}) must be divisible by the number of local devices "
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
the flow-estimate law (`baselines.flow_estimate`, computed from each observation: an action of 0
prints as that law does), or 0."""

_LEGACY = {"policy_init_scale": None, "action_center": "zero", "action_mean_clip": None}
"""The values of fields that runs written before them were trained with (read by from_json)."""


def network_factory(cfg: PPOConfig, state_key: str = "") -> Callable:
    """Brax's `make_ppo_networks_vision` with every architectural choice set explicitly (the
    factory's own defaults differ: SAME padding, global average pooling, swish MLP, 256x256).
    Activations and initialisers are given by registered name so checkpoints can name them.
    `state_key`: an observation key of a vector (the env's `observe_action` "state") that both
    networks concatenate to the flattened conv features before the dense layer; "" for none.

    Action distribution (`cfg.action_distribution`):
      "normal" (default): a Gaussian with a learned, state-independent std per action,
        starting at `cfg.init_action_std` (0.3), whose samples the environment clips to
        [-1, 1]; the deterministic policy is the clipped mean. This is the paper's set-up
        (Stable-Baselines3's PPO: diagonal Gaussian, actions clipped to their bounds).
      "tanh_normal": Brax's default, tanh of a Gaussian whose std is a second output of the
        last layer (softplus + 0.001): state-dependent and about 0.69 at the start, whatever
        `init_action_std` says. Our first proof runs used it; their sampled actions were
        dominated by this noise (docs/results.md).

    Mean bound (`cfg.action_mean_clip`, default 1, "normal" only): the mean is
    c * m / (1 + |m|) of the head's output m (Brax's `mean_clip_scale`), so it stays inside
    (-c, c). Without it, the session-6 outline run's mean left the action box by 13 to 24 std
    in its first two training steps (docs/results.md); out there every sample clips to the
    same action, so the advantages cannot tell the samples apart and pull the mean back.

    Action head (`cfg.policy_init_scale`, default 0.01): its kernel starts orthogonal with
    this gain, as in Stable-Baselines3's PPO (the paper's), so the initial policy's mean is
    close to 0 whatever it sees: with `action_center="path_planner"` the untrained policy prints
    as the baseline does, plus its exploration noise. None keeps Brax's lecun_uniform (our runs
    before session 6; initial |mean| about 0.12 on real views).
    """
    from brax.training.agents.ppo import networks_vision

    return functools.partial(
        networks_vision.make_ppo_networks_vision,
        policy_hidden_layer_sizes=tuple(cfg.hidden_sizes),
        value_hidden_layer_sizes=tuple(cfg.hidden_sizes),
        activation=_relu(),
        cnn_output_channels=tuple(cfg.conv_channels),
        cnn_kernel_size=tuple(cfg.conv_kernels),
        cnn_stride=tuple(cfg.conv_strides),
        cnn_padding="valid",
        cnn_activation="relu",
        cnn_global_pool="none",  # flatten, as Mnih et al.
        cnn_max_pool=False,
        cnn_kernel_init_fn="lecun_normal",
        normalise_channels=False,
        policy_obs_key=state_key,
        value_obs_key=state_key,
        distribution_type=cfg.action_distribution,
        **({"noise_std_type": "log", "init_noise_std": float(cfg.init_action_std), "state_dependent_std": False,
            "mean_clip_scale": None if cfg.action_mean_clip is None else float(cfg.action_mean_clip)}
           if cfg.action_distribution == "normal" else {}),
        **({"mean_kernel_init_fn": _orthogonal(), "mean_kernel_init_kwargs": {"scale": float(cfg.policy_init_scale)}}
           if cfg.policy_init_scale is not None else {}),
    )


def _orthogonal():
    from brax.training import networks

    return networks.KERNEL_INITIALIZER["orthogonal"]


def _relu():
    from brax.training import networks

    return networks.ACTIVATION["relu"]


# --------------------------------------------------------------------------------------------
# annealing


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


# --------------------------------------------------------------------------------------------
# checkpoints

_LEG_RE = re.compile(r"^leg_(\d+)$")
_STEP_RE = re.compile(r"^\d+$")
_CKPT_CONFIG = "ppo_network_config.json"


def list_checkpoints(path: str) -> list[tuple[int, str]]:
    """(global env step, step directory) of every checkpoint under `path`, sorted by step.

    `path` may be a run directory, its checkpoints/ folder, a leg folder or a step folder
    (anything holding Brax `<step>/ppo_network_config.json` folders)."""
    path = os.path.abspath(path)
    if os.path.isfile(os.path.join(path, _CKPT_CONFIG)):
        return [(_global_step(path), path)]
    found = []
    for root, dirs, files in os.walk(path):
        if _CKPT_CONFIG in files and _STEP_RE.match(os.path.basename(root)):
            found.append((_global_step(root), root))
            dirs[:] = []
    return sorted(found)


def _global_step(step_dir: str) -> int:
    local = int(os.path.basename(step_dir))
    m = _LEG_RE.match(os.path.basename(os.path.dirname(step_dir)))
    return local + (int(m.group(1)) if m else 0)


def latest_checkpoint(path: str) -> tuple[int, str]:
    """(global step, step directory) of the last checkpoint under `path`; ValueError if none."""
    found = list_checkpoints(path)
    if not found:
        raise ValueError(f"checkpoint: no Brax PPO checkpoint (a <step>/{_CKPT_CONFIG} folder) under {path}")
    return found[-1]


def run_env_overrides(run: dict[str, Any] | None) -> dict[str, Any]:
    """The `diwbench.make` overrides (`--env`) that a run's config.json records, less the split
    (which the caller sets); {} for None or a run without any."""
    overrides = dict(((run or {}).get("hyperparameters") or {}).get("env_overrides") or {})
    overrides.pop("split", None)
    return overrides


def find_run(path: str) -> tuple[str, dict[str, Any]] | None:
    """(run directory, its config.json) of the run that `path` (a run, checkpoints, leg or step
    dir) belongs to; None if there is none within four folders up."""
    p = os.path.abspath(path)
    for _ in range(4):
        cand = os.path.join(p, "config.json")
        if os.path.isfile(cand):
            with open(cand) as f:
                d = json.load(f)
            if "hyperparameters" in d:
                return p, d
        p = os.path.dirname(p)
    return None


def find_run_config(path: str) -> dict[str, Any] | None:
    """The config.json of the run that `path` belongs to: a run directory or a folder inside one
    (`find_run`), or a policy bundle (`baselines.policy_bundle`); None if it has none."""
    from baselines import policy_bundle

    if policy_bundle.is_bundle(path):
        return policy_bundle.read_run_config(path)
    found = find_run(path)
    return None if found is None else found[1]


class Policy:
    """A trained policy: `policy(obs) -> action` (2,) in [-1, 1] for one unbatched observation
    dict {"pixels/view": (84, 84, 3)}, jit-compiled; `batched(obs, key) -> actions` (n, 2).
    Actions are clipped to [-1, 1] as the environment clips them (a Gaussian policy's mean or
    samples may lie outside; a tanh-normal's never do). A residual policy's network output is
    scaled by `action_scale` (2,) and added to `action_center` (2,) first, or, for a run centred
    on a law (`center_law`, config.json's `action_center_law`), to that law's action on the same
    observation, as `ResidualActionWrapper` did in training."""

    def __init__(self, infer: Callable, step_dir: str, step: int, observation_size: Any, deterministic: bool,
                 action_center: Sequence[float] | None = None, action_scale: Sequence[float] | None = None,
                 run: dict[str, Any] | None = None, center_law: dict[str, Any] | None = None):
        import jax
        import jax.numpy as jnp

        from diwbench.envs.wrappers import residual_action

        self.step_dir, self.step, self.observation_size, self.deterministic = step_dir, step, observation_size, deterministic
        self.run = run  # the run's config.json (None if it has none): task, env overrides
        self.action_center = None if action_center is None else np.asarray(action_center, np.float32)
        center = 0.0 if action_center is None else jnp.asarray(self.action_center)
        self.center_law = center_law
        law = None if center_law is None else center_controller(center_law)
        self.action_scale = None if action_scale is None else np.asarray(action_scale, np.float32)
        scale = 1.0 if action_scale is None else jnp.asarray(self.action_scale)
        key0 = jax.random.PRNGKey(0)

        def act(obs, key):
            return residual_action(infer(obs, key)[0], center if law is None else law(obs), scale)

        def single(obs):
            batched = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32)[None], obs)
            return act(batched, key0)[0]

        self._single = jax.jit(single)
        self.batched = jax.jit(act)

    def __call__(self, obs):
        return self._single(obs)

    def check_env(self, env) -> None:
        """ValueError naming the keys if `env`'s observations lack one this policy reads, or give
        it another shape (a run trained with `--env observe_action=true` needs that env)."""
        if not isinstance(self.observation_size, dict) or not isinstance(env.observation_size, dict):
            return
        have = {k: tuple(v) for k, v in env.observation_size.items()}
        wrong = {k: tuple(v) for k, v in self.observation_size.items() if have.get(k) != tuple(v)}
        if wrong:
            raise ValueError(f"checkpoint {self.step_dir} reads observations {wrong}, which the env does not "
                             f"give (it gives {have}); make the env with the overrides the run was trained with "
                             "(its config.json's env_overrides, e.g. --env observe_action=true)")


def load_policy(checkpoint: str, deterministic: bool = True, action_scale: Sequence[float] | None = None) -> Policy:
    """The policy of the last checkpoint under `checkpoint` (run dir, checkpoints dir or a step
    dir), or of a policy bundle file (`export`); deterministic = the mode of the action
    distribution (its mean, or tanh of it). action_scale: (2,) in [0, 1] instead of the run's, a
    diagnostic (1,0: the policy's speed with the offset on the path; 0,1: its offset at the
    planner's speed)."""
    from baselines import policy_bundle

    if policy_bundle.is_bundle(checkpoint):
        with policy_bundle.unpacked(checkpoint) as run_dir:  # the parameters are read into memory
            return _load_policy_dir(run_dir, deterministic, action_scale, source=os.path.abspath(checkpoint))
    if os.path.isfile(checkpoint):
        raise ValueError(f"checkpoint {checkpoint}: a file that is not a policy bundle (a .tar.gz written by "
                         "`python -m baselines.brax_ppo export`); give a run directory or a bundle")
    return _load_policy_dir(checkpoint, deterministic, action_scale)


def _load_policy_dir(checkpoint: str, deterministic: bool, action_scale: Sequence[float] | None,
                     source: str | None = None) -> Policy:
    """`load_policy` of a run directory (or a folder inside one); `source`: what the Policy names
    as its step_dir instead of the step folder (the bundle it was unpacked from)."""
    brax_compat.apply()
    step, step_dir = latest_checkpoint(checkpoint)
    run = find_run_config(step_dir)
    obs_size = None
    if run is not None and run.get("observation_size"):
        obs_size = {k: tuple(v) for k, v in run["observation_size"].items()}
    infer = brax_compat.load_policy(step_dir, deterministic=deterministic, observation_size=obs_size)
    if obs_size is None:
        obs_size = brax_compat.saved_observation_size(brax_compat.load_config(step_dir).to_dict())
    center = (run or {}).get("action_center_value")  # absent: a run from before residual policies
    scale = (run or {}).get("action_scale_value")  # absent: a run from before action scales (all 1)
    if action_scale is not None:
        from diwbench.envs.wrappers import checked_action_scale

        scale = checked_action_scale(action_scale, 2, "action_scale").tolist()
    return Policy(infer, source or step_dir, step, obs_size, deterministic, action_center=center, action_scale=scale,
                  run=run, center_law=(run or {}).get("action_center_law"))


# --------------------------------------------------------------------------------------------
# logging


class RunLog:
    """progress.csv, TensorBoard scalars, the rich progress bar and training_curve.png."""

    def __init__(self, out: str, total_steps: int, start_step: int, console=None, progress: bool = True):
        self.out, self.total_steps = out, total_steps
        self.csv_path = os.path.join(out, "progress.csv")
        self.rows: list[dict[str, Any]] = []
        if os.path.isfile(self.csv_path) and start_step > 0:
            with open(self.csv_path, newline="") as f:
                self.rows = [r for r in csv.DictReader(f) if float(r.get("step") or 0) <= start_step]
        self.lock = threading.Lock()
        self.t0 = time.perf_counter()
        self.time_offset = float(self.rows[-1]["time_s"]) if self.rows and self.rows[-1].get("time_s") else 0.0
        self.last = (start_step, time.perf_counter())
        self.sps = float("nan")
        self.reward = float("nan")
        self.writer = None
        try:
            from tensorboardX import SummaryWriter

            self.writer = SummaryWriter(logdir=os.path.join(out, "tensorboard"))
        except ImportError:  # pragma: no cover - tensorboardX is a dependency
            pass
        self.progress = None
        if progress:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self.progress = Progress(
                TextColumn("[bold]PPO[/bold]"), BarColumn(),
                TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
                TextColumn("{task.fields[sps]} steps/s"), TextColumn("reward {task.fields[reward]}"),
                TextColumn("seg {task.fields[segment]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                console=console or Console(stderr=True), transient=False,
            )
            self.task = self.progress.add_task("train", total=total_steps, completed=start_step, sps="-", reward="-", segment="-")
            self.progress.start()

    def record(self, step: int, metrics: dict[str, Any], extra: dict[str, Any]) -> None:
        """One progress_fn call: `metrics` from Brax, `extra` (segment, rates) from us."""
        with self.lock:
            now = time.perf_counter()
            row: dict[str, Any] = {"step": int(step), "time_s": round(self.time_offset + now - self.t0, 3), **extra}
            for k, v in metrics.items():
                if k.endswith("/learning_rate"):  # Brax logs float(learning_rate): the leg's first rate
                    continue
                try:
                    row[k] = float(np.asarray(v))
                except (TypeError, ValueError):
                    continue
            self.rows.append(row)
            for key in ("episode/sum_reward", "eval/episode_reward"):
                if key in row and math.isfinite(row[key]):
                    self.reward = row[key]
            if step > self.last[0]:
                self.sps = (step - self.last[0]) / max(now - self.last[1], 1e-9)
                self.last = (step, now)
            if self.writer is not None:
                for k, v in row.items():
                    if k not in ("step",) and isinstance(v, float) and math.isfinite(v):
                        self.writer.add_scalar(k, v, int(step))
            if self.progress is not None:
                self.progress.update(self.task, completed=min(step, self.total_steps),
                                     sps=f"{self.sps:,.0f}" if math.isfinite(self.sps) else "-",
                                     reward=f"{self.reward:.3f}" if math.isfinite(self.reward) else "-",
                                     segment=str(extra.get("segment", "-")))

    def flush(self, plot: bool = True) -> None:
        """Rewrite progress.csv (columns: the union over rows) and, with plot, training_curve.png."""
        with self.lock:
            rows = list(self.rows)
        if not rows:
            return
        cols: list[str] = []
        for r in rows:
            for k in r:
                if k not in cols:
                    cols.append(k)
        tmp = self.csv_path + ".tmp"
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols, restval="")
            w.writeheader()
            w.writerows(rows)
        os.replace(tmp, self.csv_path)
        if self.writer is not None:
            self.writer.flush()
        if plot:
            plot_training_curve(rows, os.path.join(self.out, "training_curve.png"))

    def close(self) -> None:
        self.flush()
        if self.progress is not None:
            self.progress.stop()
        if self.writer is not None:
            self.writer.close()


def _float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def plot_training_curve(rows: Sequence[dict[str, Any]], path: str) -> None:
    """Episode reward against environment steps: training episodes (mean of the last 100
    finished) and, when run, Brax's deterministic evaluation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.4), dpi=120)
    for key, label, style in (("episode/sum_reward", "training episodes", "-"), ("eval/episode_reward", "evaluation", "o-")):
        pts = [(_float(r.get("step")), _float(r.get(key))) for r in rows]
        pts = [(s, v) for s, v in pts if math.isfinite(s) and math.isfinite(v)]
        if pts:
            s, v = zip(*pts)
            ax.plot(s, v, style, label=label, ms=3)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode reward")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


# --------------------------------------------------------------------------------------------
# training


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {}
    for name in ("jax", "jaxlib", "brax", "flax", "optax", "orbax-checkpoint", "mujoco-mjx", "diwbench"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    return out


def _device_info() -> dict[str, Any]:
    import jax

    devs = jax.local_devices()
    return {"local_device_count": len(devs), "device_count": jax.device_count(), "process_count": jax.process_count(),
            "platform": devs[0].platform, "device_kind": getattr(devs[0], "device_kind", devs[0].platform),
            "devices": [str(d) for d in devs]}


def make_env(task: str, split: str = "train", **overrides):
    """`diwbench.make(task, split=split, **overrides)`."""
    import diwbench

    if not hasattr(diwbench, "make"):
        raise RuntimeError("diwbench.make is not available: the environments (diwbench.envs) are not installed")
    return diwbench.make(task, split=split, **overrides)


def default_wrap_env_fn():
    from diwbench.envs.wrappers import wrap_for_training

    return wrap_for_training


def train(cfg: PPOConfig, out: str, resume: bool = False, env=None, wrap_env_fn: Callable | None = None,
          progress: bool = True, console=None) -> dict[str, Any]:
    """Train (or, with resume, continue) a run in directory `out`; returns the summary dict.

    env: a Brax env to train on instead of `diwbench.make(cfg.task, split="train", ...)`;
    wrap_env_fn: Brax's `wrap_env_fn` (default `diwbench.envs.wrappers.wrap_for_training`)."""
    return train_with_params(cfg, out, resume, env, wrap_env_fn, progress, console)[0]


def train_with_params(cfg: PPOConfig, out: str, resume: bool = False, env=None, wrap_env_fn: Callable | None = None,
                      progress: bool = True, console=None):
    """`train`, also returning Brax's final (normaliser, policy, value) parameters (None when
    nothing was left to train)."""
    brax_compat.apply()
    from brax.training.agents.ppo import train as ppo
    from rich.console import Console

    console = console or Console(stderr=True)
    out = os.path.abspath(out)  # Orbax writes checkpoints only to absolute paths
    cfg_path = os.path.join(out, "config.json")
    done = 0
    restore_path = None
    saved = None  # the record of the run being resumed
    if resume:
        if not os.path.isfile(cfg_path):
            raise ValueError(f"--resume: no config.json in {out}; start the run without --resume")
        with open(cfg_path) as f:
            saved = json.load(f)
        cfg = PPOConfig.from_json(saved["hyperparameters"])
        found = list_checkpoints(os.path.join(out, "checkpoints"))
        if found:
            done, restore_path = found[-1]
    elif list_checkpoints(os.path.join(out, "checkpoints")):
        raise ValueError(f"out: {out} already holds checkpoints of a run; pass --resume to continue it, "
                         "or choose a new --out")
    devices = _device_info()
    cfg.validate(devices["local_device_count"])
    console.print(f"[bold]brax_ppo[/bold] task {cfg.task}: {devices['local_device_count']} local device(s) "
                  f"({devices['device_kind']}), {cfg.num_envs} envs ({cfg.num_envs // devices['local_device_count']} per device)")

    t_build = time.perf_counter()
    if env is None:
        env = make_env(cfg.task, split="train", **cfg.env_overrides)
    build_s = time.perf_counter() - t_build
    # a resumed run keeps the centre it started with, whatever the calibration says now
    center = (saved or {}).get("action_center_value") or action_center_for(cfg, env)
    law = saved.get("action_center_law") if saved is not None else action_center_law(cfg, env)
    scale = (saved or {}).get("action_scale_value") or action_scale_for(cfg, env)
    if law is not None or any(c != 0.0 for c in center) or any(k != 1.0 for k in scale):
        from diwbench.envs.wrappers import ResidualActionWrapper

        env = ResidualActionWrapper(env, center if law is None else center_controller(law), scale)
    if wrap_env_fn is None:
        wrap_env_fn = default_wrap_env_fn()
    episode_length = int(env.episode_limit)
    obs_size = {k: list(v) for k, v in env.observation_size.items()}
    from diwbench.envs.observation import STATE_KEY

    factory = network_factory(cfg, STATE_KEY if STATE_KEY in env.observation_size else "")
    segments = plan_segments(cfg)
    total = segments[-1]["start_step"] + segments[-1]["steps"]
    spu = cfg.steps_per_training_step / (cfg.num_minibatches * cfg.num_updates_per_batch)
    config_record = {
        "task": cfg.task, "hyperparameters": cfg.to_json(), "devices": devices, "versions": _versions(),
        "observation_size": obs_size, "action_size": int(env.action_size), "episode_length": episode_length,
        "action_center_value": list(center), "action_center_law": law, "action_scale_value": list(scale),
        "steps_per_training_step": cfg.steps_per_training_step, "total_steps": total, "segments": segments,
        "annealing": ("learning rate: linear to 0 per minibatch update (optax schedule given to Brax's Adam); "
                      "entropy cost: constant per segment at the linear schedule's midpoint value"),
        "network": "make_ppo_networks_vision: conv %s kernels %s strides %s VALID, flatten, dense %s, ReLU, %s actions%s%s"
                   % (list(cfg.conv_channels), list(cfg.conv_kernels), list(cfg.conv_strides), list(cfg.hidden_sizes),
                      cfg.action_distribution.replace("_", "-"),
                      f" (initial std {cfg.init_action_std:g}, state-independent, clipped to [-1, 1] by the env)"
                      if cfg.action_distribution == "normal" else "",
                      f"; actions added to the {cfg.action_center.replace('_', ' ')} action" if cfg.action_center != "zero" else "")
                   + (f" at {cfg.center_speed_factor:g}x its speed" if cfg.center_speed_factor != 1.0 else "")
                   + (f", scaled by {list(scale)} per channel" if any(k != 1.0 for k in scale) else ""),
    }
    os.makedirs(out, exist_ok=True)
    if saved is None:
        _write_json(cfg_path, config_record)
    else:  # keep the original record; note where and on what the run was continued
        saved.setdefault("resumes", []).append({"from_step": done, "devices": devices, "versions": _versions(),
                                                "time": time.strftime("%Y-%m-%dT%H:%M:%S")})
        _write_json(cfg_path, saved)
    legs = _legs(segments, done)
    if resume:
        console.print(f"resuming at step {done:,} of {total:,} ({len(legs)} training call(s) left)"
                      + (f" from {restore_path}" if restore_path else " (no checkpoint yet: from the start)"))

    log = RunLog(out, total, done, console=console, progress=progress)
    t0 = time.perf_counter()
    params = None
    train_walltime = 0.0
    last_metrics: dict[str, Any] = {}
    try:
        for leg in legs:
            lr = LinearLR(cfg.learning_rate, leg["leg_start"], total, spu)
            start, seg_i, ent = leg["leg_start"], leg["index"], leg["entropy_cost"]

            def progress_fn(step, metrics, start=start, seg_i=seg_i, ent=ent, lr=lr):
                g = start + int(step)
                log.record(g, metrics, {"segment": seg_i, "learning_rate": lr.at(g), "entropy_cost": ent})
                if any(k.startswith("training/") for k in metrics):
                    log.flush(plot=False)  # the epoch's checkpoint is written: keep the CSV in step

            epochs = leg["leg_epochs"]
            kwargs = dict(
                environment=env, num_timesteps=leg["leg_steps"], wrap_env=True, vision=True,
                num_envs=cfg.num_envs, episode_length=episode_length, action_repeat=1, wrap_env_fn=wrap_env_fn,
                learning_rate=lr, entropy_cost=ent, discounting=cfg.discounting,
                unroll_length=cfg.unroll_length, batch_size=cfg.batch_size, num_minibatches=cfg.num_minibatches,
                num_updates_per_batch=cfg.num_updates_per_batch, normalize_observations=False,
                reward_scaling=cfg.reward_scaling, clipping_epsilon=cfg.clipping_epsilon, gae_lambda=cfg.gae_lambda,
                max_grad_norm=cfg.max_grad_norm, normalize_advantage=cfg.normalize_advantage,
                vf_loss_coefficient=cfg.vf_loss_coefficient, network_factory=factory,
                seed=cfg.seed + 1_000_003 * (start // cfg.steps_per_training_step),
                num_evals=1 if epochs == 1 else epochs + 1, run_evals=cfg.num_eval_envs > 0,
                num_eval_envs=max(cfg.num_eval_envs, 1), deterministic_eval=True,
                log_training_metrics=True, progress_fn=progress_fn,
                save_checkpoint_path=os.path.join(out, "checkpoints", f"leg_{start:012d}"),
            )
            if params is not None:
                kwargs["restore_params"] = params
            elif restore_path is not None:
                kwargs["restore_checkpoint_path"] = restore_path
            _, params, metrics = ppo.train(**kwargs)
            last_metrics = {k: float(np.asarray(v)) for k, v in metrics.items() if np.ndim(v) == 0}
            train_walltime += last_metrics.get("training/walltime", 0.0)
            log.flush(plot=leg is not legs[-1])
    finally:
        log.close()
    wall = time.perf_counter() - t0
    steps_run = total - done
    last_step, last_dir = latest_checkpoint(os.path.join(out, "checkpoints"))
    summary = {
        "task": cfg.task, "out": os.path.abspath(out), "total_steps": total, "steps_this_call": steps_run,
        "resumed_from_step": done, "wall_s": wall, "env_build_s": build_s,
        "steps_per_s": steps_run / wall if wall > 0 else None,
        "train_walltime_s": train_walltime,
        "train_steps_per_s": steps_run / train_walltime if train_walltime > 0 else None,
        "devices": devices["local_device_count"], "device_kind": devices["device_kind"],
        "platform": devices["platform"], "segments": len(segments),
        "final_episode_reward": log.reward if math.isfinite(log.reward) else None,
        "final_metrics": last_metrics, "checkpoint": last_dir, "checkpoint_step": last_step,
    }
    _write_json(os.path.join(out, "summary.json"), summary)
    return summary, params


def action_center_for(cfg: PPOConfig, env) -> list[float]:
    """The action (env units, [-1, 1] each) that the policy's actions are added to: for
    "path_planner" the calibrated path planner's (speed from `baselines.calibration` times
    cfg.center_speed_factor, offset 0), for "zero" zeros; for "flow_estimate" the law's action
    where it estimates the planned flow (the same; `action_center_law` gives the law). ValueError naming the option when the
    task has no calibration or the scaled speed leaves the env's range."""
    if cfg.action_center == "zero":
        return [0.0] * int(env.action_size)
    from baselines import calibration
    from baselines.path_planner import action_for

    try:
        speed = calibration.speed_for(env)
    except (ValueError, AttributeError) as err:  # AttributeError: not a diwbench print env
        raise ValueError(f"action_center 'path_planner' needs the path planner's calibrated speed of the task "
                         f"({err}); or train with --action-center zero") from None
    speed *= cfg.center_speed_factor
    try:
        action = action_for(speed, 0.0)
    except ValueError as err:
        raise ValueError(f"center_speed_factor {cfg.center_speed_factor}: the centre's speed {speed:.3f} mm/s is out "
                         f"of range ({err})") from None
    return [float(a) for a in np.asarray(action)]


def action_center_law(cfg: PPOConfig, env) -> dict[str, Any] | None:
    """For action_center "flow_estimate", the law the policy's actions are added to as a JSON
    record (`baselines.flow_estimate.centre_record`, centred on cfg.center_speed_factor x the
    calibrated planner speed; config.json's `action_center_law`); None for a fixed centre."""
    if cfg.action_center != "flow_estimate":
        return None
    from baselines import flow_estimate

    try:
        return flow_estimate.centre_record(env, centre_factor=cfg.center_speed_factor)
    except AttributeError as err:  # not a diwbench print env
        raise ValueError(f"action_center 'flow_estimate' needs a diwbench outline env ({err})") from None


def center_controller(law: dict[str, Any]) -> Callable:
    """center(obs) -> (..., 2): the action of the law a run's actions are added to, from its
    config.json record (`action_center_law`); ValueError naming the record if it is unknown."""
    from baselines import flow_estimate

    if isinstance(law, dict) and law.get("law") == "flow_estimate":
        return flow_estimate.from_record(law)
    raise ValueError(f"action_center_law {law!r}: unknown law (this version knows 'flow_estimate')")


def action_scale_for(cfg: PPOConfig, env) -> list[float]:
    """The per-channel scale of the policy's action (`ResidualActionWrapper`): cfg.action_scale,
    or 1 for every channel. ValueError if its length is not the env's action size."""
    n = int(env.action_size)
    if cfg.action_scale is None:
        return [1.0] * n
    if len(cfg.action_scale) != n:
        raise ValueError(f"action_scale has {len(cfg.action_scale)} values, but the task's env has {n} action "
                         f"channels (speed, offset): give one per channel, e.g. --action-scale 1,0")
    return [float(k) for k in cfg.action_scale]


def _write_json(path: str, obj: Any) -> None:
    """Atomic JSON write (diwbench.bench.common.write_json) of `obj` made JSON-safe."""
    from baselines.evaluation_stats import json_safe
    from diwbench.bench.common import write_json

    write_json(path, json_safe(obj))


# --------------------------------------------------------------------------------------------
# evaluation

SPLITS = {"heldout": "held_out", "held_out": "held_out", "held-out": "held_out", "train": "train", "all": "all"}


@functools.lru_cache(maxsize=8)
def paired_policy(baseline_fn: Callable, policy_fn: Callable, n: int) -> Callable:
    """policy_fn(obs, key) -> actions for a batch of 2n envs: rows [0, n) act with the
    baseline, rows [n, 2n) with the policy (both compute on every row; rows are selected).
    Cached, so that printing the same pair again (another seed) reuses its compilation."""
    import jax.numpy as jnp

    first = jnp.arange(2 * n) < n

    def both(obs, key):
        a = jnp.where(first[:, None], baseline_fn(obs, key), policy_fn(obs, key))
        return a.astype(jnp.float32)

    return both


def print_paired(env, first_fn: Callable, second_fn: Callable, max_slices: int | None, seed: int, console,
                 progress: bool, label: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], float]:
    """Print the first `max_slices` slices of `env` (all if None) with both controllers in one
    batch of 2n envs (`paired_policy`): each slice's two prints share their reset key,
    fold_in(PRNGKey(seed), slice), and so their flow noise. Returns the per-slice results of
    each (`print_slices`' arrays, first n rows and last n rows) and the wall time (s); `label`
    names the pair in the line printed on `console`, with a progress bar if `progress`."""
    import jax

    from diwbench.evaluate import print_slices, progress_bar

    n = int(env.n_slices)
    if max_slices is not None:
        if max_slices < 1:
            raise ValueError(f"max_slices must be >= 1, got {max_slices}")
        n = min(n, max_slices)
    idx = np.arange(n)
    console.print(f"{label}: {n} slices in one batch of {2 * n}")
    t0 = time.perf_counter()
    with progress_bar(console, int(env.episode_limit), 2 * n, enabled=progress) as on_chunk:
        res = print_slices(env, paired_policy(first_fn, second_fn, n), np.concatenate([idx, idx]),
                           jax.random.PRNGKey(seed), on_chunk=on_chunk)
    wall = time.perf_counter() - t0
    first = {k: np.asarray(v)[:n] for k, v in res.items() if np.ndim(v) >= 1}
    second = {k: np.asarray(v)[n:] for k, v in res.items() if np.ndim(v) >= 1}
    return first, second, wall


def evaluate(checkpoint: str, split: str = "held_out", task: str | None = None, max_slices: int | None = None,
             seed: int = 0, png: str | None = None, env=None, baseline_fn: Callable | None = None,
             console=None, progress: bool = True, action_scale: Sequence[float] | None = None) -> dict[str, Any]:
    """Print every slice of `split` with the path-planner baseline and with the policy under the
    same flow-noise draws; per-slice offsets, improvement (baseline - policy, mm) and the paired
    t-test. Both controllers run in one batch of 2n envs (`print_slices` on the slice indices
    listed twice), so each slice's two prints share their reset key, fold_in(key, slice), and
    with it the flow-noise draws; one compilation serves both. env, baseline_fn: overrides;
    progress: a progress bar of control steps and finished prints (on `console`); action_scale:
    evaluate with this per-channel scale instead of the run's (`load_policy`)."""
    from baselines.evaluation_stats import paired_improvement, paired_slices, plot_improvement, summary_title
    from diwbench.evaluate import flow_tracking_summary

    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    policy = load_policy(checkpoint, deterministic=True, action_scale=action_scale)
    run = policy.run or {}
    task = task or run.get("task")
    if env is None:
        if not task:
            raise ValueError(f"task: no config.json found above {checkpoint}; pass --task")
        env = make_env(task, split=SPLITS[split], **run_env_overrides(run))
    policy.check_env(env)
    if baseline_fn is None:
        from baselines.path_planner import make_policy

        baseline_fn = make_policy(env)
    from rich.console import Console

    console = console or Console(stderr=True)
    base, pol, wall = print_paired(env, baseline_fn, policy.batched, max_slices, seed, console, progress,
                                   f"[bold]eval[/bold] {task} {SPLITS[split]}: baseline, PPO step {policy.step:,}")
    n = len(base["average_offset_mm"])
    infill = env.task == "infill" and "height_std_um" in base  # as baselines.compare tells it
    metrics = ["average_offset_mm"] + [m for m in ("under_mm", "over_mm", "steps", "done", "return", "score", "mean_speed_mm_s")
                                   if m in base]
    metrics += ["height_std_um"] if infill else []
    stats, improvement, table = paired_slices(base, pol, names=("baseline", "policy"), metrics=metrics)
    result: dict[str, Any] = {
        "task": task, "split": SPLITS[split], "checkpoint": policy.step_dir, "checkpoint_step": policy.step,
        "seed": seed, "n_slices": n, "wall_s": wall, "average_offset": stats,
        "action_scale": None if policy.action_scale is None else policy.action_scale.tolist(),
        "action_center_law": policy.center_law,
        "mean_speed_mm_s": {"baseline": float(np.mean(base["mean_speed_mm_s"])),
                            "policy": float(np.mean(pol["mean_speed_mm_s"]))},
        "flow_tracking": {"baseline": flow_tracking_summary(base), "policy": flow_tracking_summary(pol)},
        "slices": table,
    }
    if infill:
        result["height_std_um"] = paired_improvement(base["height_std_um"], pol["height_std_um"])
    if png:
        plot_improvement(improvement, png, labels=[str(i) for i in range(n)],
                         title=summary_title(f"{task} {SPLITS[split]}: baseline - PPO", stats))
        result["png"] = png
    return result


# --------------------------------------------------------------------------------------------
# command line


def _positive_or_none(value: float | None) -> float | None:
    """A command-line value where <= 0 means "off" (None)."""
    return value if value is not None and value > 0 else None


def _ints(text: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}")
    return vals


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, e.g. 1,0; got {text!r}") from None


def _env_override(text: str) -> tuple[str, Any]:
    from diwbench.registry import parse_override

    try:
        return parse_override(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    d = PPOConfig(task="")
    parser = argparse.ArgumentParser(prog="python -m baselines.brax_ppo",
                                     description="Brax PPO baseline: train (default), eval or export")
    sub = parser.add_subparsers(dest="command")
    t = sub.add_parser("train", help="train a policy (the default command)")
    t.add_argument("--task", help="task id, e.g. Outline-Noisy-v0 (required unless --resume)")
    t.add_argument("--num-timesteps", type=int, default=d.num_timesteps, help="environment steps (default 4e6)")
    t.add_argument("--num-envs", type=int, default=d.num_envs, help="parallel envs, divisible by the device count")
    t.add_argument("--seed", type=int, default=d.seed)
    t.add_argument("--out", default=None, help="run directory (default runs/<task>-s<seed>)")
    t.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    t.add_argument("--json", metavar="FILE", help="also write the summary to this JSON file")
    t.add_argument("--learning-rate", type=float, default=d.learning_rate, help="initial, annealed linearly to 0")
    t.add_argument("--entropy-cost", type=float, default=d.entropy_cost, help="initial, annealed linearly to 0")
    t.add_argument("--discounting", type=float, default=d.discounting)
    t.add_argument("--gae-lambda", type=float, default=d.gae_lambda)
    t.add_argument("--clipping-epsilon", type=float, default=d.clipping_epsilon)
    t.add_argument("--unroll-length", type=int, default=d.unroll_length)
    t.add_argument("--batch-size", type=int, default=d.batch_size)
    t.add_argument("--num-minibatches", type=int, default=d.num_minibatches)
    t.add_argument("--num-updates-per-batch", type=int, default=d.num_updates_per_batch)
    t.add_argument("--max-grad-norm", type=float, default=d.max_grad_norm, help="<= 0: no clipping")
    t.add_argument("--anneal-segments", type=int, default=d.anneal_segments,
                   help="training calls over which the entropy cost steps down (default 10)")
    t.add_argument("--epochs-per-segment", type=int, default=d.epochs_per_segment,
                   help="checkpoints per segment (default 1)")
    t.add_argument("--num-eval-envs", type=int, default=d.num_eval_envs,
                   help="> 0: also run Brax's deterministic evaluator with this many envs per epoch")
    t.add_argument("--conv-channels", type=_ints, default=d.conv_channels, help="e.g. 32,64,64")
    t.add_argument("--conv-kernels", type=_ints, default=d.conv_kernels, help="e.g. 8,4,3")
    t.add_argument("--conv-strides", type=_ints, default=d.conv_strides, help="e.g. 4,2,1")
    t.add_argument("--hidden", type=_ints, default=d.hidden_sizes, help="dense layer sizes, e.g. 512")
    t.add_argument("--action-distribution", default=d.action_distribution, choices=["normal", "tanh_normal"],
                   help="Gaussian clipped by the env, state-independent std (default), or Brax's tanh-normal")
    t.add_argument("--init-action-std", type=float, default=d.init_action_std,
                   help="initial std of the 'normal' policy's actions in [-1, 1] (default 0.3)")
    t.add_argument("--policy-init-scale", type=float, default=d.policy_init_scale,
                   help="gain of the action head's orthogonal init (default 0.01, near-zero initial actions); "
                        "<= 0: Brax's lecun_uniform")
    t.add_argument("--action-mean-clip", type=float, default=d.action_mean_clip,
                   help="bound of the Gaussian policy's mean, soft-saturated (default 1); <= 0: unbounded")
    t.add_argument("--action-center", default=d.action_center, choices=list(ACTION_CENTERS),
                   help="actions are corrections to the calibrated path planner's (default), to the flow-estimate "
                        "law's (baselines.flow_estimate; needs its --env overrides) or absolute (zero)")
    t.add_argument("--center-speed-factor", type=float, default=d.center_speed_factor, metavar="F",
                   help="with --action-center path_planner or flow_estimate: centre the actions on F x the "
                        "planner's calibrated speed (default 1; in [0.5, 1.5])")
    t.add_argument("--action-scale", type=_floats, default=d.action_scale, metavar="S_SPEED,S_OFFSET",
                   help="reach of the policy's action per channel, in [0, 1] (default 1,1); 1,0: speed only, "
                        "the offset stays on the planned path")
    t.add_argument("--env", type=_env_override, action="append", default=[], metavar="KEY=VALUE",
                   help="an override for diwbench.make (JSON value), repeatable")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    e = sub.add_parser("eval", help="held-out evaluation against the path-planner baseline")
    e.add_argument("--checkpoint", required=True, help="run dir, checkpoints dir, a checkpoint step dir or a policy bundle")
    e.add_argument("--split", default="heldout", choices=sorted(SPLITS))
    e.add_argument("--task", help="task id (default: the run's)")
    e.add_argument("--slices", type=int, help="evaluate only the first N slices of the split")
    e.add_argument("--seed", type=int, default=0, help="seed of the flow-noise draws")
    e.add_argument("--baseline-speed", type=float, metavar="MM_S",
                   help="baseline at this constant speed (mm/s) instead of the calibrated path planner")
    e.add_argument("--action-scale", type=_floats, default=None, metavar="S_SPEED,S_OFFSET",
                   help="evaluate with this per-channel scale instead of the run's (1,0: the policy's speed "
                        "with the offset on the planned path; 0,1: its offset at the planner's speed)")
    e.add_argument("--json", metavar="OUT")
    e.add_argument("--png", metavar="OUT", help="bar chart of the improvement per slice")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    x = sub.add_parser("export", help="write the last policy of a run as one file (baselines.policy_bundle)")
    x.add_argument("--checkpoint", required=True, help="run dir, checkpoints dir or a checkpoint step dir")
    x.add_argument("--out", help="bundle file to write (default <run>/policy.tar.gz)")
    x.add_argument("--json", metavar="OUT", help="also write the summary (path, bytes, sha256, step) here")
    return parser


def parse_args(argv: list[str]) -> tuple[argparse.ArgumentParser, argparse.Namespace]:
    """Parse the command line; `train` is the subcommand when none is named."""
    argv = list(argv)
    if not argv or argv[0] not in ("train", "eval", "export", "-h", "--help"):
        argv = ["train"] + argv
    parser = build_parser()
    return parser, parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    parser, args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return _main(parser, args)
    except ValueError as err:  # bad arguments, checked before any training: say which, no traceback
        print(f"{parser.prog}: error: {err}", file=sys.stderr)
        return 2


def _main(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    if args.command == "eval":
        baseline_fn = None
        if args.baseline_speed is not None:
            from baselines.path_planner import constant_policy

            baseline_fn = constant_policy(args.baseline_speed, 0.0)
        result = evaluate(args.checkpoint, split=args.split, task=args.task, max_slices=args.slices,
                          seed=args.seed, png=args.png, baseline_fn=baseline_fn, progress=not args.no_progress,
                          action_scale=args.action_scale)
    elif args.command == "export":
        from baselines import policy_bundle

        result = policy_bundle.export(args.checkpoint, args.out)
    else:
        if not args.task and not args.resume:
            parser.error("--task is required (unless --resume)")
        if args.resume and not args.out:
            parser.error("--resume needs --out, the run directory to continue")
        out = args.out or os.path.join("runs", f"{args.task}-s{args.seed}")
        cfg = PPOConfig(
            task=args.task or "", num_timesteps=args.num_timesteps, num_envs=args.num_envs, seed=args.seed,
            learning_rate=args.learning_rate, entropy_cost=args.entropy_cost, discounting=args.discounting,
            gae_lambda=args.gae_lambda, clipping_epsilon=args.clipping_epsilon, unroll_length=args.unroll_length,
            batch_size=args.batch_size, num_minibatches=args.num_minibatches,
            num_updates_per_batch=args.num_updates_per_batch,
            max_grad_norm=_positive_or_none(args.max_grad_norm),
            anneal_segments=args.anneal_segments, epochs_per_segment=args.epochs_per_segment,
            num_eval_envs=args.num_eval_envs, conv_channels=args.conv_channels, conv_kernels=args.conv_kernels,
            conv_strides=args.conv_strides, hidden_sizes=args.hidden, init_action_std=args.init_action_std,
            action_distribution=args.action_distribution, env_overrides=dict(args.env),
            policy_init_scale=_positive_or_none(args.policy_init_scale),
            action_center=args.action_center, center_speed_factor=args.center_speed_factor,
            action_mean_clip=_positive_or_none(args.action_mean_clip),
            action_scale=args.action_scale,
        )
        result = train(cfg, out, resume=args.resume, progress=not args.no_progress)
    from baselines.evaluation_stats import json_safe

    result = json_safe(result)
    print(json.dumps(result, indent=2))
    if args.json:
        _write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
