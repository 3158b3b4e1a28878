"""The nozzle as a solid frustum: signed distance and outward normal in JAX, a convex mesh for the
MuJoCo scene, and the fit of its shape ratios to the study's CAD.

Frame: the nozzle axis is vertical through the tip centre `tip` (mm); the solid occupies
z >= tip_z with horizontal radius R(z) = R0 + taper * (z - tip_z).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from diwbench.sim.config import NozzleGeometry


def nozzle_sdf(points: jnp.ndarray, tip: jnp.ndarray, geom: NozzleGeometry):
    """Signed distance (mm, negative inside) and outward unit normal of the nozzle at `points`.

    points: (..., 3) mm; tip: (3,) tip centre. Returns (sdf (...,), normal (..., 3)).
    Computed in the (rho, z') half-plane of the axis: the solid is the convex region
    {z' >= 0, rho <= R0 + k z'} whose two edges (tip face, side) meet at the rim (R0, 0).
    """
    r0 = 0.5 * geom.tip_outer_diameter_mm
    k = geom.taper
    rel = points - tip
    dx, dy, zp = rel[..., 0], rel[..., 1], rel[..., 2]
    rho = jnp.sqrt(dx * dx + dy * dy + 1e-20)
    ex = jnp.where(rho > 1e-9, dx / rho, 1.0)  # radial unit (x for points on the axis)
    ey = jnp.where(rho > 1e-9, dy / rho, 0.0)
    inv = 1.0 / math.sqrt(1.0 + k * k)
    d_face = -zp  # > 0 below the tip face
    d_side = (rho - r0 - k * zp) * inv  # > 0 outside the side
    t_side = ((rho - r0) * k + zp) * inv  # position of the foot along the side (>= 0 on it)
    # Outside: face region, side region, or the rim vertex.
    vr, vz = rho - r0, zp
    d_vert = jnp.sqrt(vr * vr + vz * vz + 1e-20)
    in_face = (zp < 0) & (rho <= r0)
    in_side = (d_side > 0) & (t_side >= 0)
    inside = (d_face <= 0) & (d_side <= 0)
    face_wins = d_face >= d_side
    sdf = jnp.where(
        inside,
        jnp.maximum(d_face, d_side),
        jnp.where(in_face, d_face, jnp.where(in_side, d_side, d_vert)),
    )
    n_rho = jnp.where(
        inside,
        jnp.where(face_wins, 0.0, inv),
        jnp.where(in_face, 0.0, jnp.where(in_side, inv, vr / d_vert)),
    )
    n_z = jnp.where(
        inside,
        jnp.where(face_wins, -1.0, -k * inv),
        jnp.where(in_face, -1.0, jnp.where(in_side, -k * inv, vz / d_vert)),
    )
    normal = jnp.stack([n_rho * ex, n_rho * ey, n_z], axis=-1)
    return sdf, normal


def nozzle_radius_at(z_above_tip, geom: NozzleGeometry):
    """Outer radius (mm) of the nozzle at height z' (mm) above its tip (clamped at z' >= 0)."""
    return 0.5 * geom.tip_outer_diameter_mm + geom.taper * jnp.maximum(z_above_tip, 0.0)


def frustum_mesh(geom: NozzleGeometry, segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (2*segments, 3) and faces of the convex frustum, tip at the origin (for MjSpec)."""
    r0 = 0.5 * geom.tip_outer_diameter_mm
    r1 = r0 + geom.taper * geom.length_mm
    a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    bottom = np.stack([r0 * np.cos(a), r0 * np.sin(a), np.zeros_like(a)], axis=1)
    top = np.stack([r1 * np.cos(a), r1 * np.sin(a), np.full_like(a, geom.length_mm)], axis=1)
    verts = np.concatenate([bottom, top])
    faces = []
    for i in range(segments):
        j = (i + 1) % segments
        faces += [[i, j, segments + j], [i, segments + j, segments + i]]
    for i in range(1, segments - 1):
        faces += [[0, i + 1, i], [segments, segments + i, segments + i + 1]]
    return verts, np.asarray(faces, dtype=np.int32)


def fit_nozzle_cad(path: str) -> dict:
    """Fit the frustum's shape ratios to a nozzle mesh (Y-up, tip at its lowest Y, as the study's
    Blender export): returns inner and outer tip radius, their ratio, and the taper dR/dy of the
    outer wall (least squares over the ring levels), in the mesh's own units."""
    import trimesh

    mesh = trimesh.load(path, force="mesh")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if v.size == 0:
        raise ValueError(f"{path}: no vertices; expected a nozzle mesh")
    y = v[:, 1] - v[:, 1].min()
    radius = np.hypot(v[:, 0] - v[:, 0].mean(), v[:, 2] - v[:, 2].mean())
    levels = np.unique(np.round(y, 3))
    outer, inner = [], []
    for lv in levels:
        sel = np.abs(y - lv) < 1e-3
        outer.append(radius[sel].max())
        inner.append(radius[sel].min())
    outer, inner = np.asarray(outer), np.asarray(inner)
    taper, r_out0 = np.polyfit(levels, outer, 1)
    return {
        "tip_inner_radius": float(inner[0]),
        "tip_outer_radius": float(outer[0]),
        "inner_over_outer": float(inner[0] / outer[0]),
        "taper": float(taper),
        "half_angle_deg": float(np.degrees(np.arctan(taper))),
        "height": float(levels[-1]),
    }
