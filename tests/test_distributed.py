"""A run over several hosts (diwbench.distributed): its settings from flags or the environment,
and two processes on this machine that form one distributed PPO run of a tiny configuration."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from diwbench import distributed

HERE = Path(__file__).resolve().parent


def test_settings_from_arguments_environment_or_cluster(monkeypatch):
    for var in (*distributed.ENV.values(), "SLURM_JOB_ID", "OMPI_COMM_WORLD_SIZE", "PMI_SIZE"):
        monkeypatch.delenv(var, raising=False)
    assert distributed.settings() is None  # one process
    assert distributed.settings("h0:1234", 2, 1) == {"coordinator": "h0:1234", "num_processes": 2, "process_id": 1}
    monkeypatch.setenv("DIWBENCH_COORDINATOR", "h0:99")
    monkeypatch.setenv("DIWBENCH_NUM_PROCESSES", "4")
    monkeypatch.setenv("DIWBENCH_PROCESS_ID", "3")
    assert distributed.settings() == {"coordinator": "h0:99", "num_processes": 4, "process_id": 3}
    assert distributed.settings(process_id=0)["process_id"] == 0  # a flag wins over the environment
    monkeypatch.setenv("DIWBENCH_PROCESS_ID", "x")
    with pytest.raises(ValueError, match=r"\$DIWBENCH_PROCESS_ID must be an integer"):
        distributed.settings()
    for var in distributed.ENV.values():
        monkeypatch.delenv(var)
    with pytest.raises(ValueError, match="missing --num-processes, --process-id"):
        distributed.settings("h0:1")
    with pytest.raises(ValueError, match=r"--process-id must be in \[0, 2\)"):
        distributed.settings("h0:1", 2, 2)
    with pytest.raises(ValueError, match="HOST:PORT"):
        distributed.settings("h0", 2, 0)
    monkeypatch.setenv("SLURM_JOB_ID", "7")
    assert distributed.settings() == {}  # JAX reads the cluster's own settings


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


PROCESS_TIMEOUT_S = 240  # each process; the run takes about a minute on 2 cores


def _process_script(port: int, rank: int, out: str) -> str:
    # a hung process prints every thread's stack to stderr before the test kills it
    return textwrap.dedent(f"""
        import faulthandler, json, sys
        faulthandler.dump_traceback_later({PROCESS_TIMEOUT_S - 30}, exit=True)
        sys.path.insert(0, {str(HERE)!r})
        from diwbench import distributed
        place = distributed.initialize("localhost:{port}", 2, {rank})
        from test_baselines_brax_ppo import FakePixelEnv
        from baselines.brax_ppo import PPOConfig
        from baselines.brax_ppo.train import train
        cfg = PPOConfig(task="fake", num_timesteps=64, num_envs=4, unroll_length=4, batch_size=4, num_minibatches=2,
                        num_updates_per_batch=1, conv_channels=(4,), conv_kernels=(4,), conv_strides=(4,),
                        hidden_sizes=(8,), action_center="zero", anneal_segments=1)
        summary = train(cfg, {out!r}, env=FakePixelEnv(), progress=False)
        print("RESULT", json.dumps({{"place": place, "summary": summary}}), flush=True)
    """)


def _run_processes(scripts: list[str], env: dict[str, str], logs: Path, timeout: float) -> list[tuple[int, str, str]]:
    """Run the scripts side by side; (returncode, stdout, stderr) of each. Past `timeout`
    seconds, kill every one still running and fail with each process's stderr tail."""
    logs.mkdir()
    files, procs = [], []
    try:
        for rank, script in enumerate(scripts):
            out, err = open(logs / f"{rank}.out", "w+"), open(logs / f"{rank}.err", "w+")
            files += [out, err]
            procs.append(subprocess.Popen([sys.executable, "-c", script], env=env, stdout=out, stderr=err, text=True))
        deadline = time.monotonic() + timeout
        while any(p.poll() is None for p in procs) and time.monotonic() < deadline:
            time.sleep(0.5)
        hung = [rank for rank, p in enumerate(procs) if p.poll() is None]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
        for f in files:
            f.flush()
    runs = [(p.returncode, (logs / f"{r}.out").read_text(), (logs / f"{r}.err").read_text())
            for r, p in enumerate(procs)]
    for f in files:
        f.close()
    if hung:
        pytest.fail(f"process(es) {hung} still running after {timeout:.0f} s, killed\n" + _tails(runs))
    return runs


def _tails(runs: list[tuple[int, str, str]], chars: int = 3000) -> str:
    return "\n".join(f"--- process {rank} (exit {rc}), stderr tail:\n{err[-chars:]}"
                      for rank, (rc, _, err) in enumerate(runs))


@pytest.mark.slow
def test_two_processes_form_one_distributed_training_run(tmp_path):
    port, out = _free_port(), str(tmp_path / "run")
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": " ".join([os.environ.get("XLA_FLAGS", ""), "--xla_force_host_platform_device_count=1"]).strip()}
    runs = _run_processes([_process_script(port, rank, out) for rank in (0, 1)], env, tmp_path / "logs",
                          PROCESS_TIMEOUT_S)
    assert all(rc == 0 for rc, _, _ in runs), _tails(runs)
    results = []
    for _, stdout, _ in runs:
        lines = [x for x in stdout.splitlines() if x.startswith("RESULT ")]
        assert lines, _tails(runs)
        results.append(json.loads(lines[-1][len("RESULT "):]))
    for rank, r in enumerate(results):
        assert r["place"] == {"process_count": 2, "process_index": rank, "device_count": 2, "local_device_count": 1}
        s = r["summary"]
        assert s["devices"] == 2 and s["local_devices"] == 1 and s["processes"] == 2 and s["process_index"] == rank
        assert s["total_steps"] == s["steps_this_call"] == 64  # both trained the whole run, together
    lead, other = results[0]["summary"], results[1]["summary"]
    assert lead["checkpoint_step"] == 64 and other["checkpoint"] is None and other["checkpoint_step"] is None
    assert lead["final_metrics"] and other["final_metrics"] == {}  # Brax reports on process 0 alone
    record = json.loads((tmp_path / "run" / "config.json").read_text())
    assert record["devices"]["process_count"] == 2 and record["devices"]["device_count"] == 2
    assert record["devices"]["process_index"] == 0  # process 0 writes the run's files
    written = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert written["process_index"] == 0 and written["checkpoint"] == lead["checkpoint"]
    # the checkpoint process 0 wrote alone is complete and loads in a single process
    from diwbench.control import checkpoint

    policy = checkpoint.load_policy(out)
    assert policy.step == 64
