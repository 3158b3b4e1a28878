"""MJX's print about the absent Warp back end does not reach stdout (which carries JSON)."""

from __future__ import annotations

import subprocess
import sys
import types

from diwbench import _quiet

# Run first in the child: make `warp` and `mujoco_warp` unimportable, as on a machine without
# the Warp back end, so the tests below mean the same where Warp happens to be installed.
_HIDE_WARP = """
import importlib.abc, sys
class _NoWarp(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split('.')[0] in ('warp', 'mujoco_warp'):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, _NoWarp())
"""


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", _HIDE_WARP + code], capture_output=True, text=True, check=True)


def test_mjx_alone_prints_the_warp_notice():
    """The premise: without diwbench's finder, MJX prints its notice to stdout. If a MuJoCo
    release stops printing it, this fails, and diwbench._quiet can go."""
    assert "Failed to import" in _run("import mujoco.mjx").stdout


def test_importing_the_simulator_prints_nothing():
    res = _run("import diwbench, diwbench.sim.simulator")
    assert res.stdout == ""
    assert "Failed to import" not in res.stderr


def test_other_output_of_the_module_still_shows(capsys):
    class Loader:
        def create_module(self, spec):
            return None

        def exec_module(self, module):
            print("Failed to import warp: No module named 'warp'")
            print("something else")

    _quiet._QuietLoader(Loader()).exec_module(types.ModuleType("m"))
    assert capsys.readouterr().out == "something else\n"
