"""diwbench: closed-loop control of direct ink writing (DIW), simulated on MuJoCo MJX and JAX.

Units throughout: millimetres (mm), seconds (s), grams (g); volumes in mm^3, pressures in Pa
(1 Pa = 1 g/(mm s^2)), viscosities in Pa s (1 Pa s = 1 g/(mm s)).
"""

from diwbench._quiet import quiet_optional_imports as _quiet

_quiet()

__version__ = "0.1.0"
