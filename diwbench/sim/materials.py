"""Ink materials: the parameters that set how a deposit flows, with low / medium / high presets.

Units: viscosity in Pa s (= g/(mm s)), yield stress in Pa (= g/(mm s^2)), density in g/mm^3.
"""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class Material:
    """A printable ink.

    Attributes:
      name: preset name.
      viscosity_pa_s: dynamic viscosity (Pa s). Sets the heightfield's thin-film spreading rate
        (mobility h^3 / (3 mu)); the particles in flight do not depend on it (their motion is
        set by gravity, contacts and the PBF density projection).
      yield_stress_pa: Bingham yield stress (Pa). The film flows only where the gravity-driven
        shear stress at its base, rho g h |grad h|, exceeds it: pastes stop, inks keep flowing.
      density_g_mm3: mass density (g/mm^3); 1.2e-3 is a typical filled ink.
      plate_friction: Coulomb friction coefficient of fresh material on the plate and deposit
        (position-based: a particle held up by d loses up to mu * d of its slide).
    """

    name: str
    viscosity_pa_s: float
    yield_stress_pa: float
    density_g_mm3: float = 1.2e-3
    plate_friction: float = 0.6

    def validate(self) -> None:
        _check_range("material.viscosity_pa_s", self.viscosity_pa_s, 1e-3, 1e7, "Pa s")
        _check_range("material.yield_stress_pa", self.yield_stress_pa, 0.0, 1e6, "Pa")
        _check_range("material.density_g_mm3", self.density_g_mm3, 1e-5, 1e-1, "g/mm^3")
        _check_range("material.plate_friction", self.plate_friction, 0.0, 10.0, "")


# The presets. Spreading time of a 0.6 mm wide, 0.25 mm high bead under gravity alone is about
# w^2 / D with D = rho g h^3 / (3 mu): ~9 s for `low` (the paper: low-viscosity material settles
# within about 15 s), ~90 s for `medium` until its yield stress stops it, and never for `high`,
# whose yield stress (30 Pa) exceeds the largest gravity stress a bead can make (~3 Pa).
MATERIALS: dict[str, Material] = {
    "low": Material("low", viscosity_pa_s=4.0, yield_stress_pa=0.0, plate_friction=0.3),
    "medium": Material("medium", viscosity_pa_s=40.0, yield_stress_pa=0.5, plate_friction=0.6),
    "high": Material("high", viscosity_pa_s=400.0, yield_stress_pa=30.0, plate_friction=1.0),
}


def get_material(name_or_material: str | Material) -> Material:
    """A preset by name ('low', 'medium', 'high'), or a `Material` passed through."""
    if isinstance(name_or_material, Material):
        return name_or_material
    try:
        return MATERIALS[name_or_material]
    except KeyError:
        raise ValueError(
            f"material: unknown preset {name_or_material!r}; expected one of {sorted(MATERIALS)}"
        ) from None


def _check_range(field: str, value: float, lo: float, hi: float, unit: str) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"{field} must be a finite number in [{lo}, {hi}] {unit}, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{field} must be in [{lo}, {hi}] {unit}, got {value!r}")
