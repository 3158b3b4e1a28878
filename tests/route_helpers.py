"""A task route built by hand for tests: one polyline, without slicing a shape."""

import jax.numpy as jnp
import numpy as np

from diwbench.envs import route as route_lib


def polyline_route(points, is_print=None) -> route_lib.Routes:
    """One route (no B axis) through `points` (mm), segment i printed if is_print[i] (default:
    all), as one run: run_end and next_start are the route's end."""
    pts = np.asarray(points, np.float32)
    a, e = pts[:-1], pts[1:]
    is_print = np.ones(len(a), bool) if is_print is None else np.asarray(is_print, bool)
    ln = np.linalg.norm(e - a, axis=1)
    s1 = np.cumsum(ln).astype(np.float32)
    s0 = (s1 - ln).astype(np.float32)
    total = jnp.asarray(s1[-1])
    z = jnp.zeros((), jnp.float32)
    return route_lib.Routes(start=jnp.asarray(a), end=jnp.asarray(e), is_print=jnp.asarray(is_print),
                            s0=jnp.asarray(s0), s1=jnp.asarray(s1), run_end=jnp.full(len(a), total),
                            next_start=jnp.full(len(a), total), first_s=z, total=total, outline_length=total,
                            printed_length=total, target=jnp.zeros((4, 4), jnp.uint8), path=jnp.zeros((4, 4), jnp.uint8))
