"""The main job on the embedded default: print a built-in square with constant speed and flow,
let it settle, and report the deposit (`diwbench demo`)."""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from diwbench.sim.config import SimConfig
from diwbench.sim.measure import WIDTH_THRESHOLD_MM, bead_widths
from diwbench.sim.printing import MoveTable, dwell_table, move_table, plan_polyline, run_moves, volume_flow_mm3_s
from diwbench.sim.simulator import Simulator

PLANNED_BEAD_WIDTH_MM = 0.6


def square_waypoints(centre_xy, side_mm: float, z_mm: float) -> np.ndarray:
    """Closed square (5, 3) mm, counter-clockwise from its lower-left corner."""
    cx, cy = centre_xy
    h = 0.5 * side_mm
    return np.array(
        [[cx - h, cy - h, z_mm], [cx + h, cy - h, z_mm], [cx + h, cy + h, z_mm],
         [cx - h, cy + h, z_mm], [cx - h, cy - h, z_mm]], np.float32,
    )


def default_flow(feed_mm_s: float, config: SimConfig) -> float:
    """Flow (mm^3/s) that lays a bead of the planned width at `feed`, by volume
    (`volume_flow_mm3_s`)."""
    return volume_flow_mm3_s(feed_mm_s, PLANNED_BEAD_WIDTH_MM, config.print_height_mm)


@dataclasses.dataclass
class DemoResult:
    summary: dict
    deposit: np.ndarray  # (n, n) mm
    waypoints: np.ndarray  # (5, 3) mm
    config: SimConfig


def run_demo(
    config: SimConfig | None = None, *, side_mm: float = 6.0, feed_mm_s: float = 1.0,
    flow_mm3_s: float | None = None, settle_s: float = 10.0, seed: int = 0,
    on_progress: Callable[[float, float], None] | None = None,
) -> DemoResult:
    """Print the square, settle for `settle_s`, and measure. `on_progress(done, total)` is called
    with seconds of simulated time."""
    config = (config or SimConfig(pool_size=512)).validate()
    if not 2.5 < side_mm < config.bed_size_mm - 2.0:
        raise ValueError(f"side_mm must be in (2.5, {config.bed_size_mm - 2.0}) mm for this bed, got {side_mm}")
    if not 0 < settle_s <= 600:
        raise ValueError(f"settle_s must be in (0, 600] s, got {settle_s}")
    flow = default_flow(feed_mm_s, config) if flow_mm3_s is None else float(flow_mm3_s)
    if not 0 <= flow <= 10:
        raise ValueError(f"flow_mm3_s must be in [0, 10] mm^3/s, got {flow}")
    t_wall = time.perf_counter()
    sim = Simulator(config)
    centre = (0.5 * config.bed_size_mm, 0.5 * config.bed_size_mm)
    way = square_waypoints(centre, side_mm, config.print_height_mm)
    targets, exits = plan_polyline(way, feed_mm_s, config.gantry_max_accel_mm_s2)
    state = jax.jit(sim.init)(jax.random.PRNGKey(seed), jnp.asarray(way[0]))
    # Simulated time is known only as moves run; estimate the total for the progress bar.
    est_print = 4 * side_mm / feed_mm_s + 4 * 2 * feed_mm_s / config.gantry_max_accel_mm_s2
    total = est_print + settle_s

    printing = move_table(targets, feed_mm_s, exits, flow)
    lift_to = way[0] + np.array([0.0, 0.0, 1.0], np.float32)
    settling = MoveTable.concat(move_table(lift_to[None], 1.0, 0.0, 0.0), dwell_table(lift_to, settle_s))

    def report(_, st):
        if on_progress is not None:
            on_progress(min(float(st.time), total), max(total, float(st.time)))

    state = run_moves(sim, state, printing, chunk=8, on_chunk=report)
    print_time = float(state.time)
    state = run_moves(sim, state, settling, chunk=8, on_chunk=report)
    if on_progress is not None:
        on_progress(float(state.time), float(state.time))
    deposit = np.asarray(sim.deposit(state))
    vols = {k: float(v) for k, v in sim.volumes(state).items()}
    widths = []
    for a, b in zip(way[:-1], way[1:]):
        widths.append(bead_widths(deposit, config.cell_mm, a[:2], b[:2]))
    widths = np.concatenate(widths)
    emitted = vols["emitted_volume_mm3"]
    summary = {
        "emitted_volume_mm3": emitted,
        "deposited_volume_mm3": vols["deposited_volume_mm3"],
        "heightfield_volume_mm3": vols["heightfield_volume_mm3"],
        "particle_volume_mm3": vols["particle_volume_mm3"],
        "volume_error": (vols["deposited_volume_mm3"] - emitted) / max(emitted, 1e-12),
        "mean_bead_width_mm": float(widths.mean()),
        "bead_width_std_mm": float(widths.std()),
        "planned_bead_width_mm": PLANNED_BEAD_WIDTH_MM,
        "max_height_mm": float(deposit.max()),
        "width_threshold_mm": WIDTH_THRESHOLD_MM,
        "square_side_mm": side_mm,
        "feed_mm_s": feed_mm_s,
        "flow_mm3_s": flow,
        "print_time_s": print_time,
        "settle_time_s": float(state.time) - print_time,
        "active_particles": int(np.asarray(state.active).sum()),
        "particles_emitted": int(state.emitted),
        "neighbor_overflow": int(state.neighbor_overflow),
        "material": config.material.name,
        "pool_size": config.pool_size,
        "bed_size_mm": config.bed_size_mm,
        "bed_cells": config.bed_cells,
        "substeps_per_move": config.substeps,
        "moves": int(len(targets)),
        "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
        "wall_time_s": time.perf_counter() - t_wall,
        "seed": seed,
    }
    return DemoResult(summary=summary, deposit=deposit, waypoints=way, config=config)


def plot_demo(result: DemoResult, path: str) -> None:
    """Top-down PNG of the deposit heights with the planned path, and one cross-section."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = result.config
    dep = result.deposit
    way = result.waypoints
    lo = way[:, :2].min(0) - 1.5
    hi = way[:, :2].max(0) + 1.5
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.8), gridspec_kw={"width_ratios": [1.2, 1]})
    im = ax.imshow(dep, origin="lower", extent=[0, cfg.bed_size_mm, 0, cfg.bed_size_mm], cmap="viridis")
    ax.plot(way[:, 0], way[:, 1], "w--", lw=0.8, label="planned path")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    s = result.summary
    ax.set_title(f"deposit, {s['material']} ink: width {s['mean_bead_width_mm']:.3f} mm, max h {s['max_height_mm']:.3f} mm")
    ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(im, ax=ax, label="height (mm)")
    # cross-section through the middle of the bottom side
    from diwbench.sim.measure import sample_heights

    mid = 0.5 * (way[0, :2] + way[1, :2])
    ys = np.linspace(mid[1] - 1.5, mid[1] + 1.5, 400)
    prof = sample_heights(dep, np.stack([np.full_like(ys, mid[0]), ys], -1), cfg.cell_mm)
    ax2.fill_between(ys - mid[1], prof, color="tab:blue", alpha=0.6)
    ax2.axhline(s["width_threshold_mm"], color="k", lw=0.6, ls=":", label="width threshold")
    ax2.set_xlabel("across the bead (mm)")
    ax2.set_ylabel("height (mm)")
    ax2.set_title("cross-section, middle of the first side")
    ax2.set_aspect("equal")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
