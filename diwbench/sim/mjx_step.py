"""The MJX step of the particle scene.

`mjx.step` = forward dynamics (`fwd_position`, `fwd_velocity`, `fwd_actuation`,
`fwd_acceleration`, constraint solve) + the Euler integrator. Its `fwd_acceleration` adds
Cartesian forces `xfrc_applied` through one full Jacobian per body, O(nbody x nv) work: with a
pool of 1024 particles that is 3 million entries per env per substep, and on a 2-core CPU it was
61 ms of a 55 ms step
(timed separately; the kinematics took 1.2 ms). The particle scene applies no
Cartesian forces and has constraints disabled, so `particle_step` runs the same MJX stages
without that accumulation; `tests/test_sim_mjx_step.py` checks that it equals `mjx.step`.
Set `SimConfig(mjx_pipeline="full")` to use `mjx.step` itself.
"""

from __future__ import annotations

from mujoco import mjx

# Not re-exported by mujoco.mjx; the equivalence test guards this use.
from mujoco.mjx._src.smooth import solve_m

from diwbench.sim import mjx_compat

mjx_compat.apply()  # linear-time tracing of MJX's body groups (see mjx_compat)


def particle_step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """`mjx.step` for a model with no xfrc_applied, no sensors and no constraint rows."""
    d = mjx.fwd_position(m, d)
    d = mjx.fwd_velocity(m, d)
    d = mjx.fwd_actuation(m, d)
    qfrc_smooth = d.qfrc_passive - d.qfrc_bias + d.qfrc_actuator + d.qfrc_applied
    qacc = solve_m(m, d, qfrc_smooth)
    d = d.replace(qfrc_smooth=qfrc_smooth, qacc_smooth=qacc, qacc=qacc)
    return mjx.euler(m, d)


def step_fn(pipeline: str):
    """The step function for `SimConfig.mjx_pipeline` ('particle' or 'full')."""
    if pipeline == "full":
        return mjx.step
    if pipeline == "particle":
        return particle_step
    raise ValueError(f"mjx_pipeline must be 'particle' or 'full', got {pipeline!r}")
