"""Suite-wide setup: JAX's persistent compilation cache.

Many test files compile the same programs (the tiny tasks' env step, the planner's print), each
in its own xdist worker. With the cache on disk, a program compiled once (taking >= 1 s) is
loaded by every later test and worker instead of compiled again: about 90 s less of a 2-core
suite, cold. It lives in pytest's cache folder (.pytest_cache/d/, git-ignored); the key holds
the jax version, backend and program, so a stale entry is never used. JAX_COMPILATION_CACHE_DIR
set in the environment takes precedence; `pytest -p no:cacheprovider` leaves the cache off.
"""

from __future__ import annotations

import os


def pytest_configure(config):
    if os.environ.get("JAX_COMPILATION_CACHE_DIR") or getattr(config, "cache", None) is None:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", str(config.cache.mkdir("jax-compilation-cache")))
