"""The kernel profiler: trace events are attributed to the source lines that made them."""

from __future__ import annotations

import inspect

import jax
import jax.numpy as jnp
import pytest

from diwbench.bench import kernel_profile as kp


def _work(x):
    y = jnp.sort(x, axis=1)  # the costly line
    return jnp.sum(y * 2.0, axis=1)


def test_source_locations_name_our_lines():
    compiled = jax.jit(_work).lower(jnp.ones((64, 256))).compile()
    locs = kp.source_locations(compiled.as_text())
    line = inspect.getsource(_work).splitlines()[1].strip()
    lineno = _work.__code__.co_firstlineno + 1
    sources = {v["source"] for v in locs.values()}
    assert f"test_bench_kernel_profile.py:{lineno} _work" in sources, (line, sources)
    assert any(v["opcode"] == "sort" for v in locs.values())


@pytest.mark.slow
def test_profile_attributes_time_to_the_sort(tmp_path):
    x = jax.random.uniform(jax.random.PRNGKey(0), (256, 4096))
    compiled = jax.jit(_work).lower(x).compile()
    prof = kp.kernel_profile(compiled, lambda: jax.block_until_ready(compiled(x)), str(tmp_path), calls=2)
    assert prof["calls"] == 2 and prof["kernel_ms_per_call"] > 0
    top = prof["by_source"][0]
    assert top["source"].endswith(f":{_work.__code__.co_firstlineno + 1} _work")
    assert abs(sum(r["share"] for r in prof["by_source"]) - 1.0) < 1e-3


def test_summarize_sums_per_call_and_skips_containers():
    locs = {"fusion.1": {"op": "a", "opcode": "fusion", "source": "f.py:1 f"},
            "sort.2": {"op": "b", "opcode": "sort", "source": "f.py:2 f"},
            "while.3": {"op": "c", "opcode": "while", "source": "f.py:3 f"}}
    ev = [{"name": "fusion.1", "dur": 100.0, "process": "/host:CPU"},
          {"name": "fusion.1", "dur": 300.0, "process": "/host:CPU"},
          {"name": "sort.2", "dur": 600.0, "process": "/host:CPU"},
          {"name": "while.3", "dur": 5000.0, "process": "/host:CPU"},
          {"name": "python", "dur": 9000.0, "process": "/host:CPU"}]
    s = kp.summarize(ev, locs, calls=2)
    assert s["events_from"] == "host" and s["kernel_ms_per_call"] == pytest.approx(0.5)
    assert [r["source"] for r in s["by_source"]] == ["f.py:2 f", "f.py:1 f"]
    assert s["by_source"][1]["launches"] == 1
    dev = [{"name": "k", "dur": 50.0, "process": "/device:GPU:0", "args": {"hlo_op": "sort.2"}}] + ev
    d = kp.summarize(dev, locs, calls=1)
    assert d["events_from"] == "device" and d["by_kernel"][0]["kernel"] == "sort.2"
    assert d["kernel_ms_per_call"] == pytest.approx(0.05)


def test_missing_trace_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="trace.json.gz"):
        kp.trace_events(str(tmp_path))
    with pytest.raises(ValueError, match="calls"):
        kp.kernel_profile(None, lambda: None, str(tmp_path), calls=0)


@pytest.mark.slow
def test_bench_sim_writes_its_kernel_profile(tmp_path, monkeypatch):
    """`python -m diwbench.bench sim --profile DIR` keeps the by-source table in its JSON."""
    import json
    import os

    from diwbench.bench.__main__ import main

    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))  # restored after the test

    out = tmp_path / "sim.json"
    rc = main(["sim", "--particles", "64", "--envs", "1", "--repeats", "1", "--bed-cells", "192",
               "--profile", str(tmp_path / "prof"), "--profile-top", "5", "--json", str(out)])
    assert rc == 0
    result = json.loads(out.read_text())
    assert result["xla_gpu_command_buffers"].startswith("off")
    assert "--xla_gpu_enable_command_buffer=" in os.environ["XLA_FLAGS"]
    cell = result["cells"][0]
    prof = cell["profile"]
    assert 0 < len(prof["by_source"]) <= 5 and prof["kernel_ms_per_call"] > 0
    assert any(r["source"].startswith("diwbench/sim/") for r in prof["by_source"])
