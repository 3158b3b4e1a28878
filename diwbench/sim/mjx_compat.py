"""A tracing-time fix for MJX scenes of many bodies; drop it once MJX's scan helpers are linear.

`mujoco.mjx._src.scan._q_bodyid(m)` (and `_q_jointid`) build each qpos address's body (joint)
id with a Python loop over the model's joints, one `np.repeat` per joint, and `scan.body_tree`,
`scan.flat` and their helpers call them again for every body they group. A particle scene of P
free bodies thus costs O(P^2) NumPy calls each time a program holding an MJX step is traced:
with the 256-particle test pool, 1.8 million `np.repeat` calls, 17 s of a 20 s trace of one
substep on the 2-core CPU (cProfile, mujoco-mjx 4.1.0; the same code in 3.17.0 on the GPU
machine). Tracing happens before every compilation and is not covered by JAX's compilation
cache, so every test, benchmark and training start-up paid it.

`apply()` replaces the two helpers by their vectorised equivalents (one `np.repeat` over the
joint widths: 7 qpos for a free joint, 4 for a ball, 1 otherwise), which return the same arrays
with the same dtype; `tests/test_sim_mjx_compat.py` checks that against the originals on a model
with every joint type. Nothing else of MJX changes, and the compiled programs are identical.
Idempotent; a no-op if MJX no longer has the helpers.
"""

from __future__ import annotations

import numpy as np

_PATCH_MARK = "_diwbench_vectorised"


def _qpos_widths(jnt_type: np.ndarray) -> np.ndarray:
    from mujoco.mjx._src.types import JointType

    jnt_type = np.asarray(jnt_type)
    return np.where(jnt_type == JointType.FREE, 7, np.where(jnt_type == JointType.BALL, 4, 1))


def q_bodyid(m) -> np.ndarray:
    """The body id of each qpos address of MJX model `m`: int array of shape (nq,)."""
    bodyid = np.asarray(m.jnt_bodyid)
    if bodyid.size == 0:
        return np.zeros(0, np.int32)
    out = np.repeat(bodyid, _qpos_widths(m.jnt_type))
    return out.astype(np.result_type(np.int32, bodyid.dtype), copy=False)


def q_jointid(m) -> np.ndarray:
    """The joint id of each qpos address of MJX model `m`: int array of shape (nq,)."""
    widths = _qpos_widths(m.jnt_type)
    if widths.size == 0:
        return np.zeros(0, np.int32)
    return np.repeat(np.arange(widths.size), widths).astype(np.result_type(np.int32, np.int_), copy=False)


def apply() -> bool:
    """Install the vectorised helpers into MJX's scan module; True if they are in place."""
    try:
        from mujoco.mjx._src import scan
    except ImportError:  # MJX reorganised: nothing to fix here
        return False
    if getattr(scan, _PATCH_MARK, False):
        return True
    if not (callable(getattr(scan, "_q_bodyid", None)) and callable(getattr(scan, "_q_jointid", None))):
        return False
    scan._diwbench_original = (scan._q_bodyid, scan._q_jointid)
    scan._q_bodyid = q_bodyid
    scan._q_jointid = q_jointid
    setattr(scan, _PATCH_MARK, True)
    return True
