"""MJX's print about the absent Warp back end does not reach stdout (which carries JSON)."""

from __future__ import annotations

import subprocess
import sys
import types

from diwbench import _quiet


def test_importing_the_simulator_prints_nothing():
    res = subprocess.run([sys.executable, "-c", "import diwbench, diwbench.sim.simulator"],
                         capture_output=True, text=True, check=True)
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
