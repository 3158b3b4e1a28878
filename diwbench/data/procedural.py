"""The embedded default dataset: procedural CAD-like shapes, no files needed. Units mm.

Each shape is a function of (arg, rng, difficulty, bead width) returning a polygon centred on
the origin. `seed=None` gives the shape's nominal form (what `diwbench slice gear` shows);
an integer seed draws its dimensions at random, deterministically. `difficulty` in [0, 1]
sets the feature sizes relative to the bead width w: 0 is generous (walls, webs and teeth of
about 3.5 w), 1 is hard (about 0.7 w, thinner than the bead, so thin features appear).

Shape specs are strings NAME[:ARG]: e.g. `square`, `square:8` (side 8 mm), `gear:12` (12
teeth), `plate-holes:3` (3 holes), `ribs:6` (6 ribs). See SHAPES for names and arguments.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import MultiPolygon, Point, Polygon, box

from diwbench.geometry.errors import ParameterError
from diwbench.geometry.orientation import orient_region

NOMINAL_DIFFICULTY = 0.3


@dataclasses.dataclass(frozen=True)
class ShapeInfo:
    """A procedural shape family: its generator, the meaning and range of ARG, a description."""

    fn: Callable[..., object]
    arg: str | None
    default: float | None
    lo: float | None
    hi: float | None
    integer: bool
    text: str


def _feature(d: float, w: float) -> float:
    """Feature size (mm) at difficulty d: 3.5 w (d = 0) down to 0.7 w (d = 1)."""
    return w * (3.5 - 2.8 * d)


def _u(rng, lo, hi, nominal):
    return nominal if rng is None else float(rng.uniform(lo, hi))


def _square(arg, rng, d, w):
    side = arg if arg is not None else _u(rng, 6.0, 12.0, 10.0)
    return box(-side / 2, -side / 2, side / 2, side / 2)


def _rounded_rect(arg, rng, d, w):
    W, H = _u(rng, 7.0, 12.0, 10.0), _u(rng, 4.0, 9.0, 6.0)
    r = arg if arg is not None else (2.5 - 2.2 * d) * (1.0 if rng is None else float(rng.uniform(0.6, 1.0)))
    r = min(r, 0.49 * min(W, H))
    return box(-W / 2 + r, -H / 2 + r, W / 2 - r, H / 2 - r).buffer(r, quad_segs=16)


def _holes_grid(n, W, H, web, rng, square):
    cols = max(1, int(math.ceil(math.sqrt(n * W / H))))
    rows = int(math.ceil(n / cols))
    cw, ch = W / cols, H / rows
    D = max(min(cw, ch) - web, 0.3)
    holes = []
    k = 0
    for r in range(rows):
        for c in range(cols):
            if k >= n:
                break
            k += 1
            cx, cy = -W / 2 + (c + 0.5) * cw, -H / 2 + (r + 0.5) * ch
            dk = D if rng is None else D * float(rng.uniform(0.6, 1.0))
            if square:
                hole = box(cx - dk / 2, cy - dk / 2, cx + dk / 2, cy + dk / 2)
                if rng is not None and rng.uniform() < 0.5:
                    hole = affinity.rotate(hole, 45.0, origin=(cx, cy))
                    hole = affinity.scale(hole, 1 / math.sqrt(2), 1 / math.sqrt(2), origin=(cx, cy))
            else:
                hole = Point(cx, cy).buffer(dk / 2, quad_segs=16)
            holes.append(hole)
    return holes


def _plate(arg, rng, d, w, square):
    n = int(arg) if arg is not None else (3 if rng is None else int(rng.integers(1, 7)))
    W, H = _u(rng, 8.0, 13.0, 11.0), _u(rng, 5.0, 9.0, 7.0)
    plate = box(-W / 2, -H / 2, W / 2, H / 2)
    holes = _holes_grid(n, W, H, _feature(d, w), rng, square)
    return plate.difference(shapely.union_all(holes))


def _plate_holes(arg, rng, d, w):
    return _plate(arg, rng, d, w, square=False)


def _plate_square_holes(arg, rng, d, w):
    return _plate(arg, rng, d, w, square=True)


def _arm(d, w):
    return w * (6.0 - 4.6 * d)  # 3.6 mm (d = 0) .. 0.84 mm (d = 1) for w = 0.6: always printable


def _l_bracket(arg, rng, d, w):
    a, b = _u(rng, 8.0, 12.0, 10.0), _u(rng, 6.0, 11.0, 8.0)
    t = arg if arg is not None else _arm(d, w) * (1.0 if rng is None else float(rng.uniform(0.9, 1.2)))
    t = min(t, 0.45 * min(a, b))
    shape = box(0, 0, a, t).union(box(0, 0, t, b))
    if t > 2.0:  # mounting hole in the corner
        shape = shape.difference(Point(t / 2, t / 2).buffer(0.3 * t, quad_segs=12))
    return affinity.translate(shape, -a / 2, -b / 2)


def _t_bracket(arg, rng, d, w):
    W, H = _u(rng, 9.0, 13.0, 11.0), _u(rng, 6.0, 10.0, 8.0)
    t = arg if arg is not None else _arm(d, w) * (1.0 if rng is None else float(rng.uniform(0.9, 1.2)))
    t = min(t, 0.45 * min(W, H))
    stem = t if rng is None else t * float(rng.uniform(0.7, 1.3))
    shape = box(-W / 2, H / 2 - t, W / 2, H / 2).union(box(-stem / 2, -H / 2, stem / 2, H / 2))
    return shape


def _polar(radius_fn, n=720):
    th = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    r = radius_fn(th)
    return Polygon(np.c_[r * np.cos(th), r * np.sin(th)])


def _gear(arg, rng, d, w):
    teeth = int(arg) if arg is not None else (int(round(8 + 16 * d)) if rng is None else int(rng.integers(8, 9 + int(22 * d))))
    R = _u(rng, 4.5, 6.0, 5.5)
    depth = _u(rng, 0.8, 1.6, 1.2)
    bore = _u(rng, 0.8, 2.0, 1.5)
    pitch = 2 * math.pi / teeth
    n = max(720, teeth * 24)
    th = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    phase = (th % pitch) / pitch  # 0..1 within one tooth pitch
    # trapezoid tooth: tip 30 %, flanks 15 % each, root 40 %
    up = np.clip((phase - 0.0) / 0.15, 0, 1)
    down = np.clip((0.6 - phase) / 0.15, 0, 1)
    r = (R - depth) + depth * np.minimum(up, down)
    gear = Polygon(np.c_[r * np.cos(th), r * np.sin(th)])
    return gear.difference(Point(0, 0).buffer(bore, quad_segs=16))


def _star(arg, rng, d, w):
    points = int(arg) if arg is not None else (5 if rng is None else int(rng.integers(4, 9)))
    R = _u(rng, 4.5, 6.0, 5.5)
    ratio = 0.6 - 0.3 * d if rng is None else float(rng.uniform(0.55, 0.65)) - 0.3 * d
    ang = np.arange(2 * points) * math.pi / points + math.pi / 2
    rad = np.where(np.arange(2 * points) % 2 == 0, R, R * ratio)
    return Polygon(np.c_[rad * np.cos(ang), rad * np.sin(ang)])


def _slot(arg, rng, d, w):
    n = int(arg) if arg is not None else (2 if rng is None else int(rng.integers(1, 4)))
    W, H = _u(rng, 10.0, 13.0, 11.0), _u(rng, 5.0, 8.0, 6.5)
    r = min(1.0, 0.2 * H)
    plate = box(-W / 2 + r, -H / 2 + r, W / 2 - r, H / 2 - r).buffer(r, quad_segs=12)
    web = _feature(d, w)
    sw = max((H - (n + 1) * web) / n, 0.3)  # slot width
    sw = min(sw, 2.2)
    total = n * sw + (n - 1) * web
    slots = []
    for k in range(n):
        y = -total / 2 + sw / 2 + k * (sw + web)
        L = W - 2 * max(web, 1.0) - sw
        slots.append(shapely.LineString([(-L / 2, y), (L / 2, y)]).buffer(sw / 2, quad_segs=12))
    return plate.difference(shapely.union_all(slots))


def _ribs(arg, rng, d, w):
    n = int(arg) if arg is not None else (5 if rng is None else int(rng.integers(3, 8)))
    base_h = _u(rng, 1.5, 2.5, 2.0)
    rib_len = _u(rng, 4.0, 7.0, 6.0)
    widths = np.linspace(w * (3.0 - 1.5 * d), w * (1.5 - 1.1 * d), n)
    if rng is not None:
        rng.shuffle(widths)
    gap = 2.0 * w
    while n > 1 and float(widths[:n].sum() + gap * (n + 1)) > 13.0:  # keep it on the bed
        n -= 1
    widths = widths[:n]
    W = float(widths.sum() + gap * (n + 1))
    shape = box(-W / 2, 0, W / 2, base_h)
    x = -W / 2 + gap
    ribs = []
    for rw in widths:
        ribs.append(box(x, base_h - 1e-9, x + rw, base_h + rib_len))
        x += rw + gap
    shape = shape.union(shapely.union_all(ribs))
    return affinity.translate(shape, 0, -(base_h + rib_len) / 2)


def _concave(arg, rng, d, w):
    lobes = int(arg) if arg is not None else (3 if rng is None else int(rng.integers(2, 7)))
    R = _u(rng, 4.0, 5.5, 5.0)
    amp = 0.15 + 0.25 * d
    if rng is None:
        coef = [(lobes, amp, 0.0), (lobes * 2 + 1, 0.3 * amp, 0.7)]
    else:
        coef = [(lobes, amp * float(rng.uniform(0.7, 1.0)), float(rng.uniform(0, 2 * math.pi)))]
        coef += [(int(k), amp * float(rng.uniform(0.1, 0.35)), float(rng.uniform(0, 2 * math.pi))) for k in rng.integers(2, 9, size=2)]

    def radius(th):
        r = np.ones_like(th)
        for k, a, ph in coef:
            r = r + a * np.cos(k * th + ph)
        return R * np.maximum(r, 0.25)

    return _polar(radius, 720)


def _ring(arg, rng, d, w):
    R = _u(rng, 4.0, 6.0, 5.0)
    t = arg if arg is not None else _arm(d, w) * (1.0 if rng is None else float(rng.uniform(0.9, 1.2)))
    t = min(t, 0.8 * R)
    return Point(0, 0).buffer(R, quad_segs=32).difference(Point(0, 0).buffer(R - t, quad_segs=32))


SHAPES: dict[str, ShapeInfo] = {
    "square": ShapeInfo(_square, "side mm", 10.0, 0.5, 18.0, False, "plain axis-aligned square (default side 10 mm)"),
    "rounded-rect": ShapeInfo(_rounded_rect, "corner radius mm", None, 0.0, 6.0, False, "rounded rectangle"),
    "plate-holes": ShapeInfo(_plate_holes, "holes", 3, 1, 24, True, "plate with round holes"),
    "plate-square-holes": ShapeInfo(_plate_square_holes, "holes", 3, 1, 24, True, "plate with square holes"),
    "l-bracket": ShapeInfo(_l_bracket, "arm thickness mm", None, 0.1, 6.0, False, "L-bracket"),
    "t-bracket": ShapeInfo(_t_bracket, "arm thickness mm", None, 0.1, 6.0, False, "T-bracket"),
    "gear": ShapeInfo(_gear, "teeth", 12, 3, 60, True, "spur gear with a bore"),
    "star": ShapeInfo(_star, "points", 5, 3, 24, True, "star (sharp tips)"),
    "slot": ShapeInfo(_slot, "slots", 2, 1, 6, True, "rounded plate with obround slots"),
    "ribs": ShapeInfo(_ribs, "ribs", 5, 1, 12, True, "comb of thin ribs of decreasing width"),
    "concave": ShapeInfo(_concave, "lobes", 3, 2, 12, True, "blob with a concave outline"),
    "ring": ShapeInfo(_ring, "wall mm", None, 0.1, 5.0, False, "annulus"),
}
"""Procedural shape families by name."""


def shape_help() -> str:
    """One line per shape: NAME[:ARG] and what it is (used by `diwbench slice --help`)."""
    lines = []
    for name, info in SHAPES.items():
        arg = f"[:{info.arg.replace(' ', '_')}]" if info.arg else ""
        lines.append(f"{name}{arg}: {info.text}")
    return "; ".join(lines)


def parse_shape_spec(spec: str) -> tuple[str, float | None]:
    """'gear:12' -> ('gear', 12.0). Raises ParameterError for an unknown name or bad ARG."""
    name, _, arg_text = str(spec).strip().partition(":")
    name = name.strip().lower()
    if name not in SHAPES:
        raise ParameterError(f"shape {spec!r}: unknown shape name {name!r} (known: {', '.join(SHAPES)})")
    info = SHAPES[name]
    if not arg_text:
        return name, None
    try:
        arg = float(arg_text)
    except ValueError:
        raise ParameterError(f"shape {spec!r}: ARG {arg_text!r} is not a number ({info.arg})") from None
    if info.integer:
        if arg != int(arg):
            raise ParameterError(f"shape {spec!r}: ARG must be an integer number of {info.arg}")
    if not (info.lo <= arg <= info.hi):
        raise ParameterError(f"shape {spec!r}: ARG ({info.arg}) must be in [{info.lo:g}, {info.hi:g}], got {arg:g}")
    return name, arg


def is_shape_spec(text: str) -> bool:
    """True if `text` names a procedural shape (with or without ARG)."""
    return str(text).strip().partition(":")[0].lower() in SHAPES


def make_shape(
    spec: str,
    seed: int | None = None,
    difficulty: float | None = None,
    bead_width_mm: float = 0.6,
) -> MultiPolygon:
    """The procedural shape `spec` (NAME[:ARG]) centred on the origin, oriented, mm.

    seed None: nominal dimensions; an int: dimensions drawn from numpy's default_rng(seed).
    difficulty: [0, 1], None = NOMINAL_DIFFICULTY (0.3).
    """
    name, arg = parse_shape_spec(spec)
    d = NOMINAL_DIFFICULTY if difficulty is None else float(difficulty)
    if not 0.0 <= d <= 1.0:
        raise ParameterError(f"difficulty: expected a value in [0, 1], got {difficulty!r}")
    rng = None if seed is None else np.random.default_rng(int(seed))
    geom = SHAPES[name].fn(arg, rng, d, bead_width_mm)
    region = orient_region(geom, min_area=1e-9)
    x0, y0, x1, y1 = region.bounds
    return orient_region(affinity.translate(region, -(x0 + x1) / 2, -(y0 + y1) / 2))
