"""Print paths: the outline (boundary offset inward by w/2), zig-zag infill, and the travel
moves between them, as a typed sequence of straight segments in mm (bed frame).

Segment kinds: SEG_PRINT (nozzle down at `print_height_mm`, depositing) and SEG_TRAVEL (nozzle
lifted by `lift_mm`: up at the start, straight move, down at the end; nothing deposited).
Roles: ROLE_OUTLINE, ROLE_INFILL (lines and their connectors), ROLE_TRAVEL.

Order: islands one after another (nearest first, starting from the bed origin); within an
island its outer outline ring (counter-clockwise), then its hole rings (clockwise, nearest
first), then its infill runs (nearest first, either end). So the material is always on the
left of the outline's print direction. Ring starts and run directions are picked to shorten
the travel moves, and the next run is chosen by travel length plus
`travel_crossing_penalty_mm` per already printed segment the travel would cross.
"""

from __future__ import annotations

import dataclasses
from typing import Iterator, NamedTuple

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Point

from diwbench.geometry.config import SliceConfig
from diwbench.geometry.infill import zigzag_runs
from diwbench.geometry.offset import offset_region

SEG_PRINT = 0
SEG_TRAVEL = 1
ROLE_OUTLINE = 0
ROLE_INFILL = 1
ROLE_TRAVEL = 2
KIND_NAMES = {SEG_PRINT: "print", SEG_TRAVEL: "travel"}
ROLE_NAMES = {ROLE_OUTLINE: "outline", ROLE_INFILL: "infill", ROLE_TRAVEL: "travel"}


class Segment(NamedTuple):
    """One straight move: start and end (x, y) in mm, kind (SEG_*), role (ROLE_*)."""

    start: tuple[float, float]
    end: tuple[float, float]
    kind: int
    role: int


@dataclasses.dataclass(frozen=True)
class PrintPath:
    """N segments as arrays: start, end (N, 2) float64 mm; kind, role (N,) int8; piece (N,)
    int32 (index of the contiguous print piece, -1 for travel moves)."""

    start: np.ndarray
    end: np.ndarray
    kind: np.ndarray
    role: np.ndarray
    piece: np.ndarray
    print_height_mm: float = 0.254
    lift_mm: float = 1.0

    def __len__(self) -> int:
        return int(self.start.shape[0])

    def __iter__(self) -> Iterator[Segment]:
        for i in range(len(self)):
            yield Segment(tuple(self.start[i]), tuple(self.end[i]), int(self.kind[i]), int(self.role[i]))

    @property
    def lengths(self) -> np.ndarray:
        """(N,) segment lengths, mm."""
        return np.linalg.norm(self.end - self.start, axis=1)

    def length(self, kind: int | None = None, role: int | None = None) -> float:
        """Total length (mm) of the segments of that kind and/or role."""
        sel = np.ones(len(self), bool)
        if kind is not None:
            sel &= self.kind == kind
        if role is not None:
            sel &= self.role == role
        return float(self.lengths[sel].sum())

    @property
    def printed_length(self) -> float:
        return self.length(kind=SEG_PRINT)

    @property
    def travel_length(self) -> float:
        return self.length(kind=SEG_TRAVEL)

    def polylines(self, role: int | None = None) -> list[np.ndarray]:
        """Contiguous print pieces as (K, 2) vertex arrays (optionally only one role)."""
        out = []
        for p in np.unique(self.piece[self.piece >= 0]):
            sel = self.piece == p
            if role is not None and not np.all(self.role[sel] == role):
                continue
            out.append(np.vstack([self.start[sel], self.end[sel][-1:]]))
        return out

    def waypoints(self) -> np.ndarray:
        """(M, 4) nozzle way points [x, y, z, printing(0/1)] in mm: z = print_height_mm while
        printing, travel moves lift to print_height_mm + lift_mm, move, and lower again."""
        z0, z1 = self.print_height_mm, self.print_height_mm + self.lift_mm
        if len(self) == 0:
            return np.zeros((0, 4))
        pts = [(*self.start[0], z0, 0.0)]
        for s in self:
            if s.kind == SEG_TRAVEL:
                pts += [(*s.start, z1, 0.0), (*s.end, z1, 0.0), (*s.end, z0, 0.0)]
            else:
                pts.append((*s.end, z0, 1.0))
        return np.asarray(pts)


@dataclasses.dataclass(frozen=True)
class PathPlan:
    """A path and the regions it came from: the outline region (the region offset by -w/2;
    its boundary rings are the outline path) and the infill clip region."""

    path: PrintPath
    outline_region: MultiPolygon
    infill_region: MultiPolygon


def _crossings(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> int:
    """Number of segments (a_i, b_i) that the segment p-q properly crosses."""
    if len(a) == 0:
        return 0
    d = q - p

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    s1 = cross(d, a - p)
    s2 = cross(d, b - p)
    e = b - a
    s3 = cross(e, p - a)
    s4 = cross(e, q - a)
    return int(np.count_nonzero((s1 * s2 < 0) & (s3 * s4 < 0)))


def _ring_from(ring: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Closed ring (K+1, 2) starting (and ending) at the vertex nearest to pos."""
    k = int(np.argmin(np.sum((ring - pos) ** 2, axis=1)))
    r = np.roll(ring, -k, axis=0)
    return np.vstack([r, r[:1]])


def _open_ring(coords) -> np.ndarray:
    xy = np.asarray(coords, dtype=np.float64)
    return xy[:-1] if len(xy) > 1 and np.allclose(xy[0], xy[-1]) else xy


def plan_path(region: MultiPolygon, config: SliceConfig | None = None, start_xy=(0.0, 0.0)) -> PathPlan:
    """Outline, infill and travel moves for an oriented `region` on the bed (mm)."""
    cfg = config or SliceConfig()
    w = cfg.bead_width_mm
    outline_region = offset_region(region, -w / 2.0, cfg.join, cfg.miter_limit, cfg.arc_tolerance_mm)
    infill_region = offset_region(outline_region, -cfg.infill_inset, cfg.join, cfg.miter_limit, cfg.arc_tolerance_mm) if cfg.infill_inset > 0 else outline_region
    centre = (cfg.bed_size_mm / 2.0, cfg.bed_size_mm / 2.0)
    runs = zigzag_runs(
        infill_region, w, cfg.infill_angle_deg, cfg.min_infill_run, cfg.max_connector, origin=centre, tol=0.02 * w
    )
    islands = list(outline_region.geoms)
    # infill runs per island
    run_island = []
    for run in runs:
        pt = Point(run[0])
        hits = [i for i, isl in enumerate(islands) if isl.buffer(1e-6).covers(pt)] if len(islands) > 1 else [0]
        run_island.append(hits[0] if hits else int(np.argmin([isl.distance(pt) for isl in islands])))
    pieces: list[tuple[np.ndarray, int]] = []  # (polyline, role)
    pos = np.asarray(start_xy, dtype=np.float64)
    printed_a: list[np.ndarray] = []
    printed_b: list[np.ndarray] = []

    def emit(poly: np.ndarray, role: int) -> None:
        nonlocal pos
        pieces.append((poly, role))
        printed_a.append(poly[:-1])
        printed_b.append(poly[1:])
        pos = poly[-1]

    remaining = list(range(len(islands)))
    while remaining:
        ext = {i: _open_ring(islands[i].exterior.coords) for i in remaining}
        i = min(remaining, key=lambda k: float(np.min(np.sum((ext[k] - pos) ** 2, axis=1))))
        remaining.remove(i)
        emit(_ring_from(ext[i], pos), ROLE_OUTLINE)
        holes = [_open_ring(r.coords) for r in islands[i].interiors]
        while holes:
            j = min(range(len(holes)), key=lambda k: float(np.min(np.sum((holes[k] - pos) ** 2, axis=1))))
            emit(_ring_from(holes.pop(j), pos), ROLE_OUTLINE)
        todo = [runs[k] for k in range(len(runs)) if run_island[k] == i]
        while todo:
            a = np.concatenate(printed_a)
            b = np.concatenate(printed_b)
            cands = []
            for k, run in enumerate(todo):
                cands.append((float(np.linalg.norm(run[0] - pos)), k, False))
                cands.append((float(np.linalg.norm(run[-1] - pos)), k, True))
            cands.sort()
            best = None
            for dist, k, rev in cands[:8]:
                entry = todo[k][-1] if rev else todo[k][0]
                cost = dist + cfg.travel_crossing_penalty_mm * _crossings(pos, entry, a, b)
                if best is None or cost < best[0]:
                    best = (cost, k, rev)
            _, k, rev = best
            run = todo.pop(k)
            emit(run[::-1] if rev else run, ROLE_INFILL)
    # assemble segments
    starts, ends, kinds, roles, piece_ids = [], [], [], [], []
    prev_end = None
    for n, (poly, role) in enumerate(pieces):
        if prev_end is not None and np.linalg.norm(poly[0] - prev_end) > 1e-9:
            starts.append(prev_end[None])
            ends.append(poly[:1])
            kinds.append(np.array([SEG_TRAVEL]))
            roles.append(np.array([ROLE_TRAVEL]))
            piece_ids.append(np.array([-1]))
        seg_a, seg_b = poly[:-1], poly[1:]
        keep = np.linalg.norm(seg_b - seg_a, axis=1) > 1e-12
        starts.append(seg_a[keep])
        ends.append(seg_b[keep])
        m = int(keep.sum())
        kinds.append(np.full(m, SEG_PRINT))
        roles.append(np.full(m, role))
        piece_ids.append(np.full(m, n))
        prev_end = poly[-1]
    if starts:
        path = PrintPath(
            np.concatenate(starts), np.concatenate(ends), np.concatenate(kinds).astype(np.int8),
            np.concatenate(roles).astype(np.int8), np.concatenate(piece_ids).astype(np.int32),
            cfg.print_height_mm, cfg.lift_mm,
        )
    else:
        z2 = np.zeros((0, 2))
        z1 = np.zeros(0, np.int8)
        path = PrintPath(z2, z2, z1, z1, z1.astype(np.int32), cfg.print_height_mm, cfg.lift_mm)
    return PathPlan(path, outline_region, infill_region)


def path_multilinestring(path: PrintPath, role: int | None = None) -> shapely.MultiLineString:
    """The print pieces of `path` as one shapely MultiLineString (mm)."""
    return shapely.MultiLineString([p for p in path.polylines(role) if len(p) >= 2])
