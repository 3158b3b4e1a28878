"""`diwbench slice FILE_OR_SHAPE`: slice a mesh file or a built-in procedural shape.

Prints a short summary (or JSON with --json) and optionally draws a PNG of target, outline,
infill and travel moves. Bad input exits with status 2 and a one-line error.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from diwbench.data.procedural import NOMINAL_DIFFICULTY, SHAPES, is_shape_spec, shape_help
from diwbench.geometry.errors import SliceError

EPILOG = (
    "FILE_OR_SHAPE is a mesh file (.stl, .obj, .ply, .off) or a procedural shape NAME[:ARG]. "
    f"Shapes: {shape_help()}. "
    "Without --seed a shape has its nominal dimensions; --seed N draws them at random "
    "(deterministic); --difficulty sets feature sizes relative to the bead (0 easy .. 1 hard). "
    "Meshes are scaled to a 22 mm volume, cut at --height (fraction of the z-extent) and scaled "
    "so the slice's larger side is --scale x the bed (default 0.6 for meshes; shapes keep their "
    "size in mm unless --scale is given)."
)


def _floats3(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected RX,RY,RZ in degrees, got {text!r}") from None
    if len(vals) == 1:
        return (0.0, 0.0, vals[0])
    if len(vals) != 3:
        raise argparse.ArgumentTypeError(f"expected RX,RY,RZ in degrees (or one RZ), got {text!r}")
    return vals  # type: ignore[return-value]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EPILOG
    parser.add_argument("target", metavar="FILE_OR_SHAPE", help="mesh file, or shape NAME[:ARG] (e.g. square, gear:12, plate-holes:3)")
    parser.add_argument("--height", type=float, default=0.5, metavar="F", help="cut height, fraction of the mesh's z-extent in [0, 1] (default 0.5)")
    parser.add_argument("--scale", type=float, default=None, metavar="S", help="slice's larger side as a fraction of the bed, (0, 1] (default: 0.6 for meshes, native size for shapes)")
    parser.add_argument("--rotate", type=_floats3, default=None, metavar="RX,RY,RZ", help="rotation in degrees about x, y, z before slicing (shapes: RZ only)")
    parser.add_argument("--seed", type=int, default=None, help="random dimensions for a shape (default: nominal)")
    parser.add_argument("--difficulty", type=float, default=None, metavar="D", help=f"shape feature difficulty in [0, 1] (default {NOMINAL_DIFFICULTY})")
    parser.add_argument("--bead-width", type=float, default=0.6, metavar="MM", help="bead width w in mm (default 0.6)")
    parser.add_argument("--bed-size", type=float, default=18.0, metavar="MM", help="bed side L in mm (default 18)")
    parser.add_argument("--resolution", type=int, default=512, metavar="PX", help="image side in pixels (default 512)")
    parser.add_argument("--join", choices=("miter", "round"), default="miter", help="offset join type (default miter)")
    parser.add_argument("--infill-angle", type=float, default=0.0, metavar="DEG", help="infill line direction, degrees from +x (default 0)")
    parser.add_argument("--png", metavar="OUT", default=None, help="write a drawing of target, outline, infill and travel moves")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def _build(args):
    from diwbench.data.specs import SliceSpec, build_slice, procedural_spec
    from diwbench.geometry.config import SliceConfig
    from diwbench.geometry.mesh_io import MESH_EXTENSIONS
    from diwbench.geometry.slicing import check_height

    cfg = SliceConfig(
        bead_width_mm=args.bead_width,
        bed_size_mm=args.bed_size,
        resolution=args.resolution,
        join=args.join,
        infill_angle_deg=args.infill_angle,
    )
    check_height(args.height, "--height")
    target = args.target
    path = Path(target)
    looks_like_file = path.suffix.lower() in MESH_EXTENSIONS or path.exists() or "/" in target
    if looks_like_file or not is_shape_spec(target):
        if not looks_like_file:
            raise SliceError(f"{target}: no such file, and not a shape name (shapes: {', '.join(SHAPES)})")
        scale = 0.6 if args.scale is None else args.scale
        spec = SliceSpec(key=path.stem, source="mesh", path=str(path), cut_height=args.height,
                         slice_scale=scale, rotation_deg=tuple(args.rotate or (0.0, 0.0, 0.0)))
    else:
        rz = 0.0 if args.rotate is None else args.rotate[2]
        spec = procedural_spec(target, seed=args.seed, difficulty=args.difficulty, slice_scale=args.scale, rotation_deg=rz)
    return build_slice(spec, cfg)


def _print_summary(sl, png: str | None) -> None:
    from rich.console import Console
    from rich.table import Table

    s = sl.summary()
    table = Table(title=f"slice {sl.name}", show_header=False)
    rows = [
        ("outline length l", f"{s['outline_length_mm']:.3f} mm"),
        ("target area", f"{s['target_area_mm2']:.3f} mm^2"),
        ("islands / holes", f"{s['islands']} / {s['holes']}"),
        ("printed length", f"{s['printed_length_mm']:.3f} mm"),
        ("travel length", f"{s['travel_length_mm']:.3f} mm"),
        ("segments", str(s["segments"])),
        ("thin features", str(len(sl.thin_features))),
    ]
    for f in sl.thin_features[:5]:
        rows.append(("", f"{f.kind} at ({f.centroid[0]:.2f}, {f.centroid[1]:.2f}) mm, width ~{f.width_mm:.2f} mm, {f.area_mm2:.3f} mm^2"))
    for note in sl.meta.get("notes", []) or []:
        rows.append(("note", note))
    if png:
        rows.append(("drawing", png))
    for k, v in rows:
        table.add_row(k, v)
    Console().print(table)


def run(args: argparse.Namespace) -> int:
    try:
        sl = _build(args)
        png = None
        if args.png:
            from diwbench.geometry.plot import draw_slice

            png = draw_slice(sl, args.png)
    except (SliceError, ValueError, OSError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"diwbench slice: error: {msg}", file=sys.stderr)
        return 2
    try:
        if args.json:
            out = sl.summary()
            if png:
                out["png"] = png
            print(json.dumps(out, indent=2))
        else:
            _print_summary(sl, png)
    except BrokenPipeError:  # e.g. piped into `head`
        sys.stderr.close()
    return 0
