"""diwbench: closed-loop control of direct ink writing (DIW), simulated on MuJoCo MJX and JAX.

Units throughout: millimetres (mm), seconds (s), grams (g); volumes in mm^3, pressures in Pa
(1 Pa = 1 g/(mm s^2)), viscosities in Pa s (1 Pa s = 1 g/(mm s)).
"""

from diwbench._quiet import quiet_optional_imports as _quiet_optional_imports

_quiet_optional_imports()

__version__ = "0.1.0"


def make(task_id: str, **overrides):
    """Build a registered task's environment (see `diwbench.registry.make`)."""
    from diwbench import envs as _envs  # noqa: F401  (registers the tasks with Brax)
    from diwbench.registry import make as _make

    return _make(task_id, **overrides)


def task_ids() -> list[str]:
    """The registered task ids (`diwbench tasks` lists them with their settings)."""
    from diwbench.registry import task_ids as _ids

    return _ids()
