"""The virtual printer: the Marlin stand-in (`diwbench.printer.fake`) whose plant is the
simulator, so that a print sent to it over a serial port lays simulated ink that a virtual
camera (`diwbench.camera.virtual`) can watch.

    printer = SimulatedPrinter.from_url("sim://?task=Outline-Tiny-v0&flow=1.2&halt_after=400")
    with VirtualPort(printer) as port:                   # a real serial device: /dev/pts/N
        driver = PrinterDriver.open(port.path)           # or any host program
        ...
    printer.plant.deposit_mm()                           # (R, R) the bed's deposit, mm

Every move the firmware executes (`FakeMarlin`'s planner: when its queue overflows, or at
M400 / G4 / G28) is run on the task's simulator (`Simulator.move`, the function the env's
steps call), extruding the task's flow times `flow` (and the task's flow noise, per move, if
`noise` > 0) while the dispenser is on. A printing move that the next queued move continues
ends at its own feed, as the env's steps do; one after which the planner runs dry, or a
dispenser switch comes, ends at rest. `G4 P<ms>` / `G4 S<s>` dwells (with ink if the
dispenser is on). Positions are the printer's: the bed frame's origin lies at `bed_origin`
(mm), as the printer profile's `bed_origin_mm` says.

The plant keeps its own clock, which runs with the moves (the simulator's time), not with the
wall clock: a host that pauses between two moves (to take a frame, say) pauses nothing here.
Its moves are compiled at construction (a first print would otherwise wait a compile of
seconds inside a move's `ok`).

URL options: those of `fake://` (faults included: halt_after, silent_after, corrupt_lines,
drop_lines, unknown, boot_s, split_replies, planner_moves; default planner_moves=1 here, a
queue of one move, so a move runs as soon as the next is sent) and task (a task id, required),
slice_set (the task's split to size the bed by, default the task's), flow (a factor on the
task's flow, default 1), noise (the flow noise's amplitude, default 0), seed, bed_origin
(x,y,z mm, default 0,0,0).
"""

from __future__ import annotations

import threading
import urllib.parse
from typing import Any

import numpy as np

from diwbench.printer import fake
from diwbench.printer.fake import FakeMarlin, FakeMove

_SIM_OPTIONS = {"task": str, "flow": float, "noise": float, "seed": int,
                "bed_origin": lambda t: tuple(float(v) for v in t.split(","))}


class SimPlant:
    """The simulated bed under a printer: the task env's simulator, stepped by executed moves
    (bed-frame mm, mm/s). `deposit_mm()` is the deposit now (R, R) mm; `time_s` the plant's
    clock; thread-safe (a camera reads while the firmware moves)."""

    def __init__(self, env, *, flow: float = 1.0, noise: float = 0.0, seed: int = 0):
        import jax
        import jax.numpy as jnp

        from diwbench import noise as flow_noise

        if not flow >= 0:
            raise ValueError(f"the virtual printer's flow must be a factor >= 0, got {flow!r}")
        if not noise >= 0:
            raise ValueError(f"the virtual printer's noise must be an amplitude >= 0, got {noise!r}")
        self.env, self.sim = env, env.sim
        cfg = self.sim.config
        self.bed_size_mm, self.bed_cells = float(cfg.bed_size_mm), int(cfg.bed_cells)
        self.print_height_mm = float(cfg.print_height_mm)
        self.flow_factor, self.noise_amplitude = float(flow), float(noise)
        self.nominal_flow_mm3_s = float(env.flow_mm3_s)
        self._noise = flow_noise.load_flow_noise(amplitude=self.noise_amplitude) if noise > 0 else None
        k_sim, k_noise = jax.random.split(jax.random.PRNGKey(int(seed)))
        self._lock = threading.RLock()
        self._state = self.sim.init(k_sim, jnp.array([0.0, 0.0, self.print_height_mm + 1.0], jnp.float32))
        self._noise_state = None if self._noise is None else self._noise.init(k_noise)
        self._noise_step = None if self._noise is None else jax.jit(self._noise.step)
        self._move = self.sim.jit_move
        self._deposit = jax.jit(self.sim.deposit)
        self._deposit_cache: tuple[int, np.ndarray] | None = None
        self._version = 0
        self.moves = 0
        self.flow_log: list[float] = []  # the flow factor of each move that extruded
        self._warm_up()

    def _warm_up(self) -> None:
        import jax
        import jax.numpy as jnp

        st = self._move(self._state, jnp.asarray(self._state.nozzle_pos), jnp.float32(1.0), jnp.float32(0.0),
                        jnp.float32(0.0), jnp.float32(0.0))
        jax.block_until_ready(self._deposit(st))
        if self._noise_step is not None:
            jax.block_until_ready(self._noise_step(self._noise_state, jnp.float32(0.1)))

    @property
    def time_s(self) -> float:
        return float(self._state.time)

    @property
    def nozzle_mm(self) -> tuple[float, float, float]:
        return tuple(float(v) for v in np.asarray(self._state.nozzle_pos))

    def move(self, xyz_mm, feed_mm_s: float, exit_mm_s: float, dispensing: bool, dwell_s: float = 0.0) -> None:
        """Move the nozzle to xyz_mm (bed frame) at feed_mm_s, arriving at exit_mm_s, extruding
        while `dispensing`; a move to where the nozzle is lasts dwell_s (s)."""
        import jax.numpy as jnp

        with self._lock:
            target = jnp.asarray(xyz_mm, jnp.float32)
            flow = 0.0
            if dispensing:
                factor = self.flow_factor
                if self._noise_step is not None:
                    d = float(np.linalg.norm(np.asarray(xyz_mm) - np.asarray(self._state.nozzle_pos)))
                    self._noise_state, f = self._noise_step(self._noise_state, jnp.float32(d))
                    factor *= float(f)
                self.flow_log.append(factor)
                flow = self.nominal_flow_mm3_s * factor
            state = self._state
            if dwell_s > 0:
                state = state.replace(nozzle_speed=jnp.zeros((), jnp.float32))
            self._state = self._move(state, target, jnp.float32(max(feed_mm_s, 1e-3)), jnp.float32(exit_mm_s),
                                     jnp.float32(flow), jnp.float32(dwell_s))
            self._version += 1
            self.moves += 1

    def settle(self, seconds: float) -> None:
        """Let the deposit settle for `seconds` (s), the nozzle still and no ink."""
        with self._lock:
            self.move(self.nozzle_mm, 1.0, 0.0, False, dwell_s=float(seconds))

    def deposit_mm(self) -> np.ndarray:
        """(R, R) float32 the deposit's height now, mm (the heightfield and the ink in flight)."""
        with self._lock:
            if self._deposit_cache is None or self._deposit_cache[0] != self._version:
                self._deposit_cache = (self._version, np.asarray(self._deposit(self._state), np.float32))
            return self._deposit_cache[1]

    def metrics(self, slice_index: int) -> dict[str, float]:
        """The paper's metrics of the deposit now against slice `slice_index`'s target (the
        env's own functions: average_offset_mm, under_mm, over_mm; height_std_um for infill)."""
        import jax.numpy as jnp

        from diwbench.envs import metrics as metrics_lib
        from diwbench.envs import reward as reward_lib
        from diwbench.envs import route as route_lib

        env = self.env
        route = route_lib.take(env.routes, jnp.int32(slice_index))
        deposit = jnp.asarray(self.deposit_mm())
        C = reward_lib.coverage(deposit, env.coverage_threshold_mm)
        T = route.target.astype(jnp.float32)
        out = metrics_lib.average_offset(C, T, route.outline_length, env.pixel_area_mm2)
        if env.task == "infill":
            out["height_std_um"] = metrics_lib.height_std_um(deposit, C, T)
        return {k: float(v) for k, v in out.items()}

    def place_patch(self, box_mm, height_mm: float) -> None:
        """Lay a flat patch of ink `height_mm` thick on the bed box (x0, y0, x1, y1) mm: a
        calibration sample placed for the camera (as a printed patch is on a real printer)."""
        import jax.numpy as jnp

        x0, y0, x1, y1 = (float(v) for v in box_mm)
        c = (np.arange(self.bed_cells) + 0.5) * self.bed_size_mm / self.bed_cells
        mask = ((c[:, None] >= y0) & (c[:, None] <= y1)) & ((c[None, :] >= x0) & (c[None, :] <= x1))
        with self._lock:
            hf = np.asarray(self._state.heightfield).copy()
            hf[mask] = np.maximum(hf[mask], float(height_mm))
            self._state = self._state.replace(heightfield=jnp.asarray(hf))
            self._version += 1

    def clear(self) -> None:
        """An empty bed again (the ink wiped off), the nozzle where it is."""
        import jax.numpy as jnp

        with self._lock:
            self._state = self._state.replace(heightfield=jnp.zeros_like(self._state.heightfield),
                                              active=jnp.zeros_like(self._state.active))
            self._version += 1


class SimulatedPrinter(FakeMarlin):
    """A Marlin stand-in on a `SimPlant` (module docstring). env: the task's env; bed_origin:
    the printer coordinates (mm) of the bed frame's origin; the other keywords are FakeMarlin's."""

    def __init__(self, env, *, flow: float = 1.0, noise: float = 0.0, seed: int = 0,
                 bed_origin=(0.0, 0.0, 0.0), planner_moves: int = 1, task: str = "", **fake_options):
        super().__init__(planner_moves=planner_moves, **fake_options)
        self.task = task
        self.bed_origin = np.asarray(bed_origin, np.float64).reshape(3)
        self.plant = SimPlant(env, flow=flow, noise=noise, seed=seed)

    @classmethod
    def from_url(cls, url: str) -> "SimulatedPrinter":
        """The virtual printer of a `sim://?task=...&option=value` URL. ValueError naming the
        option if one is unknown or bad, or the task is missing or unknown."""
        import diwbench

        parts = urllib.parse.urlsplit(url)
        if parts.scheme != "sim" or parts.netloc or parts.path not in ("", "/"):
            raise ValueError(f"a virtual printer's URL is sim://?task=TASK[&option=value...], got {url!r}")
        sim_opts: dict[str, Any] = {}
        fake_opts: dict[str, Any] = {}
        for key, value in urllib.parse.parse_qsl(parts.query, keep_blank_values=True):
            if key in _SIM_OPTIONS:
                try:
                    sim_opts[key] = _SIM_OPTIONS[key](value)
                except ValueError:
                    raise ValueError(f"sim:// option {key}={value!r}: not a {'list x,y,z of numbers' if key == 'bed_origin' else _SIM_OPTIONS[key].__name__}") from None
            elif key in fake._URL_OPTIONS:
                try:
                    fake_opts[key] = fake._URL_OPTIONS[key](value)
                except ValueError as err:
                    raise ValueError(f"sim:// option {key}={value!r}: {err}") from None
            else:
                raise ValueError(f"sim:// option {key!r} is unknown; known: {sorted(set(_SIM_OPTIONS) | set(fake._URL_OPTIONS))}")
        task = sim_opts.pop("task", None)
        if not task:
            raise ValueError(f"sim:// needs the task whose simulator is the plant: sim://?task=TASK (got {url!r})")
        if "bed_origin" in sim_opts and len(sim_opts["bed_origin"]) != 3:
            raise ValueError(f"sim:// option bed_origin must be x,y,z (mm), got {sim_opts['bed_origin']!r}")
        try:
            env = diwbench.make(task)
        except ValueError as err:
            raise ValueError(f"sim:// task {task!r}: {err}") from None
        return cls(env, task=task, **sim_opts, **fake_opts)

    def _to_bed(self, move: FakeMove) -> np.ndarray:
        return np.array([move.x, move.y, move.z]) - self.bed_origin

    def _executed(self, move: FakeMove, following: FakeMove | None) -> None:
        xyz = self._to_bed(move)
        prev = self.plant.nozzle_mm
        continues = (following is not None and move.dispensing and following.dispensing
                     and abs(following.z - move.z) < 1e-6 and abs(xyz[2] - prev[2]) < 1e-6)
        self.plant.move(xyz, move.feed_mm_s, move.feed_mm_s if continues else 0.0, move.dispensing)

    def _execute(self, command: str) -> None:
        import re

        word = command.split(";")[0].strip().split()[0].upper() if command.strip() else ""
        if word == "G4" and word not in self.unknown:
            self._run_planner()
            m_p = re.search(r"P([\d.]+)", command.upper())
            m_s = re.search(r"S([\d.]+)", command.upper())
            seconds = float(m_p.group(1)) / 1000.0 if m_p else float(m_s.group(1)) if m_s else 0.0
            if seconds > 0:
                self.plant.move(self.plant.nozzle_mm, 1.0, 0.0, self.dispensing, dwell_s=seconds)
            self.commands.append(command)
            self._say("ok")
            return
        super()._execute(command)
