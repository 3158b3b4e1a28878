"""`diwbench mismatch`: where recorded prints and the simulator differ, which physics the
simulator leaves out (an effect of the library, two, or none of them: "unexplained"), fitted
with intervals and checked on held-out steps (`diwbench.mismatch`, docs/mismatch.md).

    diwbench mismatch logs/print.mcap --report out/mismatch --json out/mismatch.json
    diwbench mismatch day/*.mcap --write-task out/fitted.toml       # prints of one day, fitted together
"""

from __future__ import annotations

import argparse

from diwbench.jsonio import add_json_argument, emit_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diwbench.mismatch import choose
    from diwbench.mismatch.explain import CHANCE, PAIRS, PRUNE
    from diwbench.mismatch.fit import ITERATIONS, WINDOW
    from diwbench.mismatch.library import LIBRARY

    parser.add_argument("files", nargs="+", metavar="LOG", help="print logs (.mcap) with views: prints of one task")
    parser.add_argument("--effects", default=None, metavar="A,B,...",
                        help=f"the library's effects to try (default: all of {','.join(LIBRARY)})")
    parser.add_argument("--pairs", type=int, default=PAIRS,
                        help=f"where no single effect reaches its floor, pair the best one with this many others "
                             f"(default {PAIRS}; 0: no pairs)")
    parser.add_argument("--prune", type=float, default=PRUNE,
                        help=f"fit further only the physics effects whose first step explains at least this share of "
                             f"the best one's (default {PRUNE}; higher: faster)")
    parser.add_argument("--iterations", type=int, default=ITERATIONS,
                        help=f"Gauss-Newton rounds of each physics fit after its first step (default {ITERATIONS})")
    parser.add_argument("--window", type=int, default=WINDOW,
                        help=f"steps per held-out window (default {WINDOW})")
    parser.add_argument("--chance", type=int, default=CHANCE,
                        help=f"replays with the particles' chance redrawn, per recording (default {CHANCE}, at least 2)")
    parser.add_argument("--floor-factor", type=float, default=None,
                        help=f"a model reaches the floor within this factor of the chance floor (default: "
                             f"{choose.FLOOR_FACTOR['simulation']:g} for simulated logs, {choose.FLOOR_FACTOR['printer']:g} "
                             "for a printer's, the blind printer model's; measure your printer's on a nominal print, "
                             "docs/mismatch.md)")
    parser.add_argument("--reference", action="append", default=None, metavar="REF.mcap",
                        help="a print of the same printer, ink and task believed nominal (repeatable): the simulator "
                             "is calibrated to these first, the floor factor measured on them, and the fitted values "
                             "are the print's change from them (docs/mismatch.md)")
    parser.add_argument("--batch", type=int, default=None, help="replays per compiled call (default: 8 on a CPU, 32 else)")
    parser.add_argument("--report", metavar="DIR", help="write report.md and its figures into DIR")
    parser.add_argument("--png", metavar="OUT", help="write the located mismatch's figure here")
    parser.add_argument("--write-task", metavar="OUT.toml",
                        help="write the recordings' task with the fitted physics as a task spec (its effects table)")
    add_json_argument(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress display")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from diwbench.mismatch import explain_mismatch, summary
    from diwbench.mismatch.report import verdict_text, write_report, write_task
    from diwbench.recording import read_print_log

    console = Console(stderr=True)
    try:
        effects = None if args.effects is None else [e.strip() for e in args.effects.split(",") if e.strip()]
        if args.floor_factor is not None and not args.floor_factor > 0:
            raise ValueError(f"--floor-factor must be a positive number, got {args.floor_factor}")
        logs = [read_print_log(f) for f in args.files]
        refs = [read_print_log(f) for f in args.reference or []]
        with console.status("compiling the replay", spinner="dots") as status:
            def progress(stage, replays):
                if not args.no_progress:
                    status.update(f"{stage}: {replays} replays")

            reference = None
            if refs:
                from diwbench.mismatch.reference import calibrate

                reference = calibrate(refs, batch=args.batch, on_progress=lambda st, k: progress(f"reference: {st}", k))
                console.print(f"reference ({len(refs)} prints): base {reference['model'] or 'none'} "
                              f"{reference['effects']}, floor factor {reference['floor_factor']:.3g}")

            out = explain_mismatch(logs, effects=effects, pairs=args.pairs, iterations=args.iterations,
                                   window=args.window, chance=args.chance, floor_factor=args.floor_factor,
                                   prune=args.prune, reference=reference,
                                   batch=args.batch, on_progress=progress)
    except ValueError as err:  # PrintLogError, or a bad option
        console.print(f"[red]diwbench mismatch: {err}[/red]")
        return 2
    s = summary(out)
    if args.report:
        s["report"] = write_report(out, args.report, title=", ".join(args.files))
    if args.png:
        from diwbench.mismatch.plots import plot_located

        plot_located(out, args.png, title=", ".join(args.files))
        s["png"] = args.png
    if args.write_task:
        s["task_file"] = args.write_task
        s["task_spec"] = write_task(out, args.write_task)
    if emit_json(args.json, s):
        return 0
    nom = s["nominal"]
    for rec in s["located"]["recordings"]:
        console.print(f"{rec['path']}: the recording holds {rec['recording_holds']}; {rec['steps_over_tolerance']} of "
                      f"{rec['steps']} steps over the replay tolerance, worst printing step {rec['worst_step']}")
    if s["candidates"]:
        table = Table(title=f"held-out residual: nominal {nom['residual']:.3g}, floor threshold {nom['floor_threshold']:.3g}")
        for col in ("model", "fitted (95%)", "held-out", "improvement", "beats chance", "reaches floor"):
            table.add_column(col)
        for c in s["candidates"]:
            params = ", ".join(f"{k} {v:.3g} ± {c['ci'][k]:.2g}" for k, v in c["params"].items())
            table.add_row(c["label"], params, f"{c['heldout']:.3g}", f"{100 * c['improvement']:.0f}%",
                          "yes" if c["beats_chance"] else "no", "yes" if c["reaches_floor"] else "no")
        console.print(table)
    console.print(f"[bold]{verdict_text(out)}[/bold]")
    if s["verdict"] == "named":
        for name in s["named"]:
            from diwbench.mismatch.library import LIBRARY

            console.print(f"  {name}: {LIBRARY[name].physics}")
    console.print(f"{s['replays']} replays, {s['wall_s']:.0f} s" + (f"; report: {s['report']}" if args.report else ""))
    return 0
