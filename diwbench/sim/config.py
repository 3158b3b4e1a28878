"""Static configuration of the deposition simulator.

A `SimConfig` is hashable and holds everything that fixes array shapes (pool size, grid sizes,
substep count), so one config compiles once; per-print quantities (path, flow, speed) are
traced inputs.  All lengths in mm, times in s.
"""

from __future__ import annotations

import dataclasses
import math

from diwbench.sim.materials import Material, _check_range, get_material


@dataclasses.dataclass(frozen=True)
class NozzleGeometry:
    """A tapered dispensing tip: a solid frustum standing on its tip (the bore is not modelled as
    open: ink leaves through the emitter just below the tip face).

    Shape ratios are fitted to the study's CAD (`shared/data/nozzle/nozzle_cad.obj`, see
    `diwbench.sim.nozzle.fit_nozzle_cad`): tip inner/outer radius 0.75/1.25 (ratio 0.6) and the
    outer radius widening 0.0754 per unit of height (4.3 degrees half-angle). We scale it so
    that the bore is a 22 G tip (0.41 mm), giving a 0.683 mm outer tip diameter.
    """

    bore_diameter_mm: float = 0.41
    tip_outer_diameter_mm: float = 0.41 / 0.6
    taper: float = 0.0754  # d(outer radius)/dz
    length_mm: float = 6.0  # modelled height above the tip

    def validate(self) -> None:
        _check_range("nozzle.bore_diameter_mm", self.bore_diameter_mm, 0.05, 5.0, "mm")
        _check_range("nozzle.tip_outer_diameter_mm", self.tip_outer_diameter_mm, self.bore_diameter_mm, 10.0, "mm")
        _check_range("nozzle.taper", self.taper, 0.0, 2.0, "")
        _check_range("nozzle.length_mm", self.length_mm, 0.5, 100.0, "mm")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Everything static about a simulated printer and its ink.

    Geometry:
      bed_size_mm: side of the square bed; the bed spans [0, L] x [0, L], z = 0 is the plate.
      bed_cells: heightfield resolution (cells per side); cell (iy, ix) is centred at
        ((ix + .5) L / n, (iy + .5) L / n).
      print_height_mm: nozzle tip height above the plate while printing (0.254 in the paper).
    Particles:
      pool_size: number of particle bodies (fixed; slots are reused).
      particle_radius_mm: r; particles sit on a lattice of spacing 2r, each carrying (2r)^3 mm^3.
      kernel_factor: SPH kernel radius H = kernel_factor * 2r (also the neighbour-grid cell).
      neighbors_per_row: candidates kept per row of 3 grid cells (9 rows: 3x3 in y, z).
      max_neighbors: length of the per-substep list of candidates within 1.2 H that the PBF
        iterations read (diwbench.sim.neighbors.compact_candidates).
      pbf_iterations: density-projection iterations per substep.
      cohesion: lowest allowed density constraint C = rho/rho0 - 1 (0 = purely repulsive).
      relaxation: constraint-force mixing epsilon of PBF (dimensionless, scaled by 1/H^2).
      terminal_speed_mm_s: fall speed under gravity in the ink's drag (sets the joint damping).
      max_speed_mm_s: particle speeds are clamped to this.
    Motion: max_speed_mm_s_gantry, max_accel_mm_s2 (the paper's printer: 2 mm/s, 1 mm/s^2).
    Emission: max_emit_per_substep (more waits in the carried fraction; never lost).
    Settling: bake particles into the heightfield once older than bake_min_age_s, slower than
      bake_speed_mm_s and farther than bake_clearance_mm from the nozzle's wall, or once older
      than bake_max_age_s; at most max_bake_per_substep per substep.
    Spreading: at most max_spread_iterations explicit thin-film sub-steps per spreading call (as
      many as stability needs; 0 switches spreading off), on a grid spread_coarsening times
      coarser than the heightfield (must divide bed_cells; see heightfield.spread).
    spreads_per_move: a move spreads the heightfield this many times, evenly, each by its share
      of the move's time (the film moves over seconds, a move lasts 0.16-1.6 s). Must divide
      `substeps`.
    substeps: substeps per move (each env's dt = move duration / substeps; see docs).
    mjx_pipeline: 'particle' (MJX's stages without the unused O(nbody x nv) Cartesian-force
      accumulation; see diwbench.sim.mjx_step) or 'full' (`mjx.step` itself).
    """

    material: Material = dataclasses.field(default_factory=lambda: get_material("medium"))
    nozzle: NozzleGeometry = dataclasses.field(default_factory=NozzleGeometry)
    bed_size_mm: float = 18.0
    bed_cells: int = 512
    print_height_mm: float = 0.254
    max_height_mm: float = 4.0
    pool_size: int = 1024
    particle_radius_mm: float = 0.05
    kernel_factor: float = 1.5
    neighbors_per_row: int = 16
    max_neighbors: int = 32
    pbf_iterations: int = 3
    cohesion: float = 0.0
    relaxation: float = 1e-2
    terminal_speed_mm_s: float = 0.25
    max_speed_mm_s: float = 6.0
    gravity_mm_s2: float = 9810.0
    gantry_max_speed_mm_s: float = 2.0
    gantry_max_accel_mm_s2: float = 1.0
    max_emit_per_substep: int = 24
    bake: bool = True
    bake_min_age_s: float = 0.25
    bake_max_age_s: float = 6.0
    bake_speed_mm_s: float = 0.5
    bake_clearance_mm: float = 0.15
    max_bake_per_substep: int = 24
    max_spread_iterations: int = 16
    spread_coarsening: int = 2
    spreads_per_move: int = 1
    substeps: int = 16
    mjx_pipeline: str = "particle"

    def __post_init__(self):
        # Accept a preset name for the material: SimConfig(material="low").
        if not isinstance(self.material, Material):
            object.__setattr__(self, "material", get_material(self.material))

    # ---- derived quantities -----------------------------------------------------------------
    @property
    def spread_interval(self) -> int:
        """Substeps between two spreading calls of a move (substeps / spreads_per_move)."""
        return self.substeps // self.spreads_per_move

    @property
    def spacing_mm(self) -> float:
        """Particle lattice spacing s = 2r (mm)."""
        return 2.0 * self.particle_radius_mm

    @property
    def particle_volume_mm3(self) -> float:
        """Volume carried by one particle, s^3 (mm^3)."""
        return self.spacing_mm**3

    @property
    def kernel_radius_mm(self) -> float:
        return self.kernel_factor * self.spacing_mm

    @property
    def cell_mm(self) -> float:
        """Heightfield cell size (mm)."""
        return self.bed_size_mm / self.bed_cells

    @property
    def particle_mass_g(self) -> float:
        return self.material.density_g_mm3 * self.particle_volume_mm3

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        """Neighbour-grid cells along x, y, z (one ghost cell each side)."""
        h = self.kernel_radius_mm
        nxy = int(math.ceil(self.bed_size_mm / h)) + 3
        nz = int(math.ceil(self.max_height_mm / h)) + 3
        return nxy, nxy, nz

    def replace(self, **changes) -> "SimConfig":
        return dataclasses.replace(self, **changes)

    def validate(self) -> "SimConfig":
        """Raise ValueError naming the first field out of its allowed range; return self."""
        self.material.validate()
        self.nozzle.validate()
        _check_int("pool_size", self.pool_size, 1, 1 << 20)
        _check_int("bed_cells", self.bed_cells, 8, 4096)
        _check_int("neighbors_per_row", self.neighbors_per_row, 1, 256)
        _check_int("max_neighbors", self.max_neighbors, 1, 9 * self.neighbors_per_row)
        _check_int("pbf_iterations", self.pbf_iterations, 0, 50)
        _check_int("max_emit_per_substep", self.max_emit_per_substep, 1, 4096)
        _check_int("max_bake_per_substep", self.max_bake_per_substep, 1, 4096)
        _check_int("max_spread_iterations", self.max_spread_iterations, 0, 1024)
        _check_int("substeps", self.substeps, 1, 10000)
        _check_int("spreads_per_move", self.spreads_per_move, 1, self.substeps)
        if self.substeps % self.spreads_per_move:
            raise ValueError(
                f"spreads_per_move must divide substeps={self.substeps}, got {self.spreads_per_move}"
            )
        _check_int("spread_coarsening", self.spread_coarsening, 1, 16)
        if self.bed_cells % self.spread_coarsening:
            raise ValueError(
                f"spread_coarsening must divide bed_cells={self.bed_cells}, got {self.spread_coarsening}"
            )
        if self.mjx_pipeline not in ("particle", "full"):
            raise ValueError(f"mjx_pipeline must be 'particle' or 'full', got {self.mjx_pipeline!r}")
        _check_range("bed_size_mm", self.bed_size_mm, 1.0, 1000.0, "mm")
        _check_range("particle_radius_mm", self.particle_radius_mm, 0.005, 1.0, "mm")
        _check_range("kernel_factor", self.kernel_factor, 1.0, 4.0, "")
        _check_range("cohesion", self.cohesion, 0.0, 0.5, "")
        _check_range("relaxation", self.relaxation, 1e-6, 10.0, "")
        _check_range("terminal_speed_mm_s", self.terminal_speed_mm_s, 1e-3, 1e4, "mm/s")
        _check_range("max_speed_mm_s", self.max_speed_mm_s, 1e-2, 1e5, "mm/s")
        _check_range("gravity_mm_s2", self.gravity_mm_s2, 0.0, 1e6, "mm/s^2")
        _check_range("gantry_max_speed_mm_s", self.gantry_max_speed_mm_s, 1e-3, 1e3, "mm/s")
        _check_range("gantry_max_accel_mm_s2", self.gantry_max_accel_mm_s2, 1e-3, 1e5, "mm/s^2")
        _check_range("bake_min_age_s", self.bake_min_age_s, 0.0, 1e4, "s")
        _check_range("bake_max_age_s", self.bake_max_age_s, self.bake_min_age_s, 1e5, "s")
        _check_range("bake_speed_mm_s", self.bake_speed_mm_s, 0.0, 1e4, "mm/s")
        _check_range("bake_clearance_mm", self.bake_clearance_mm, 0.0, 100.0, "mm")
        _check_range("print_height_mm", self.print_height_mm, 2.5 * self.particle_radius_mm, 50.0, "mm")
        _check_range("max_height_mm", self.max_height_mm, self.print_height_mm + 0.5, 100.0, "mm")
        if self.cell_mm > self.spacing_mm:
            raise ValueError(
                f"bed_cells={self.bed_cells} is too coarse for bed_size_mm={self.bed_size_mm}: the "
                f"heightfield cell ({self.cell_mm:.4f} mm) must be at most the particle spacing "
                f"2 * particle_radius_mm = {self.spacing_mm:.4f} mm, i.e. bed_cells >= "
                f"{math.ceil(self.bed_size_mm / self.spacing_mm)}"
            )
        nx, ny, nz = self.grid_shape
        if nx * ny * nz >= 2**31 - 1:
            raise ValueError(
                f"neighbour grid too large ({nx}x{ny}x{nz} cells) for bed_size_mm={self.bed_size_mm} "
                f"with kernel radius {self.kernel_radius_mm:.4f} mm; increase particle_radius_mm"
            )
        if 0.5 * self.nozzle.tip_outer_diameter_mm > 0.45 * self.bed_size_mm:
            raise ValueError(
                f"bed_size_mm={self.bed_size_mm} is too small for a nozzle of tip diameter "
                f"{self.nozzle.tip_outer_diameter_mm} mm"
            )
        return self


def _check_int(field: str, value: int, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{field} must be an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{field} must be an integer in [{lo}, {hi}], got {value!r}")
