"""The policy and value networks of a PPO run: Brax's vision networks with the paper's
architecture, every choice set explicitly."""

from __future__ import annotations

import functools
from typing import Callable

from baselines.brax_ppo.config import PPOConfig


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
        `init_action_std` says. The first proof runs used it; their sampled actions were
        dominated by this noise (docs/results.md).

    Mean bound (`cfg.action_mean_clip`, default 1, "normal" only): the mean is
    c * m / (1 + |m|) of the head's output m (Brax's `mean_clip_scale`), so it stays inside
    (-c, c). Without it, an outline run's mean left the action box by 13 to 24 std in its first two
    training steps (docs/results.md); out there every sample clips to the
    same action, so the advantages cannot tell the samples apart and pull the mean back.

    Action head (`cfg.policy_init_scale`, default 0.01): its kernel starts orthogonal with
    this gain, as in Stable-Baselines3's PPO (the paper's), so the initial policy's mean is
    close to 0 whatever it sees: with `action_center="path_planner"` the untrained policy prints
    as the baseline does, plus its exploration noise. None keeps Brax's lecun_uniform (our runs
    before this default; initial |mean| about 0.12 on real views).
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
