"""Suite-wide setup: JAX's persistent compilation cache, and XLA's CPU compiler set for speed.

Many test files compile the same programs (the tiny tasks' env step, the planner's print), each
in its own xdist worker. With the cache on disk, a program compiled once (taking >= 1 s) is
loaded by every later test and worker instead of compiled again: about 90 s less of a 2-core
suite, cold. It lives in pytest's cache folder (.pytest_cache/d/, git-ignored); the key holds
the jax version, backend and program, so a stale entry is never used. JAX_COMPILATION_CACHE_DIR
set in the environment takes precedence; `pytest -p no:cacheprovider` leaves the cache off.

Most of the suite's time is XLA compiling for the CPU. `TEST_XLA_FLAGS` sets LLVM to -O1,
which compiles faster and changes only how the CPU code is generated, not what it computes (to
float rounding, within every test's tolerance). The flags are added to XLA_FLAGS unless
DIWBENCH_TEST_XLA_FLAGS=0 (then the suite compiles as users' programs do), and only if this
jaxlib's XLA accepts them (it aborts on an unknown flag; checked once, in a subprocess).

The suite also turned XLA's loop-fusion emitters off until 2026-12-19 (an env step compiled in
10.5 s instead of 17.7 s). That flag miscompiles on jaxlib 0.10.2's CPU backend: a vmapped
in-situ view of more than 4 envs repeats the first 4 envs' views (env b shows env b mod 4's
deposit), found when the mismatch fit's batch of 12 replays came back in fours. It is dropped,
and `tests/test_envs_observation.py::test_batched_views_match_single_views` guards against it.
"""

from __future__ import annotations

import os

TEST_XLA_FLAGS = ("--xla_backend_optimization_level=1",)


def _xla_accepts(flags: list[str]) -> bool:
    """True if this jaxlib's XLA starts with `flags` (XLA aborts the process on an unknown flag,
    so a jaxlib that renamed one must not take the whole suite down): ~2 s, in a subprocess."""
    import subprocess
    import sys

    env = {**os.environ, "XLA_FLAGS": " ".join(flags), "JAX_PLATFORMS": "cpu"}
    try:
        r = subprocess.run([sys.executable, "-c", "import jax; jax.devices()"], env=env, capture_output=True,
                           timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def _add_test_xla_flags() -> None:
    if os.environ.get("DIWBENCH_TEST_XLA_FLAGS", "1") == "0" or os.environ.get("PYTEST_XDIST_WORKER"):
        return  # off, or a worker: the controller process has set XLA_FLAGS for it already
    flags = os.environ.get("XLA_FLAGS", "").split()
    names = {f.split("=")[0] for f in flags}
    flags += [f for f in TEST_XLA_FLAGS if f.split("=")[0] not in names]  # the caller's own values win
    if _xla_accepts(flags):
        os.environ["XLA_FLAGS"] = " ".join(flags)
    else:
        print(f"tests/conftest.py: this jaxlib rejects {' '.join(TEST_XLA_FLAGS)}; compiling with XLA's defaults")


_add_test_xla_flags()  # at import: before any test initialises a JAX backend (XLA reads it then)


def pytest_configure(config):
    if os.environ.get("JAX_COMPILATION_CACHE_DIR") or getattr(config, "cache", None) is None:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", str(config.cache.mkdir("jax-compilation-cache")))
