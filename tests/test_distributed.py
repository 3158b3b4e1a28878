"""A run over several hosts (diwbench.distributed): its settings from flags or the environment,
and two processes on this machine that form one distributed PPO run of a tiny configuration."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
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


def _process_script(port: int, rank: int, out: str) -> str:
    return textwrap.dedent(f"""
        import json, sys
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
        print("RESULT", json.dumps({{"place": place, "summary": summary}}))
    """)


@pytest.mark.slow
def test_two_processes_form_one_distributed_training_run(tmp_path):
    port, out = _free_port(), str(tmp_path / "run")
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": " ".join([os.environ.get("XLA_FLAGS", ""), "--xla_force_host_platform_device_count=1"]).strip()}
    procs = [subprocess.Popen([sys.executable, "-c", _process_script(port, rank, out)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for rank in (0, 1)]
    results = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=900)
        assert p.returncode == 0, stderr[-3000:]
        line = [x for x in stdout.splitlines() if x.startswith("RESULT ")][-1]
        results.append(json.loads(line[len("RESULT "):]))
    for rank, r in enumerate(results):
        assert r["place"] == {"process_count": 2, "process_index": rank, "device_count": 2, "local_device_count": 1}
        assert r["summary"]["devices"] == 2 and r["summary"]["processes"] == 2
    assert results[0]["summary"]["checkpoint_step"] == 64 and results[1]["summary"]["checkpoint"] is None
    record = json.loads((tmp_path / "run" / "config.json").read_text())
    assert record["devices"]["process_count"] == 2 and record["devices"]["device_count"] == 2
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["process_index"] == 0  # process 0 writes
