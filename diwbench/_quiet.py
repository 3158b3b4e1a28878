"""Silence import-time chatter of optional back ends that diwbench does not use.

MJX's `mujoco.mjx.warp` prints "Failed to import warp: ..." and "Failed to import
mujoco_warp: ..." to stdout at import when the optional MuJoCo Warp back end is absent. diwbench
uses MJX's JAX back end only, so for our users that is noise, and on stdout it breaks every
command whose stdout is JSON (`python -m diwbench.bench sim > out.json`). A finder on
`sys.meta_path` runs that one module's import with stdout captured and passes on any other
line it printed; nothing else is touched, and nothing is imported early.
"""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import io
import sys

_NOISY_MODULE = "mujoco.mjx.warp"


def _is_noise(line: str) -> bool:
    return line.startswith("Failed to import warp") or line.startswith("Failed to import mujoco_warp")


class _QuietLoader(importlib.abc.Loader):
    """Wraps a loader: runs the module with stdout captured, re-prints what is not noise."""

    def __init__(self, inner):
        self.inner = inner

    def create_module(self, spec):
        return self.inner.create_module(spec)

    def exec_module(self, module):
        buffer = io.StringIO()
        try:
            with contextlib.redirect_stdout(buffer):
                self.inner.exec_module(module)
        finally:
            kept = [line for line in buffer.getvalue().splitlines() if not _is_noise(line)]
            if kept:
                print("\n".join(kept))


class _QuietFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name != _NOISY_MODULE:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        if spec is not None and spec.loader is not None:
            spec.loader = _QuietLoader(spec.loader)
        return spec


def quiet_optional_imports() -> None:
    """Install the finder once (a no-op if the module is already imported)."""
    if _NOISY_MODULE in sys.modules or any(isinstance(f, _QuietFinder) for f in sys.meta_path):
        return
    sys.meta_path.insert(0, _QuietFinder())
