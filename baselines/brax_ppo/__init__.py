"""PPO baseline on the diwbench environments, trained with Brax's `ppo.train`, unchanged.

    python -m baselines.brax_ppo --task Outline-Noisy-v0 --out runs/outline   # train (default)
    python -m baselines.brax_ppo --out runs/outline --resume                   # continue a run
    python -m baselines.brax_ppo eval --checkpoint runs/outline --split heldout --json e.json --png e.png
    python -m baselines.brax_ppo export --checkpoint runs/outline             # -> runs/outline/policy.tar.gz
    diwbench train --task Outline-Noisy-v0 --out runs/outline                  # the same as the first line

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
hand-written observer, the flow-estimate law (`diwbench.control.flow_estimate`), computed from the
same observation: residual RL, where the policy learns what the law gets wrong. `--action-center
zero` gives absolute actions.

A run directory (--out) holds config.json (hyper-parameters, plan, devices, versions),
progress.csv and TensorBoard event files (tensorboard/), Brax's Orbax checkpoints
(checkpoints/leg_<first step>/<steps into the leg>/, one per epoch), training_curve.png and
summary.json. `--resume` continues after the run's last checkpoint with its config.json.
`export` writes the last policy as one file (`diwbench.control.bundle`), which `eval`,
`diwbench.control.checkpoint.load_policy`, `diwbench evaluate --policy` and `diwbench bench
policy` take in place of the run; the library loads runs and bundles without this package.

The package, laid out as Brax's PPO is: `config` (PPOConfig, every hyper-parameter, checked),
`networks` (the vision networks), `schedule` (the annealing plan), `run_log` (progress.csv,
TensorBoard, the training curve), `train` (the run), `evaluate` (a run against the planner) and
`cli` (the command line). As in Brax, the run is `baselines.brax_ppo.train.train(cfg, out)`.

Every local device is used (Brax's pmap data parallelism over `jax.local_devices()`);
num_envs and batch_size must be divisible by the device count.
"""

from __future__ import annotations

from baselines.brax_ppo.config import ACTION_CENTERS, PPOConfig
from baselines.brax_ppo.schedule import LinearLR, plan_segments

__all__ = ["ACTION_CENTERS", "LinearLR", "PPOConfig", "plan_segments"]
