"""The MuJoCo scene, built with `mujoco.MjSpec`: build plate, nozzle (a mocap body carrying the
convex frustum mesh) and a fixed pool of particle bodies (3 slide joints and a sphere each).

MuJoCo's own contacts are switched off for every geom: particle-particle, particle-nozzle and
particle-plate interaction is the job of our PBF projection (`diwbench.sim.pbf`). MJX integrates
gravity and the ink's drag (joint damping, implicit in MuJoCo's Euler integrator).
"""

from __future__ import annotations

import mujoco
import numpy as np

from diwbench.sim.config import SimConfig
from diwbench.sim.nozzle import frustum_mesh

PARK_Z_MM = -1.0  # where unused pool slots wait, under the plate


def build_spec(config: SimConfig) -> mujoco.MjSpec:
    """The scene as an editable `MjSpec` (units mm, g, s)."""
    cfg = config
    spec = mujoco.MjSpec()
    spec.modelname = "diwbench_printer"
    spec.option.timestep = 0.01  # replaced per env and substep at run time
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.gravity = [0.0, 0.0, -cfg.gravity_mm_s2]
    off = mujoco.mjtDisableBit
    spec.option.disableflags = (
        off.mjDSBL_CONSTRAINT | off.mjDSBL_CONTACT | off.mjDSBL_EQUALITY | off.mjDSBL_FRICTIONLOSS
        | off.mjDSBL_LIMIT | off.mjDSBL_ACTUATION | off.mjDSBL_SENSOR
    )
    half = 0.5 * cfg.bed_size_mm
    world = spec.worldbody
    world.add_geom(
        name="build_plate", type=mujoco.mjtGeom.mjGEOM_BOX, size=[half, half, 0.5],
        pos=[half, half, -0.5], contype=0, conaffinity=0, rgba=[0.6, 0.6, 0.65, 1.0],
    )
    verts, faces = frustum_mesh(cfg.nozzle)
    spec.add_mesh(name="nozzle_frustum", uservert=verts.ravel().tolist(), userface=faces.ravel().tolist())
    nozzle = world.add_body(name="nozzle", mocap=True, pos=[half, half, cfg.print_height_mm])
    nozzle.add_geom(
        name="nozzle", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="nozzle_frustum",
        contype=0, conaffinity=0, rgba=[0.8, 0.8, 0.85, 0.6],
    )
    mass = cfg.particle_mass_g
    # Joint damping b = m g / v_t gives fall speed v_t in the ink's drag.
    damping = mass * cfg.gravity_mm_s2 / cfg.terminal_speed_mm_s if cfg.gravity_mm_s2 > 0 else mass
    axes = np.eye(3)
    for i in range(cfg.pool_size):
        body = world.add_body(name=f"particle{i}", pos=[0.0, 0.0, 0.0])
        for a, name in zip(axes, "xyz"):
            body.add_joint(
                name=f"particle{i}_{name}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=a.tolist(),
                damping=damping,
            )
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[cfg.particle_radius_mm, 0, 0], mass=mass,
            contype=0, conaffinity=0, rgba=[0.2, 0.5, 0.9, 1.0],
        )
    return spec


def build_model(config: SimConfig) -> mujoco.MjModel:
    """Compile the scene; particle i's position is qpos[3i:3i+3] (its body sits at the origin)."""
    return build_spec(config).compile()
