"""`diwbench bench closed-loop`: the latency of one closed-loop step on the host, frame to
command, stage by stage, as `diwbench print --camera` runs it.

Per step, from a camera frame in memory to the command acknowledged: `rectify` (the frame
onto the bed grid, `CameraCalibration.rectify`), `ink` (its ink density and the deposit it
shows), `observe` (the env's observation of that deposit, `PrintEnv.observe`, jit-compiled),
`policy` (the network on the observation, a batch of one, numpy out) and `command` (the G-code
of the step's move written to the stand-in firmware in memory and its `ok` read: the driver's
own cost; a serial link adds about 10 bits per character at its baud rate, some 3.5 ms for a
40-character G1 at 115200, and the firmware's reply time). `total` is the whole chain, timed
end to end. p50 / p99 / max in ms over `--steps` steps after `--warmup` (the first compiles).

The frames are the virtual camera's (`--camera-url`, 640 x 480 by default), rendered before
the timing starts: the camera's own latency (exposure, readout, transfer) is the camera's and
is logged by the print as each frame's age. The policy is the default policy network of the
PPO baseline (Brax's vision networks with the baseline's architecture: three convolutions of
32, 64, 64 channels, kernels 8, 4, 3, strides 4, 2, 1, a dense layer of 512, ReLU) with random
weights, which take as long as trained ones; `--policy` times any POLICY instead (a checkpoint,
a bundle, a law). The target of the closed loop: `total` p99 at most 50 ms on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from diwbench.bench.common import device_info

STAGES = ("rectify", "ink", "observe", "policy", "command", "total")
TARGET_P99_MS = 50.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="Outline-v0", help="the task whose bed and view are used (default Outline-v0)")
    parser.add_argument("--policy", default=None,
                        help="a POLICY to time (default: the PPO baseline's default network, random weights)")
    parser.add_argument("--camera-url", default="virtual://", help="the virtual camera's settings (default 640 x 480)")
    parser.add_argument("--steps", type=int, default=300, help="timed steps (default 300)")
    parser.add_argument("--warmup", type=int, default=10, help="untimed steps first (default 10)")
    parser.add_argument("--frames", type=int, default=8, help="distinct frames cycled through (default 8)")


def default_policy_network(env, seed: int = 0):
    """The PPO baseline's default policy network (module docstring) with random weights, as a
    batched policy_fn(obs, key) -> (n, 2) deterministic actions (the clipped mean)."""
    import jax
    import jax.numpy as jnp
    from brax.training import networks
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks_vision

    obs_size = {k: tuple(v) for k, v in env.observation_size.items()}
    nets = networks_vision.make_ppo_networks_vision(
        observation_size=obs_size, action_size=2, policy_hidden_layer_sizes=(512,), value_hidden_layer_sizes=(512,),
        activation=networks.ACTIVATION["relu"], cnn_output_channels=(32, 64, 64), cnn_kernel_size=(8, 4, 3),
        cnn_stride=(4, 2, 1), cnn_padding="valid", cnn_activation="relu", cnn_global_pool="none",
        cnn_max_pool=False, cnn_kernel_init_fn="lecun_normal", normalise_channels=False, distribution_type="normal",
        noise_std_type="log", init_noise_std=0.3, state_dependent_std=False, mean_clip_scale=1.0)
    params = nets.policy_network.init(jax.random.PRNGKey(seed))
    norm = running_statistics.init_state({k: specs.Array(v, jnp.float32) for k, v in obs_size.items()})

    def policy_fn(obs, key):
        out = nets.policy_network.apply(norm, params, obs)
        mean = out[0] if isinstance(out, tuple) else out[..., :2]  # (mean, log std) or the logits
        return jnp.clip(nets.parametric_action_distribution.postprocess(mean), -1.0, 1.0)

    return policy_fn


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms, np.float64)
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "mean_ms": float(a.mean()), "max_ms": float(a.max())}


def run(args: argparse.Namespace) -> dict:
    import jax

    import diwbench
    from diwbench.camera.observe import CameraObserver
    from diwbench.camera.virtual import StaticBed, calibrate_virtual, virtual_camera_from_url
    from diwbench.envs import route as route_lib
    from diwbench.printer import PrinterDriver
    from diwbench.printer.fake import FakeMarlin

    if args.steps < 1 or args.warmup < 1 or args.frames < 1:
        raise ValueError(f"--steps, --warmup and --frames must be >= 1, got {args.steps}, {args.warmup}, {args.frames}")
    if args.policy:
        from diwbench.control.spec import env_overrides_for, parse_policy

        env = diwbench.make(args.task, **env_overrides_for([args.policy]))
        policy_fn, info = parse_policy(args.policy, env)
    else:
        env = diwbench.make(args.task)
        policy_fn, info = default_policy_network(env), {"policy": "the PPO baseline's default network (random weights)"}
    cfg = env.sim.config
    bed = StaticBed(cfg.bed_size_mm, cfg.bed_cells)
    cam = virtual_camera_from_url(args.camera_url, bed)
    cal, _ = calibrate_virtual(cam, bed)
    observer = CameraObserver(env, cal)
    route = route_lib.take(env.routes, 0)
    rng = np.random.default_rng(0)
    frames, points = [], []
    for i in range(args.frames):  # beads on the bed, the nozzle somewhere along the route
        s = float(route.first_s) + (i + 0.5) / args.frames * float(route.total - route.first_s)
        xy = np.asarray(route_lib.point_at(route, s)[0])
        bed.heights = np.where(rng.random((cfg.bed_cells, cfg.bed_cells)) < 0.05, 0.15, 0.0).astype(np.float32)
        frames.append(cam.read().image)
        points.append((s, xy))
    bed.clear()
    policy = jax.jit(policy_fn)
    key = jax.random.PRNGKey(0)
    recent = np.tile(np.asarray(env._initial_action(), np.float32)[None], (env.action_history, 1))
    driver = PrinterDriver(FakeMarlin(planner_moves=1))
    driver.reset_line_numbers()
    z = float(cfg.print_height_mm)
    times = {k: [] for k in STAGES}
    for n in range(args.warmup + args.steps):
        frame, (s, xy) = frames[n % len(frames)], points[n % len(points)]
        t0 = time.perf_counter()
        bed_img = cal.rectify(frame)
        t1 = time.perf_counter()
        seen = observer.see_bed(bed_img)
        t2 = time.perf_counter()
        obs = observer.observation(seen.deposit_mm, 0, s, xy, recent)
        t3 = time.perf_counter()
        action = np.asarray(policy(jax.tree_util.tree_map(lambda v: v[None], obs), key))[0]
        t4 = time.perf_counter()
        driver.move_to((float(xy[0]), float(xy[1]), z), 0.2 + 0.9 * (float(np.clip(action[0], -1, 1)) + 1.0))
        t5 = time.perf_counter()
        if n >= args.warmup:
            for k, (a, b) in zip(STAGES, ((t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5), (t0, t5))):
                times[k].append(1e3 * (b - a))
    stages = {k: _stats(v) for k, v in times.items()}
    p99 = stages["total"]["p99_ms"]
    return {"benchmark": "closed-loop", **device_info(), "task": args.task, **info,
            "camera": {"url": args.camera_url, "width": int(frames[0].shape[1]), "height": int(frames[0].shape[0])},
            "bed_cells": int(cfg.bed_cells), "steps": args.steps, "stages": stages,
            "frame_to_command_p99_ms": p99, "target_p99_ms": TARGET_P99_MS, "meets_target": bool(p99 <= TARGET_P99_MS)}
