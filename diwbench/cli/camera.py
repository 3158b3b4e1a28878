"""`diwbench camera`: calibrate the camera above the bed, check a calibration, show what it sees.

    diwbench camera board --task Outline-v0 --out board.png                  # the board to print, and its settings
    diwbench camera calibrate --task Outline-v0 --board-frame board.jpg --bare bare.jpg \\
        --patch patch.jpg --patch-box 4.5,4.5,13.5,13.5 --patch-height 0.2 --out camera.json
    diwbench camera calibrate --task Outline-v0 --camera 0 ...               # frames from the camera, on Enter
    diwbench camera calibrate --task Outline-Tiny-v0 --virtual virtual:// --out out/virtual-camera.json
    diwbench camera check camera.json --frame board-again.jpg                # has the camera moved?
    diwbench camera show camera.json --frame print.jpg --task Outline-v0 --slice 3

`calibrate` fits the camera-to-bed homography to a ChArUco board (or a checkerboard) laid on
the bed where the board's settings say (`--origin-mm`, docs/printer.md), with the lens's
intrinsics if given (`--intrinsics`), and the ink model from a frame of the bare bed and one
with a patch of ink in a known box (of known thickness, for thickness). It writes the
calibration (JSON, with the bare bed's image beside it) and a figure of what was found (PNG:
corners, their reprojection, the rectified bed, the ink density). `--virtual URL` calibrates
the virtual camera (`virtual://?options`, as `diwbench print --camera` takes it;
`renderer=mujoco` draws it with MuJoCo's renderer) from its own frames. `check` reports a
calibration's reprojection error on a new frame of the board; `show` draws a frame rectified,
with its ink density and coverage.
"""

from __future__ import annotations

import argparse
import os

from diwbench.cli.arguments import floats, positive_float
from diwbench.jsonio import add_json_argument, emit_json


def _board_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("the board (default: a 5 x 5 ChArUco board over 3/4 of the bed, centred)")
    g.add_argument("--board", metavar="FILE.json", help="the board's settings (as `diwbench camera board` writes)")
    g.add_argument("--board-kind", choices=("charuco", "checkerboard"), default=None)
    g.add_argument("--squares", type=floats, default=None, metavar="COLS,ROWS")
    g.add_argument("--square-mm", type=positive_float, default=None)
    g.add_argument("--marker-mm", type=positive_float, default=None)
    g.add_argument("--dictionary", default=None, help="an OpenCV ArUco dictionary (default DICT_4X4_50)")
    g.add_argument("--origin-mm", type=floats, default=None, metavar="X,Y",
                   help="bed position of the sheet's top-left corner (the board extends toward -y from it)")
    g.add_argument("--rotation-deg", type=float, default=None)


def _bed_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", help="the task whose bed the camera sees (its bed size and grid)")
    p.add_argument("--bed-mm", type=positive_float, default=None, help="the bed's side, mm (instead of --task)")
    p.add_argument("--bed-cells", type=int, default=None, help="the bed grid's cells per side (instead of --task)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    b = sub.add_parser("board", help="write the calibration board's picture (to print) and its settings")
    _bed_arguments(b)
    _board_arguments(b)
    b.add_argument("--px-per-mm", type=positive_float, default=100.0, help="picture resolution (default 100 px/mm)")
    b.add_argument("--out", required=True, metavar="BOARD.png", help="the picture; its settings go to BOARD.json")
    add_json_argument(b, "the board's settings")

    c = sub.add_parser("calibrate", help="fit the camera-to-bed mapping and the ink model; write CAMERA.json and a figure")
    _bed_arguments(c)
    _board_arguments(c)
    c.add_argument("--board-frame", metavar="IMG", help="a frame of the board on the bed")
    c.add_argument("--bare", metavar="IMG", help="a frame of the bare bed")
    c.add_argument("--patch", metavar="IMG", help="a frame with the ink patch")
    c.add_argument("--camera", metavar="SOURCE", help="take the frames from this camera instead (asks for each)")
    c.add_argument("--virtual", metavar="URL", help="calibrate the virtual camera virtual://[?options] from its own frames")
    c.add_argument("--patch-box", type=floats, default=None, metavar="X0,Y0,X1,Y1",
                   help="the patch's box on the bed, mm (default with --virtual: the bed's middle half)")
    c.add_argument("--patch-height", type=positive_float, default=None, metavar="MM",
                   help="the patch's thickness, mm (to measure thickness; default with --virtual 0.2)")
    c.add_argument("--intrinsics", metavar="FILE", help="the lens's camera matrix and distortion (JSON or OpenCV YAML)")
    c.add_argument("--out", required=True, metavar="CAMERA.json")
    c.add_argument("--png", metavar="OUT.png", help="the figure (default: CAMERA.png beside the calibration)")
    c.add_argument("--force", action="store_true", help="write over an existing calibration")
    add_json_argument(c, "the calibration's fit")

    k = sub.add_parser("check", help="a calibration's reprojection error on a new frame of the board")
    k.add_argument("calibration", metavar="CAMERA.json")
    k.add_argument("--frame", metavar="IMG", help="a frame of the board where it was (default: from --camera)")
    k.add_argument("--camera", metavar="SOURCE")
    k.add_argument("--max-px", type=positive_float, default=1.0,
                   help="reprojection error (rms px) above which the calibration fails the check (default 1)")
    k.add_argument("--png", metavar="OUT.png")
    add_json_argument(k, "the check")

    s = sub.add_parser("show", help="a frame rectified, its ink density and coverage")
    s.add_argument("calibration", metavar="CAMERA.json")
    s.add_argument("--frame", metavar="IMG", help="an image (default: one frame from --camera)")
    s.add_argument("--camera", metavar="SOURCE")
    s.add_argument("--task", help="outline this task's target on the coverage (with --slice)")
    s.add_argument("--slice", type=int, default=0)
    s.add_argument("--png", required=True, metavar="OUT.png")
    add_json_argument(s, "the frame's numbers")


class _Bad(ValueError):
    pass


def _bed(args) -> tuple[float, int]:
    if args.task:
        import diwbench

        cfg = diwbench.make(args.task).sim.config
        return float(cfg.bed_size_mm), int(cfg.bed_cells)
    if args.bed_mm and args.bed_cells:
        if args.bed_cells < 8:
            raise _Bad(f"--bed-cells must be >= 8, got {args.bed_cells}")
        return float(args.bed_mm), int(args.bed_cells)
    raise _Bad("give --task TASK (its bed) or both --bed-mm and --bed-cells")


def _board(args, bed_mm: float):
    import json

    from diwbench.camera.board import Board

    if args.board:
        try:
            with open(args.board) as f:
                d = json.load(f)
        except (OSError, ValueError) as err:
            raise _Bad(f"--board {args.board}: {err}") from None
        base = Board.from_dict(d, f"--board {args.board}")
    else:
        base = Board.for_bed(bed_mm, kind=args.board_kind or "charuco")
    over = {}
    if args.board_kind:
        over["kind"] = args.board_kind
    if args.squares:
        if len(args.squares) != 2 or any(v != int(v) for v in args.squares):
            raise _Bad(f"--squares must be COLS,ROWS (whole numbers), got {args.squares}")
        over["squares"] = tuple(int(v) for v in args.squares)
    for key in ("square_mm", "marker_mm", "dictionary", "rotation_deg"):
        if getattr(args, key) is not None:
            over[key] = getattr(args, key)
    if args.origin_mm:
        if len(args.origin_mm) != 2:
            raise _Bad(f"--origin-mm must be X,Y, got {args.origin_mm}")
        over["origin_mm"] = tuple(args.origin_mm)
    d = {**base.to_dict(), **over}
    return Board.from_dict({k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}, "the board")


def _image(path: str, what: str):
    import cv2

    if not path:
        raise _Bad(f"give {what}")
    if not os.path.isfile(path):
        raise _Bad(f"{what} {path}: no such file")
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise _Bad(f"{what} {path}: OpenCV cannot read it as an image")
    return img


def _grab(source: str, prompt: str | None):
    from diwbench.camera.source import open_camera

    if prompt:
        input(f"{prompt}, then press Enter ")
    with open_camera(source) as cam:
        for _ in range(3):  # a fresh camera's first frames may still be adjusting
            frame = cam.read()
        return frame.image


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from diwbench.camera.source import CameraError

    console = Console(stderr=True, soft_wrap=True)
    try:
        out = {"board": _cmd_board, "calibrate": _cmd_calibrate, "check": _cmd_check, "show": _cmd_show}[args.action](
            args, console)
    except (_Bad, ValueError, CameraError) as err:
        console.print(f"[red]diwbench camera {args.action}: {err}[/red]")
        return 2
    code = out.pop("_exit", 0)
    emit_json(args.json, out)
    return code


def _cmd_board(args, console) -> dict:
    import cv2

    bed_mm, _ = _bed(args)
    board = _board(args, bed_mm)
    img = board.image(args.px_per_mm, margin_mm=0.5 * board.square_mm)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    if not cv2.imwrite(args.out, img):
        raise _Bad(f"--out {args.out}: cannot write an image there")
    settings = os.path.splitext(args.out)[0] + ".json"
    from diwbench.jsonio import write_json

    write_json(settings, board.to_dict())
    w, h = board.size_mm
    console.print(f"board {board.squares[0]} x {board.squares[1]} {board.kind}, {w:g} x {h:g} mm, printed at "
                  f"{args.px_per_mm:g} px/mm: {args.out} (settings {settings}); lay it face up with its top-left "
                  f"corner at {list(board.origin_mm)} mm on the bed, its top edge along +x")
    return {"board": board.to_dict(), "png": args.out, "settings": settings}


def _cmd_calibrate(args, console) -> dict:
    from diwbench.camera.calibration import fit_camera, load_intrinsics
    from diwbench.camera.figures import plot_calibration

    if os.path.exists(args.out) and not args.force:
        raise _Bad(f"--out {args.out}: a file exists there already (--force to replace it)")
    bed_mm, cells = _bed(args)
    board = _board(args, bed_mm)
    intrinsics = load_intrinsics(args.intrinsics) if args.intrinsics else None
    if args.virtual:
        from diwbench.camera.virtual import StaticBed, calibrate_virtual, default_patch_box, virtual_camera_from_url

        if args.board_frame or args.bare or args.patch or args.camera or args.intrinsics:
            raise _Bad("--virtual takes its own frames and knows its lens: leave out --board-frame, --bare, --patch, "
                       "--camera and --intrinsics")
        bed = StaticBed(bed_mm, cells)
        box = tuple(args.patch_box) if args.patch_box else default_patch_box(bed_mm)
        with virtual_camera_from_url(args.virtual, bed) as cam:
            renderer = cam.renderer.name
            cal, frames = calibrate_virtual(cam, bed, board=board, patch_box_mm=box,
                                            patch_height_mm=args.patch_height or 0.2)
        board_frame, bare, patch = frames["board"], frames["bare"], frames["patch"]
        found = board.detect(board_frame)
    else:
        renderer = None
        if args.camera:
            board_frame = _grab(args.camera, "lay the board on the bed where its settings say")
        else:
            board_frame = _image(args.board_frame, "--board-frame IMG (a frame of the board on the bed)")
        found = board.detect(board_frame)
        cal = fit_camera(board_frame, board, bed_size_mm=bed_mm, bed_cells=cells, intrinsics=intrinsics)
        bare = patch = None
        if args.bare or args.patch or args.camera:
            if not args.patch_box:
                raise _Bad("the ink model needs the patch's box on the bed: --patch-box X0,Y0,X1,Y1 (mm)")
            if args.camera:
                bare = _grab(args.camera, "take the board away (the bare bed)")
                patch = _grab(args.camera, "print or place the ink patch in its box")
            else:
                bare = _image(args.bare, "--bare IMG (a frame of the bare bed)")
                patch = _image(args.patch, "--patch IMG (a frame with the ink patch)")
            if len(args.patch_box) != 4:
                raise _Bad(f"--patch-box must be X0,Y0,X1,Y1 (mm), got {args.patch_box}")
            cal = cal.with_ink(bare, patch, args.patch_box, patch_height_mm=args.patch_height)
    written = cal.save(args.out)
    png = args.png or os.path.splitext(args.out)[0] + ".png"
    plot_calibration(cal, board_frame, found, png, patch_frame=patch, title=f"camera calibration {args.out}")
    d = cal.to_dict()
    summary = {"calibration": args.out, "files": written, "png": png, "corners": cal.corners,
               "reprojection_px": d["reprojection_px"], "reprojection_max_px": d["reprojection_max_px"],
               "reprojection_mm": d["reprojection_mm"], "px_per_mm": cal.px_per_mm(),
               "ink": d["ink"], "board": d["board"], "intrinsics": cal.camera_matrix is not None}
    if renderer is not None:
        summary["virtual_renderer"] = renderer
    ink = "" if cal.ink_model is None else (f"; ink: patch contrast {cal.ink_model.patch_contrast:.2f}, bare-bed noise "
                                            f"{cal.ink_model.noise:.3f} of it"
                                            + ("" if cal.ink_model.patch_height_mm is None
                                               else f", thickness from {cal.ink_model.patch_height_mm:g} mm"))
    who = "camera" if renderer is None else f"virtual camera ({renderer} renderer)"
    console.print(f"{who} calibrated from {cal.corners} corners: reprojection {cal.reprojection_px:.3f} px rms "
                  f"(max {cal.reprojection_max_px:.3f}), {1000 * cal.reprojection_mm:.1f} um on the bed, "
                  f"{cal.px_per_mm():.0f} px/mm{ink}; {args.out}, figure {png}")
    return summary


def _frame(args, what: str):
    if args.frame:
        return _image(args.frame, "--frame IMG")
    if args.camera:
        return _grab(args.camera, None)
    raise _Bad(f"give --frame IMG or --camera SOURCE ({what})")


def _cmd_check(args, console) -> dict:
    import numpy as np

    from diwbench.camera.calibration import load_calibration
    from diwbench.camera.figures import plot_calibration

    cal = load_calibration(args.calibration)
    if cal.board is None:
        raise _Bad(f"{args.calibration}: it records no board, so there is nothing to check against")
    frame = _frame(args, "a frame of the board where it lay when calibrated")
    cal.check_frame(frame)
    found = cal.board.detect(frame)
    bed = cal.image_to_bed(found.image_px)
    err_mm = np.linalg.norm(bed - found.bed_mm, axis=1)
    px = cal.px_per_mm()
    rms_px = float(np.sqrt(np.mean(err_mm ** 2)) * px)
    ok = rms_px <= args.max_px
    if args.png:
        plot_calibration(cal, frame, found, args.png, title=f"check of {args.calibration}")
    console.print(f"[{'green' if ok else 'red'}]{found.count} corners: {rms_px:.3f} px rms from where the "
                  f"calibration puts them (max {float(err_mm.max() * px):.3f} px, {1000 * float(np.sqrt(np.mean(err_mm ** 2))):.1f} um); "
                  f"{'the calibration holds' if ok else f'over {args.max_px:g} px: the camera or the board has moved, calibrate again'}"
                  f"[/{'green' if ok else 'red'}]")
    return {"calibration": args.calibration, "corners": found.count, "rms_px": rms_px, "max_px": float(err_mm.max() * px),
            "rms_mm": float(np.sqrt(np.mean(err_mm ** 2))), "holds": ok, "limit_px": args.max_px,
            "_exit": 0 if ok else 1}


def _cmd_show(args, console) -> dict:
    from diwbench.camera.calibration import load_calibration
    from diwbench.camera.figures import plot_frame

    cal = load_calibration(args.calibration)
    frame = _frame(args, "the frame to show")
    cal.check_frame(frame)
    target = None
    if args.task:
        import numpy as np

        import diwbench
        from diwbench.envs import route as route_lib

        env = diwbench.make(args.task)
        if not 0 <= args.slice < env.n_slices:
            raise _Bad(f"--slice must be in [0, {env.n_slices}), got {args.slice}")
        target = np.asarray(route_lib.take(env.routes, args.slice).target)
        if target.shape != (cal.bed_cells, cal.bed_cells):
            raise _Bad(f"--task {args.task}: its bed grid {target.shape} is not the calibration's ({cal.bed_cells} cells)")
    info = plot_frame(cal, frame, args.png, title=args.frame or args.camera or "", target=target)
    console.print(f"{args.png}" + (f": {info['covered_mm2']:.2f} mm^2 covered" if info else ""))
    return {"png": args.png, **info}
