"""`diwbench calibrate --task ID`: the path-planner baseline's constant speed for a task.

Prints straight lines at a few speeds with the task's simulator and flow, measures the settled
bead widths, and solves for the speed at which the bead is as wide as the planner assumed
(diwbench/control/calibration.py). The result is stored by task id in `--out` (default:
calibration.json in the user cache, ~/.cache/diwbench/); the calibrations shipped with the
package are the benchmark's frozen data and are never rewritten. The tools use a stored file
where $DIWBENCH_CALIBRATION names it. `--flow` instead reports the flow that gives the planned
width at the planned speed (for authors of task specs; nothing is stored).
"""

from __future__ import annotations

import argparse

from diwbench.jsonio import add_json_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", required=True, nargs="+", help="task id(s)")
    parser.add_argument("--out", default=None,
                        help="calibration file to add the records to (default: calibration.json in the user cache, "
                             "~/.cache/diwbench); the tools read it where $DIWBENCH_CALIBRATION names it")
    parser.add_argument("--speeds", type=float, nargs="+", default=None, help="line speeds (mm/s, default 0.6 1.0 1.6)")
    parser.add_argument("--flow", action="store_true", help="solve for the task flow at the planned speed instead")
    add_json_argument(parser, "the results")
    parser.add_argument("--png", metavar="OUT", help="plot the measured widths and the fitted law (one panel per task)")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    import diwbench
    from diwbench.control import calibration
    from diwbench.jsonio import emit_json
    from diwbench.user_files import writable_output

    console = Console(stderr=True, soft_wrap=True)
    try:
        if args.out is not None and not args.flow:
            writable_output(args.out, "baseline calibration")  # before minutes of printing
    except ValueError as err:
        console.print(f"[red]diwbench calibrate: {err}[/red]")
        return 2
    results = []
    for tid in args.task:
        try:
            env = diwbench.make(tid)
            with console.status(f"[bold]{tid}[/bold]: printing calibration lines"):
                if args.flow:
                    rec = calibration.flow_for_planned_speed(env)
                else:
                    rec = calibration.calibrate(env, speeds=tuple(args.speeds or calibration.DEFAULT_SPEEDS))
        except ValueError as err:
            console.print(f"[red]diwbench calibrate: {tid}: {err}[/red]")
            return 2
        if args.flow:
            console.print(f"{tid}: flow {rec['flow_mm3_s']:.5f} mm^3/s gives {env.bead_width_mm} mm at "
                          f"{rec['planned_speed_mm_s']} mm/s (widths {rec['widths_mm']} at flows {rec['flows_mm3_s']})")
        else:
            path = calibration.save(rec, args.out)
            console.print(f"{tid}: baseline speed {rec['speed_mm_s']:.3f} mm/s (widths {[round(w, 3) for w in rec['widths_mm']]} mm "
                          f"at {rec['speeds_mm_s']} mm/s); stored in {path} (used where "
                          f"${calibration.ENV_VAR}={path})")
            rec = dict(rec, stored_in=str(path))
        results.append(dict(rec, task_id=tid))
    if args.png:
        _plot(results, args.png, flow=args.flow)
        console.print(f"wrote {args.png}")
    emit_json(args.json, results)
    return 0


def _plot(results, path: str, flow: bool) -> None:
    """Measured widths against speed (or flow) with the fitted power law and the solution."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.6), squeeze=False)
    for ax, rec in zip(axes[0], results):
        x = np.asarray(rec["flows_mm3_s"] if flow else rec["speeds_mm_s"])
        w = np.asarray(rec["widths_mm"])
        ax.plot(x, w, "o", label="measured")
        grid = np.linspace(x.min() * 0.8, x.max() * 1.2, 100)
        b, a = np.polyfit(np.log(x), np.log(w), 1)
        ax.plot(grid, np.exp(a) * grid ** b, "-", lw=1, label=f"w = {np.exp(a):.3f} x^{b:.2f}")
        target = rec.get("planned_width_mm", 0.6)
        solved = rec["flow_mm3_s"] if flow else rec["fitted_speed_mm_s"]
        ax.axhline(target, color="k", ls=":", lw=0.8)
        ax.axvline(solved, color="tab:red", ls="--", lw=0.8, label=f"solution {solved:.3f}")
        ax.set_xlabel("flow (mm^3/s)" if flow else "speed (mm/s)")
        ax.set_ylabel("settled bead width (mm)")
        ax.set_title(rec["task_id"])
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
