"""Bad configurations raise ValueError naming the field and its allowed range."""

import pytest

from diwbench.sim.config import NozzleGeometry, SimConfig
from diwbench.sim.materials import MATERIALS, Material, get_material


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"pool_size": 0}, "pool_size"),
        ({"pool_size": 2.5}, "pool_size"),
        ({"bed_cells": 16}, "bed_cells"),  # 18 mm / 16 cells is coarser than the particles
        ({"particle_radius_mm": -0.1}, "particle_radius_mm"),
        ({"substeps": 0}, "substeps"),
        ({"pbf_iterations": -1}, "pbf_iterations"),
        ({"gantry_max_accel_mm_s2": 0.0}, "gantry_max_accel_mm_s2"),
        ({"bake_max_age_s": 0.1}, "bake_max_age_s"),
        ({"mjx_pipeline": "warp"}, "mjx_pipeline"),
        ({"bed_size_mm": float("nan")}, "bed_size_mm"),
        ({"print_height_mm": 0.05}, "print_height_mm"),
        ({"spreads_per_move": 3}, "spreads_per_move"),  # must divide substeps = 16
        ({"spread_coarsening": 3}, "spread_coarsening"),  # must divide bed_cells = 512
        ({"spread_coarsening": 0}, "spread_coarsening"),
    ],
)
def test_bad_config_names_field(changes, field):
    with pytest.raises(ValueError, match=field):
        SimConfig().replace(**changes).validate()


def test_grid_too_coarse_for_bed_says_what_is_needed():
    with pytest.raises(ValueError, match=r"bed_cells >= 180"):
        SimConfig(bed_cells=100).validate()


def test_negative_viscosity_is_rejected():
    bad = Material("bad", viscosity_pa_s=-1.0, yield_stress_pa=0.0)
    with pytest.raises(ValueError, match=r"material.viscosity_pa_s must be in"):
        SimConfig(material=bad).validate()


def test_bad_nozzle_is_rejected():
    with pytest.raises(ValueError, match="nozzle.tip_outer_diameter_mm"):
        SimConfig(nozzle=NozzleGeometry(bore_diameter_mm=0.4, tip_outer_diameter_mm=0.3)).validate()


def test_unknown_material_lists_presets():
    with pytest.raises(ValueError, match=r"'high', 'low', 'medium'"):
        get_material("honey")


def test_presets_are_valid_and_ordered():
    for m in MATERIALS.values():
        m.validate()
    assert MATERIALS["low"].viscosity_pa_s < MATERIALS["medium"].viscosity_pa_s < MATERIALS["high"].viscosity_pa_s
    assert SimConfig().validate().particle_volume_mm3 == pytest.approx(1e-3)
