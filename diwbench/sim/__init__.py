"""The DIW deposition simulator on MuJoCo MJX (see docs/architecture.md)."""

from diwbench.sim.config import NozzleGeometry, SimConfig
from diwbench.sim.materials import MATERIALS, Material, get_material
from diwbench.sim.simulator import Simulator
from diwbench.sim.state import SimState

__all__ = ["MATERIALS", "Material", "NozzleGeometry", "SimConfig", "SimState", "Simulator", "get_material"]
