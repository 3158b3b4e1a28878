"""baselines.brax_ppo: annealing plan, config checks, a tiny end-to-end run on Outline-Tiny-v0
(train, checkpoint round trip, eval on two slices, policy latency benchmark, the exported
policy bundle), and a two-device
run with resume on a small fake pixel env (in a subprocess, so that XLA can be told to make two
host devices before jax starts)."""

from __future__ import annotations

import argparse
import csv
import glob
import json
import math
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

from baselines.brax_ppo import LinearLR, PPOConfig, plan_segments
from baselines.brax_ppo import cli as ppo_cli
from baselines.brax_ppo import evaluate as ppo_evaluate
from baselines.brax_ppo import networks as diw_networks
from baselines.brax_ppo import schedule as ppo_schedule
from baselines.brax_ppo import train as ppo_train
from diwbench.control import checkpoint

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)


class FakePixelEnv(Env):
    """A cheap pixel env with the diwbench interface: a bright blob at a per-slice target,
    reward -|action - target|, done after `episode_limit` steps."""

    def __init__(self, size: int = 16, episode_limit: int = 8, n_slices: int = 4):
        self.size, self.episode_limit, self.n_slices = size, episode_limit, n_slices

    @property
    def observation_size(self):
        return {"pixels/view": (self.size, self.size, 3)}

    @property
    def action_size(self):
        return 2

    @property
    def backend(self):
        return "fake"

    def _obs(self, target):
        g = (jnp.arange(self.size) + 0.5) / self.size * 2 - 1
        img = jnp.exp(-((g[None, :] - target[0]) ** 2 + (g[:, None] - target[1]) ** 2) / 0.1)
        return {"pixels/view": jnp.stack([img, img, img], -1).astype(jnp.float32)}

    def reset_to(self, rng, slice_index):
        target = jnp.stack([jnp.cos(slice_index * 1.3), jnp.sin(slice_index * 1.3)]) * 0.7
        return State(pipeline_state=None, obs=self._obs(target), reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics={"average_offset_mm": jnp.zeros(())}, info={"target": target, "t": jnp.zeros(())})

    def reset(self, rng):
        return self.reset_to(rng, jax.random.randint(rng, (), 0, self.n_slices))

    def step(self, state, action):
        err = jnp.mean(jnp.abs(action - state.info["target"]))
        t = state.info["t"] + 1
        done = (t >= self.episode_limit).astype(jnp.float32)
        return state.replace(reward=-err, done=done, metrics={**state.metrics, "average_offset_mm": err},
                             info={**state.info, "t": t})


# unit ----------------------------------------------------------------------------------------


def test_paper_defaults():
    c = PPOConfig(task="Outline-v0")
    assert c.num_timesteps == 4_000_000 and c.discounting == 0.99
    assert c.learning_rate == 3e-4 and c.entropy_cost == 0.01
    assert c.conv_channels == (32, 64, 64) and c.conv_kernels == (8, 4, 3) and c.conv_strides == (4, 2, 1)
    assert c.hidden_sizes == (512,)


def test_network_is_mnih_2015():
    """Conv 32x8x8/4, 64x4x4/2, 64x3x3/1 (VALID: 84 -> 20 -> 9 -> 7), flatten 3136, dense 512."""
    net = diw_networks.network_factory(PPOConfig(task="x"))({"pixels/view": (84, 84, 3)}, 2)
    shapes = [a.shape for a in jax.tree_util.tree_leaves(jax.eval_shape(net.policy_network.init, jax.random.PRNGKey(0)))]
    kernels = [s for s in shapes if len(s) == 4]
    dense = [s for s in shapes if len(s) == 2]
    assert sorted(kernels) == sorted([(8, 8, 3, 32), (4, 4, 32, 64), (3, 3, 64, 64)])
    assert sorted(dense) == sorted([(3136, 512), (512, 2)])  # the means of 2 actions (std: a parameter)
    vshapes = jax.eval_shape(net.value_network.init, jax.random.PRNGKey(0))
    assert sorted(s.shape for s in jax.tree_util.tree_leaves(vshapes) if s.ndim == 2) == sorted([(3136, 512), (512, 1)])


@pytest.mark.slow
@pytest.mark.parametrize("std", [0.3, 1.0])
def test_initial_action_noise_is_the_configured_std(std):
    """The default Gaussian policy starts with the configured, state-independent std."""
    net = diw_networks.network_factory(PPOConfig(task="x", init_action_std=std))({"pixels/view": (84, 84, 3)}, 2)
    params = net.policy_network.init(jax.random.PRNGKey(0))
    obs = {"pixels/view": jax.random.uniform(jax.random.PRNGKey(1), (3, 84, 84, 3))}
    out = net.policy_network.apply(None, params, obs)
    scale = net.parametric_action_distribution.create_dist(out).scale
    np.testing.assert_allclose(np.asarray(scale), std, rtol=1e-5)
    assert scale.shape == (3, 2)


def test_tanh_normal_is_still_available():
    net = diw_networks.network_factory(PPOConfig(task="x", action_distribution="tanh_normal"))({"pixels/view": (84, 84, 3)}, 2)
    shapes = jax.tree_util.tree_leaves(jax.eval_shape(net.policy_network.init, jax.random.PRNGKey(0)))
    assert (512, 4) in [s.shape for s in shapes]  # mean and scale of 2 actions from the last layer


@pytest.mark.parametrize("field,value", [("init_action_std", 0.0), ("action_distribution", "beta")])
def test_bad_action_noise_is_named(field, value):
    with pytest.raises(ValueError, match=field):
        PPOConfig(task="x", **{field: value}).validate()


def test_initial_policy_acts_near_zero():
    """The action head starts orthogonal with gain 0.01 (SB3's): the untrained policy's mean is
    near 0 for any view, so a residual policy starts as the path planner."""
    from brax.training.agents.ppo import networks as ppo_networks

    obs = {"pixels/view": jax.random.uniform(jax.random.PRNGKey(3), (8, 84, 84, 3))}
    net = diw_networks.network_factory(PPOConfig(task="x"))({"pixels/view": (84, 84, 3)}, 2)
    params = (None, net.policy_network.init(jax.random.PRNGKey(0)), None)
    mean, _ = ppo_networks.make_inference_fn(net)(params, deterministic=True)(obs, jax.random.PRNGKey(0))
    assert mean.shape == (8, 2) and float(jnp.max(jnp.abs(mean))) < 0.05, mean


def test_gaussian_mean_stays_inside_its_bound():
    """With action_mean_clip 1 the mean is soft-saturated into (-1, 1) however large the head's
    output (the session-6 run's mean reached -19 without it)."""
    from brax.training.agents.ppo import networks as ppo_networks

    obs = {"pixels/view": jax.random.uniform(jax.random.PRNGKey(4), (8, 84, 84, 3))}
    for clip, bounded in ((1.0, True), (None, False)):
        net = diw_networks.network_factory(PPOConfig(task="x", action_mean_clip=clip, policy_init_scale=None))(
            {"pixels/view": (84, 84, 3)}, 2)
        pp = net.policy_network.init(jax.random.PRNGKey(0))
        pp = jax.tree_util.tree_map(lambda w: w * 30.0, pp)  # a head driven far out
        mean, _ = ppo_networks.make_inference_fn(net)((None, pp, None), deterministic=True)(obs, jax.random.PRNGKey(0))
        assert bool(jnp.all(jnp.abs(mean) < 1.0)) == bounded, (clip, float(jnp.max(jnp.abs(mean))))


def test_runs_from_before_residual_policies_keep_absolute_actions():
    old = PPOConfig.from_json({"task": "Outline-Noisy-v0", "num_envs": 1024})
    assert old.action_center == "zero" and old.policy_init_scale is None and old.action_mean_clip is None
    new = PPOConfig.from_json(PPOConfig(task="x").to_json())
    assert new.action_center == "path_planner" and new.policy_init_scale == 0.01


def test_residual_action_wrapper_adds_the_center_and_clips():
    from diwbench.envs.wrappers import ResidualActionWrapper

    env = ResidualActionWrapper(FakePixelEnv(), [0.5, -0.25])
    st = env.reset_to(jax.random.PRNGKey(0), 1)
    target = st.info["target"]
    for a in ([0.0, 0.0], [0.8, -0.9], [-0.2, 0.1]):
        got = env.step(st, jnp.asarray(a))
        sent = np.clip(np.asarray(a) + [0.5, -0.25], -1.0, 1.0)
        np.testing.assert_allclose(float(got.reward), -np.mean(np.abs(sent - np.asarray(target))), rtol=1e-6)
    for bad in ([0.5], [2.0, 0.0], [float("nan"), 0.0]):
        with pytest.raises(ValueError, match="center must be 2 finite values"):
            ResidualActionWrapper(FakePixelEnv(), bad)


def test_residual_action_scale_limits_each_channel():
    from diwbench.envs.wrappers import ResidualActionWrapper

    env = ResidualActionWrapper(FakePixelEnv(), [0.5, -0.25], [1.0, 0.0])
    st = env.reset_to(jax.random.PRNGKey(0), 1)
    target = np.asarray(st.info["target"])
    for a in ([0.3, 0.9], [-0.2, -1.0]):
        sent = np.clip([0.5 + a[0], -0.25], -1.0, 1.0)  # scale 0: the offset channel stays at its centre
        got = env.step(st, jnp.asarray(a))
        np.testing.assert_allclose(float(got.reward), -np.mean(np.abs(sent - target)), rtol=1e-6)
    for bad in ([1.0], [1.0, -0.5], [1.0, 2.0], [float("nan"), 1.0]):
        with pytest.raises(ValueError, match="scale must be 2 values in"):
            ResidualActionWrapper(FakePixelEnv(), [0.0, 0.0], bad)
    for bad in ((1.0, 1.5), (0.0, 0.0), (), (True, 1.0)):
        with pytest.raises(ValueError, match="action_scale"):
            PPOConfig(task="x", action_scale=bad).validate()
    with pytest.raises(ValueError, match="action_scale has 3 values"):
        ppo_train.action_scale_for(PPOConfig(task="x", action_scale=(1.0, 0.0, 1.0)), FakePixelEnv())
    assert ppo_train.action_scale_for(PPOConfig(task="x"), FakePixelEnv()) == [1.0, 1.0]
    assert ppo_cli.parse_args(["--task", "x", "--action-scale", "1,0"])[1].action_scale == (1.0, 0.0)


@pytest.mark.slow
def test_speed_only_run_never_moves_the_offset(tmp_path):
    """--action-scale 1,0: the run records the scale and its loaded policy keeps the offset channel
    at the centre, whatever it sees."""
    cfg = PPOConfig(task="fake", num_timesteps=32, num_envs=4, unroll_length=4, batch_size=4, num_minibatches=2,
                    num_updates_per_batch=1, conv_channels=(4,), conv_kernels=(4,), conv_strides=(4,),
                    hidden_sizes=(8,), action_center="zero", action_scale=(1.0, 0.0), anneal_segments=1,
                    policy_init_scale=None)
    out = str(tmp_path / "run")
    ppo_train.train(cfg, out, env=FakePixelEnv(), progress=False)
    with open(os.path.join(out, "config.json")) as f:
        assert json.load(f)["action_scale_value"] == [1.0, 0.0]
    policy = checkpoint.load_policy(out)
    np.testing.assert_allclose(policy.action_scale, [1.0, 0.0])
    obs = {"pixels/view": jax.random.uniform(jax.random.PRNGKey(3), (5, 16, 16, 3))}
    a = np.asarray(policy.batched(obs, jax.random.PRNGKey(0)))
    assert a.shape == (5, 2) and np.all(a[:, 1] == 0.0) and np.ptp(a[:, 0]) > 0
    # the evaluation's diagnostic override: the other channel alone
    b = np.asarray(checkpoint.load_policy(out, action_scale=(0.0, 1.0)).batched(obs, jax.random.PRNGKey(0)))
    assert np.all(b[:, 0] == 0.0) and np.ptp(b[:, 1]) > 0
    with pytest.raises(ValueError, match="action_scale must be 2 values"):
        checkpoint.load_policy(out, action_scale=(1.0, 2.0))


class FakeStateEnv(FakePixelEnv):
    """FakePixelEnv whose target is shown only in a "state" vector (the pixels are blank)."""

    @property
    def observation_size(self):
        return {"pixels/view": (self.size, self.size, 3), "state": (2,)}

    def _obs(self, target):
        return {"pixels/view": jnp.zeros((self.size, self.size, 3), jnp.float32), "state": target.astype(jnp.float32)}


@pytest.mark.slow
def test_a_state_vector_reaches_both_networks_and_the_loaded_policy(tmp_path):
    """An env that observes a "state" vector (observe_action) gets networks that read it: the
    loaded policy's action changes with the vector alone."""
    cfg = PPOConfig(task="fake", num_timesteps=32, num_envs=4, unroll_length=4, batch_size=4, num_minibatches=2,
                    num_updates_per_batch=1, conv_channels=(4,), conv_kernels=(4,), conv_strides=(4,),
                    hidden_sizes=(8,), action_center="zero", anneal_segments=1, policy_init_scale=None)
    out = str(tmp_path / "run")
    ppo_train.train(cfg, out, env=FakeStateEnv(), progress=False)
    with open(os.path.join(out, "config.json")) as f:
        assert json.load(f)["observation_size"] == {"pixels/view": [16, 16, 3], "state": [2]}
    policy = checkpoint.load_policy(out)
    pixels = jnp.zeros((3, 16, 16, 3), jnp.float32)
    state = jnp.array([[-0.9, 0.0], [0.0, 0.5], [0.9, -0.9]], jnp.float32)
    a = np.asarray(policy.batched({"pixels/view": pixels, "state": state}, jax.random.PRNGKey(0)))
    assert a.shape == (3, 2) and np.ptp(a[:, 0]) > 0 and np.ptp(a[:, 1]) > 0
    policy.check_env(FakeStateEnv())
    with pytest.raises(ValueError, match="reads observations .*'state'.*observe_action=true"):
        policy.check_env(FakePixelEnv())  # an env without the state vector: named, not a JAX KeyError


def test_path_planner_center_needs_a_calibration():
    with pytest.raises(ValueError, match="--action-center zero"):
        ppo_train.action_center_for(PPOConfig(task="fake"), FakePixelEnv())
    assert ppo_train.action_center_for(PPOConfig(task="fake", action_center="zero"), FakePixelEnv()) == [0.0, 0.0]
    with pytest.raises(ValueError, match="action_center must be one of"):
        PPOConfig(task="x", action_center="baseline").validate()
    with pytest.raises(ValueError, match="policy_init_scale"):
        PPOConfig(task="x", policy_init_scale=-1.0).validate()
    with pytest.raises(ValueError, match="action_mean_clip"):
        PPOConfig(task="x", action_mean_clip=0.0).validate()


def test_segments_anneal_entropy_linearly():
    c = PPOConfig(task="x", num_timesteps=1000, batch_size=4, unroll_length=5, num_minibatches=5,
                  num_envs=4, anneal_segments=4)  # 100 steps per training step, 10 training steps
    segs = plan_segments(c)
    total = segs[-1]["start_step"] + segs[-1]["steps"]
    assert total == 1000 and len(segs) == 4
    assert [s["training_steps"] for s in segs] == [3, 3, 2, 2]
    mids = [s["start_step"] + s["steps"] / 2 for s in segs]
    np.testing.assert_allclose([s["entropy_cost"] for s in segs], [0.01 * (1 - m / total) for m in mids])
    assert all(a["entropy_cost"] > b["entropy_cost"] for a, b in zip(segs, segs[1:]))
    # fewer training steps than segments: one segment per training step
    assert len(plan_segments(PPOConfig(task="x", num_timesteps=150, batch_size=4, unroll_length=5,
                                       num_minibatches=5, num_envs=4, anneal_segments=10))) == 2
    # resume plans: what is left after 300 steps (the end of segment 0)
    legs = ppo_schedule._legs(segs, 300)
    assert [leg["leg_start"] for leg in legs] == [300, 600, 800]


def test_linear_lr_schedule():
    lr = LinearLR(3e-4, start_step=500, total_steps=1000, steps_per_update=10)
    assert float(lr) == pytest.approx(1.5e-4)  # what Brax logs: the rate at the leg's start
    assert float(lr(0)) == pytest.approx(1.5e-4)
    assert float(lr(25)) == pytest.approx(3e-4 * 0.25)
    assert float(lr(100)) == 0.0 and lr.at(2000) == 0.0
    import optax

    opt = optax.adam(lr)  # Brax's own optimizer takes it as a schedule
    state = opt.init(jnp.zeros(2))
    upd, _ = opt.update(jnp.ones(2), state)
    np.testing.assert_allclose(np.asarray(upd), -1.5e-4, rtol=1e-3)


def test_config_errors_name_the_argument():
    with pytest.raises(ValueError, match=r"num_envs \(6\) must be divisible by the number of devices \(4\)"):
        PPOConfig(task="x", num_envs=6, batch_size=8).validate(device_count=4)
    with pytest.raises(ValueError, match="batch_size"):
        PPOConfig(task="x", num_envs=4, batch_size=6).validate(device_count=4)
    with pytest.raises(ValueError, match="num_minibatches"):
        PPOConfig(task="x", num_envs=16, batch_size=4, num_minibatches=2).validate()
    with pytest.raises(ValueError, match="conv_kernels"):
        PPOConfig(task="x", conv_kernels=(8, 4)).validate()
    with pytest.raises(ValueError, match="discounting"):
        PPOConfig(task="x", discounting=1.5).validate()


def test_center_speed_factor_scales_the_planners_speed(monkeypatch):
    from diwbench.control import calibration
    from diwbench.control.planner import action_for

    monkeypatch.setattr(calibration, "speed_for", lambda env, path=None: 1.2)
    cfg = PPOConfig(task="fake", center_speed_factor=1.125).validate()
    np.testing.assert_allclose(ppo_train.action_center_for(cfg, FakePixelEnv()), np.asarray(action_for(1.35)), rtol=1e-6)
    assert ppo_train.action_center_for(PPOConfig(task="fake"), FakePixelEnv())[0] == pytest.approx(float(action_for(1.2)[0]))
    with pytest.raises(ValueError, match="center_speed_factor must be in"):
        PPOConfig(task="x", center_speed_factor=2.0).validate()
    with pytest.raises(ValueError, match="needs action_center 'path_planner'"):
        PPOConfig(task="x", center_speed_factor=1.1, action_center="zero").validate()
    monkeypatch.setattr(calibration, "speed_for", lambda env, path=None: 1.92)
    with pytest.raises(ValueError, match="center_speed_factor 1.125: the centre.s speed 2.160 mm/s is out of range"):
        ppo_train.action_center_for(cfg, FakePixelEnv())
    _, a = ppo_cli.parse_args(["--task", "Outline-v0", "--center-speed-factor", "1.1"])
    assert a.center_speed_factor == 1.1


def test_cli_train_is_the_default_subcommand():
    _, a = ppo_cli.parse_args(["--task", "Outline-v0", "--num-envs", "8", "--hidden", "64,32"])
    assert a.command == "train" and a.task == "Outline-v0" and a.num_envs == 8 and a.hidden == (64, 32)
    _, e = ppo_cli.parse_args(["eval", "--checkpoint", "d", "--split", "heldout", "--json", "o.json"])
    assert e.command == "eval" and e.checkpoint == "d" and e.json == "o.json"


def test_train_takes_a_reward_form_and_an_ink_as_env_overrides(tmp_path, capsys):
    """The studies' training commands: `--env reward=FORM` reaches the env (a wrong form is
    refused by name before any training), an ink is a task of its own or `--env material=INK`."""
    _, a = ppo_cli.parse_args(["--task", "Outline-Noisy-Low-v1", "--env", "reward=immediate", "--env",
                               "std_weight=300"])
    assert a.task == "Outline-Noisy-Low-v1" and dict(a.env) == {"reward": "immediate", "std_weight": 300}
    for form in ("privileged", "immediate", "delayed"):
        env = ppo_train.make_env("Outline-Tiny-v0", reward=form, material="high")
        assert env.reward_form == form and env.sim.config.material.name == "high" and env.split == "train"
    code = ppo_cli.main(["--task", "Outline-Tiny-v0", "--env", "reward=late", "--out", str(tmp_path / "run"),
                         "--no-progress"])
    assert code == 2 and "override reward must be one of ['privileged', 'immediate', 'delayed']" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


# end to end on Outline-Tiny-v0 -----------------------------------------------------------------

TINY = dict(
    task="Outline-Tiny-v0", num_timesteps=128, num_envs=4, unroll_length=8, batch_size=8, num_minibatches=2,
    num_updates_per_batch=1, anneal_segments=1, conv_channels=(4,), conv_kernels=(8,), conv_strides=(8,),
    hidden_sizes=(16,), env_overrides={"pool_size": 64, "substeps": 4, "travel_substeps": 2, "episode_limit": 12},
    action_center="path_planner",
)
TINY_SPEED = 0.8  # the tiny task has no calibration: the fixture gives its path planner 0.8 mm/s


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A tiny run, given a relative run directory (Orbax writes only to absolute paths, so
    the trainer must make it absolute; the summary's paths show that it did)."""
    base = str(tmp_path_factory.mktemp("ppo_tiny"))
    from diwbench.control import calibration

    cfg = PPOConfig(**TINY)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(base)
        mp.setattr(calibration, "speed_for", lambda env, path=None: TINY_SPEED)
        summary, params = ppo_train.train_with_params(cfg, "run", progress=False)
    return os.path.join(base, "run"), cfg, summary, params


@pytest.mark.slow
def test_tiny_training_run_dir(tiny_run):
    out, cfg, summary, _ = tiny_run
    assert summary["total_steps"] == 128 and summary["devices"] == jax.local_device_count()
    losses = {k: v for k, v in summary["final_metrics"].items() if k.endswith("_loss")}
    assert {"training/policy_loss", "training/v_loss", "training/entropy_loss", "training/total_loss"} <= set(losses)
    assert all(math.isfinite(v) for v in losses.values()), losses
    with open(os.path.join(out, "config.json")) as f:
        config = json.load(f)
    assert config["task"] == "Outline-Tiny-v0" and config["hyperparameters"]["num_envs"] == 4
    assert config["devices"]["local_device_count"] == jax.local_device_count()
    assert "jax" in config["versions"] and "brax" in config["versions"]
    assert config["observation_size"] == {"pixels/view": [84, 84, 3]}
    from diwbench.control.planner import action_for

    np.testing.assert_allclose(config["action_center_value"], np.asarray(action_for(TINY_SPEED)), rtol=1e-6)
    with open(os.path.join(out, "progress.csv")) as f:
        rows = list(csv.DictReader(f))
    assert rows and int(rows[-1]["step"]) == 128 and "entropy_cost" in rows[0]
    assert glob.glob(os.path.join(out, "tensorboard", "events.out.tfevents.*"))
    assert os.path.getsize(os.path.join(out, "training_curve.png")) > 1000
    assert summary["checkpoint"].startswith(os.path.join(out, "checkpoints"))


@pytest.mark.slow
def test_tiny_checkpoint_loads_to_the_trained_actions(tiny_run):
    from brax.training.agents.ppo import networks as ppo_networks

    out, cfg, summary, params = tiny_run
    obs = {"pixels/view": jax.random.uniform(jax.random.PRNGKey(5), (2, 84, 84, 3))}
    net = diw_networks.network_factory(cfg)({"pixels/view": (84, 84, 3)}, 2)
    expected, _ = ppo_networks.make_inference_fn(net)(params, deterministic=True)(obs, jax.random.PRNGKey(0))
    from diwbench.control.planner import action_for

    center = np.asarray(action_for(TINY_SPEED))  # a residual policy: the network's output is a correction
    expected = jnp.clip(expected + center, -1.0, 1.0)
    policy = checkpoint.load_policy(out)
    np.testing.assert_allclose(policy.action_center, center)
    assert policy.step == 128
    for i in range(2):
        a = policy(jax.tree_util.tree_map(lambda x: np.asarray(x[i]), obs))
        assert a.shape == (2,) and bool(jnp.all(jnp.abs(a) <= 1.0))
        np.testing.assert_allclose(np.asarray(a), np.asarray(expected[i]), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(policy.batched(obs, jax.random.PRNGKey(1))), np.asarray(expected),
                               rtol=1e-5, atol=1e-6)


def test_policy_actions_are_clipped_to_the_action_box():
    """A Gaussian policy's mean may leave [-1, 1]; Policy clips it as the environment does."""
    def infer(obs, key):
        n = obs["pixels/view"].shape[0]
        return jnp.tile(jnp.array([[3.0, -0.5]]), (n, 1)), {}

    policy = checkpoint.Policy(infer, "step", 0, {"pixels/view": (84, 84, 3)}, True)
    np.testing.assert_allclose(np.asarray(policy({"pixels/view": np.zeros((84, 84, 3))})), [1.0, -0.5])
    batch = policy.batched({"pixels/view": jnp.zeros((3, 84, 84, 3))}, jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.asarray(batch), [[1.0, -0.5]] * 3)


@pytest.mark.slow
def test_tiny_eval_two_slices(tiny_run, tmp_path):
    from diwbench.control.planner import constant_policy

    out, cfg, _, _ = tiny_run
    png = str(tmp_path / "improvement.png")
    # the tiny task has no baseline calibration: a constant 1 mm/s path planner
    res = ppo_evaluate.evaluate(out, split="all", max_slices=2, png=png, baseline_fn=constant_policy(1.0))
    assert res["n_slices"] == 2 and res["split"] == "all" and res["checkpoint_step"] == 128
    sl = res["slices"]
    b, p = np.array(sl["baseline_average_offset_mm"]), np.array(sl["policy_average_offset_mm"])
    assert b.shape == p.shape == (2,) and np.all(np.isfinite(b)) and np.all(np.isfinite(p))
    np.testing.assert_allclose(sl["improvement_mm"], b - p)
    assert res["average_offset"]["n"] == 2
    assert res["average_offset"]["mean_improvement"] == pytest.approx(float(np.mean(b - p)))
    assert os.path.getsize(png) > 1000
    np.testing.assert_allclose(sl["baseline_mean_speed_mm_s"], [1.0, 1.0], rtol=1e-5)
    assert res["mean_speed_mm_s"]["baseline"] == pytest.approx(1.0, rel=1e-5)
    assert res["mean_speed_mm_s"]["policy"] == pytest.approx(float(np.mean(sl["policy_mean_speed_mm_s"])))
    assert set(res["flow_tracking"]) == {"baseline", "policy"}  # a noise-free task: the factor never moves
    assert res["flow_tracking"]["baseline"]["gain"] == [None, None]
    from diwbench.jsonio import json_safe

    json.dumps(json_safe(res), allow_nan=False)


@pytest.mark.slow
def test_policy_latency_benchmark(tiny_run):
    from diwbench.bench import BENCHMARKS
    from diwbench.bench import policy as bench_policy

    assert BENCHMARKS["policy"][0] == "diwbench.bench.policy"
    out, _, _, _ = tiny_run
    res = bench_policy.run(argparse.Namespace(checkpoint=out, repeats=20, warmup=2, stochastic=False, json=None))
    assert res["benchmark"] == "policy" and res["checkpoint_step"] == 128
    assert 0 < res["p50_ms"] <= res["p99_ms"] and res["device_only"]["calls"] == 20


# policy bundle (brax_ppo export) ---------------------------------------------------------------


def _dir_bytes(path: str) -> int:
    return sum(os.path.getsize(os.path.join(r, f)) for r, _, fs in os.walk(path) for f in fs)


@pytest.mark.slow
def test_exported_bundle_acts_as_the_run(tiny_run, tmp_path):
    """One file that loads to the run's actions, config and step, and does without the value
    network; every tool that takes a run takes it."""
    import tarfile

    from diwbench.bench import policy as bench_policy
    from diwbench.control import spec as controllers

    out, cfg, summary, _ = tiny_run
    path = str(tmp_path / "tiny.policy.tar.gz")
    rc = ppo_cli.main(["export", "--checkpoint", out, "--out", path, "--json", str(tmp_path / "x.json")])
    assert rc == 0
    info = json.load(open(tmp_path / "x.json"))
    assert info["bundle"] == path and info["step"] == 128 and info["bytes"] == os.path.getsize(path)
    assert len(info["sha256"]) == 64 and info["task"] == "Outline-Tiny-v0"
    with tarfile.open(path) as tar:
        names = tar.getnames()
    assert "diwbench_policy.json" in names and "config.json" in names
    assert any(n.endswith("/000000000128/ppo_network_config.json") for n in names), names
    assert not any(n.endswith(".partial") for n in os.listdir(tmp_path))
    # the value network is left out: the bundle is smaller than the checkpoint it came from
    assert os.path.getsize(path) < 0.75 * _dir_bytes(summary["checkpoint"])

    from_run, from_file = checkpoint.load_policy(out), checkpoint.load_policy(path)
    assert from_file.step == 128 and from_file.step_dir == path
    assert from_file.run == from_run.run and from_file.observation_size == from_run.observation_size
    np.testing.assert_allclose(from_file.action_center, from_run.action_center)
    obs = {"pixels/view": jax.random.uniform(jax.random.PRNGKey(7), (3, 84, 84, 3))}
    key = jax.random.PRNGKey(0)
    np.testing.assert_array_equal(np.asarray(from_file.batched(obs, key)), np.asarray(from_run.batched(obs, key)))
    single = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), obs)
    np.testing.assert_array_equal(np.asarray(from_file(single)), np.asarray(from_run(single)))

    # the tools: controller strings, the env overrides the run was trained with, the latency bench
    assert controllers.is_checkpoint(path) and not controllers.is_checkpoint(str(tmp_path / "x.json"))
    assert controllers.checkpoint_overrides([path]) == checkpoint.run_env_overrides(from_run.run)
    assert checkpoint.run_env_overrides(from_run.run)["pool_size"] == 64
    res = bench_policy.run(argparse.Namespace(checkpoint=path, repeats=5, warmup=1, stochastic=False, json=None))
    assert res["checkpoint"] == path and res["checkpoint_step"] == 128
    # the default name sits in the run directory
    default = checkpoint.export(out)
    assert default["bundle"] == os.path.join(out, "policy.tar.gz") and os.path.isfile(default["bundle"])
    os.remove(default["bundle"])


@pytest.mark.slow
def test_bundle_errors_name_the_file(tiny_run, tmp_path):
    import io
    import tarfile


    out, _, _, _ = tiny_run
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="no Brax PPO checkpoint"):
        checkpoint.export(str(empty))
    with pytest.raises(ValueError, match="folder does not exist"):
        checkpoint.export(out, str(tmp_path / "missing" / "p.tar.gz"))
    text = tmp_path / "notes.txt"
    text.write_text("not an archive")
    with pytest.raises(ValueError, match=r"notes.txt: a file that is not a policy bundle"):
        checkpoint.load_policy(str(text))
    # a tar archive without the manifest, and one of another format version
    stray = tmp_path / "stray.tar.gz"
    with tarfile.open(stray, "w:gz") as tar:
        data = b"{}"
        info = tarfile.TarInfo("config.json")
        info.size = len(data)
        tar.addfile(info, io.BytesIO(data))
    with pytest.raises(ValueError, match=r"stray.tar.gz: no diwbench_policy.json"):
        checkpoint.load_policy(str(stray))
    good = checkpoint.export(out, str(tmp_path / "good.tar.gz"))["bundle"]
    future = tmp_path / "future.tar.gz"
    with tarfile.open(good) as src, tarfile.open(future, "w:gz") as dst:
        for member in src.getmembers():
            f = src.extractfile(member) if member.isfile() else None
            if member.name == "diwbench_policy.json":
                manifest = json.load(f)
                manifest["version"] = 99
                data = json.dumps(manifest).encode()
                member.size, f = len(data), io.BytesIO(data)
            dst.addfile(member, f)
    with pytest.raises(ValueError, match=r"future.tar.gz: format version 99"):
        checkpoint.load_policy(str(future))
    # a bundle cut short in transfer
    cut = tmp_path / "cut.tar.gz"
    cut.write_bytes(open(good, "rb").read()[: os.path.getsize(good) // 2])
    with pytest.raises(ValueError, match=r"cut.tar.gz: "):
        checkpoint.load_policy(str(cut))
    assert ppo_cli.main(["export", "--checkpoint", str(empty)]) == 2
    with pytest.raises(ValueError, match="already a policy bundle"):
        checkpoint.export(good)


# two devices, resume (fake env) ----------------------------------------------------------------


def _two_device_script(out: str) -> str:
    code = textwrap.dedent(f"""
        import csv, json, os, sys
        sys.path.insert(0, {HERE!r})
        import jax
        assert jax.local_device_count() == 2, jax.devices()
        from test_baselines_brax_ppo import FakePixelEnv
        from baselines.brax_ppo import PPOConfig
        from baselines.brax_ppo import train as ppo_train
        from diwbench.control import checkpoint
        small = dict(task="fake", num_envs=4, unroll_length=4, batch_size=4, num_minibatches=2,
                     num_updates_per_batch=1, conv_channels=(4,), conv_kernels=(4,), conv_strides=(4,),
                     hidden_sizes=(8,), action_center="zero")
        try:
            PPOConfig(**{{**small, "num_envs": 3, "batch_size": 3}}).validate(jax.local_device_count())
            raise SystemExit("no error for 3 envs on 2 devices")
        except ValueError as e:
            assert "num_envs (3) must be divisible" in str(e), e
        cfg = PPOConfig(num_timesteps=64, anneal_segments=2, **small)
        out = {out!r}
        # a run cut short after its first segment (its checkpoint written) ...
        all_legs = ppo_train._legs
        ppo_train._legs = lambda segments, done: all_legs(segments, done)[:1]
        s = ppo_train.train(cfg, out, env=FakePixelEnv(), progress=False)
        ppo_train._legs = all_legs
        assert s["devices"] == 2 and s["total_steps"] == 64 and s["checkpoint_step"] == 32, s
        assert json.load(open(os.path.join(out, "config.json")))["devices"]["local_device_count"] == 2
        # ... resumed: only the second segment runs, from the first one's checkpoint
        r = ppo_train.train(PPOConfig(task="ignored"), out, resume=True, env=FakePixelEnv(), progress=False)
        assert r["resumed_from_step"] == 32 and r["steps_this_call"] == 32 and r["checkpoint_step"] == 64, r
        assert r["task"] == "fake"
        legs = sorted(os.listdir(os.path.join(out, "checkpoints")))
        assert legs == ["leg_000000000000", "leg_000000000032"], legs
        rows = list(csv.DictReader(open(os.path.join(out, "progress.csv"))))
        entropy = {{x["step"]: float(x["entropy_cost"]) for x in rows}}
        assert entropy == {{"32": 0.0075, "64": 0.0025}}, entropy  # 0.01 (1 - midpoint / 64)
        p = checkpoint.load_policy(out)
        a = p({{"pixels/view": jax.numpy.zeros((16, 16, 3))}})
        assert a.shape == (2,)
        print("OK")
    """)
    return code


@pytest.mark.slow
def test_two_devices_and_resume(tmp_path):
    out = str(tmp_path / "run")
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": " ".join([os.environ.get("XLA_FLAGS", ""), "--xla_force_host_platform_device_count=2"]).strip()}
    r = subprocess.run([sys.executable, "-c", _two_device_script(out)], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0 and "OK" in r.stdout, (r.stdout[-2000:], r.stderr[-4000:])
