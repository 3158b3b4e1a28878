"""`diwbench noise-amplitude`: the flow-noise amplitude at which a task's simulated bead width
varies as much as the measured widths (docs/flow_noise.md; `diwbench.noise.amplitude`).

    diwbench noise-amplitude --task Outline-Noisy-v0 --amplitudes 1,1.25,1.5,1.75,2 --prints 32 --png out/amp.png

Prints straight lines at the path planner's speed with the task's simulator and the noise model
at each amplitude, measures the settled widths, and solves std(amplitude) = the measured std
(175 um, or that of --csv), with a bootstrap interval over the prints. The noisy tasks' -v1
versions carry the amplitude this gives (tasks/*.toml).
"""

from __future__ import annotations

import argparse

from diwbench.cli.arguments import floats
from diwbench.jsonio import add_json_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="Outline-Noisy-v0", help="task whose simulator, ink and flow print the lines")
    parser.add_argument("--amplitudes", type=floats, default=(1.0, 1.25, 1.5, 1.75, 2.0), metavar="A,A,...",
                        help="amplitudes to print (default 1,1.25,1.5,1.75,2)")
    parser.add_argument("--prints", type=int, default=32, help="noise draws per amplitude (default 32)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--csv", default=None, help="measured widths CSV (default: the shared data; else 175 um)")
    parser.add_argument("--png", metavar="OUT", help="plot the width std against the amplitude")
    add_json_argument(parser)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rich.console import Console

    import diwbench
    from diwbench.jsonio import emit_json
    from diwbench.noise import amplitude as A

    console = Console(stderr=True)
    try:
        env = diwbench.make(args.task)
        target = A.measured_width_std_um(None if args.csv is None else Path(args.csv))
        with console.status("printing the calibration lines (compiling the simulator first)") as status:
            result = A.width_std_by_amplitude(env, args.amplitudes, args.prints, args.seed,
                                              on_progress=lambda text: status.update(text))
        fitted = A.fit_amplitude(result["amplitudes"], result["width_std_um"], target)
    except ValueError as err:
        console.print(f"[red]diwbench noise-amplitude: {err}[/red]")
        return 2
    lo, hi = A.amplitude_interval(result, target)
    for a, s, w in zip(result["amplitudes"], result["width_std_um"], result["mean_width_mm"]):
        console.print(f"amplitude {a:g}: width std {s:.1f} um (mean width {w:.3f} mm)")
    console.print(f"{args.task}: the measured width std {target:.1f} um is reached at amplitude {fitted:.3f} "
                  f"(95% interval {lo:.3f} to {hi:.3f}, {args.prints} prints each)")
    summary = {k: v for k, v in result.items() if k != "widths_mm"}
    summary.update(target_width_std_um=target, amplitude=fitted, amplitude_ci95=[lo, hi])
    if args.png:
        _plot(summary, args.png)
        summary["png"] = args.png
    emit_json(args.json, summary)
    return 0


def _plot(summary, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.6, 3.4), dpi=120)
    ax.plot(summary["amplitudes"], summary["width_std_um"], "o-", label="simulated width std")
    ax.axhline(summary["target_width_std_um"], color="k", ls=":", label=f"measured {summary['target_width_std_um']:.0f} um")
    ax.axvline(summary["amplitude"], color="tab:red", ls="--", label=f"amplitude {summary['amplitude']:.2f}")
    ax.set_xlabel("flow-noise amplitude")
    ax.set_ylabel("bead width std (um)")
    ax.set_title(summary["task"], fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
