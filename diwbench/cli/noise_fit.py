"""`diwbench noise-fit`: fit the flow-noise model (Burg AR) to measured bead widths.

    diwbench noise-fit --csv ../shared/data/measured_widths.csv --png out/noise_fit.png --json

Writes the fit to `--out` (default: flow_noise.json in the user cache, ~/.cache/diwbench); the
fit shipped with the package is the benchmark's frozen data and is never rewritten. Load a fit
with `diwbench.noise.load_flow_noise(PATH)`. docs/flow_noise.md describes the method.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from diwbench.cli.arguments import positive_float, positive_int
from diwbench.jsonio import add_json_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diwbench.noise import fit

    parser.add_argument("--csv", type=Path, default=None,
                        help=f"measured widths CSV, columns {','.join(fit.COLUMNS)} (default: "
                             f"$DIWBENCH_SHARED_DATA/{fit.CSV_NAME} or ../shared/data/{fit.CSV_NAME})")
    parser.add_argument("--order", type=positive_int, default=fit.DEFAULT_ORDER, help="AR order (default 3)")
    parser.add_argument("--out", type=Path, default=None,
                        help="coefficient JSON to write (default: flow_noise.json in the user cache, ~/.cache/diwbench)")
    parser.add_argument("--reference-px", type=positive_float, default=fit.REFERENCE_PX, help="intended width, px (default 12)")
    parser.add_argument("--white-ratio", type=positive_float, default=fit.WHITE_RATIO, help="white std / residual std")
    parser.add_argument("--sample-spacing-mm", type=positive_float, default=fit.SAMPLE_SPACING_MM, help="mm between samples")
    add_json_argument(parser, "a summary of the fit")
    parser.add_argument("--png", type=Path, default=None, help="write a figure of the measured and synthetic widths")


def run(args: argparse.Namespace) -> int:
    import json

    import numpy as np
    from rich.console import Console

    from diwbench.jsonio import emit_json
    from diwbench.noise import fit
    from diwbench.user_files import writable_output

    console = Console(stderr=True, soft_wrap=True)
    csv_path = args.csv if args.csv is not None else fit.default_csv_path()
    try:
        out_path = writable_output(args.out if args.out is not None else fit.default_out_path(), "flow-noise fit")
        if not csv_path.is_file():
            raise ValueError(f"--csv {csv_path}: no such file (pass --csv or set DIWBENCH_SHARED_DATA)")
        with console.status("fitting the flow-noise model"):
            out = fit.fit_csv(csv_path, order=args.order, reference_px=args.reference_px,
                              white_ratio=args.white_ratio, sample_spacing_mm=args.sample_spacing_mm)
    except ValueError as exc:
        console.print(f"[red]diwbench noise-fit: {exc}[/red]")
        return 2
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    check = fit.synthetic_check(out_path)
    if args.png is not None:
        fit.plot(out_path, fit.read_widths(csv_path), args.png, check)
    meas = out["measured"]
    summary = {
        "out": str(out_path), "source": out["source"], "order": out["method"]["order"], "ar": out["ar"],
        "residual_std": out["residual_std"], "white_std": out["white_std"], "gain": out["gain"],
        "measured_relative_std": meas["relative_std"], "measured_std_px": meas["std_px"],
        "measured_std_um": meas["std_um"], "measured_band_fractions": meas["band_fractions"],
        "synthetic_relative_std": check["relative_std"], "synthetic_band_fractions": check["band_fractions"],
        "png": None if args.png is None else str(args.png),
    }
    console.print(f"wrote {out_path}: AR({out['method']['order']}) {np.round(out['ar'], 4).tolist()}, "
                  f"measured relative std {meas['relative_std']:.4f} ({meas['std_um']:.0f} um), "
                  f"synthetic {check['relative_std']:.4f}")
    emit_json(args.json, summary)
    return 0
