"""`diwbench suites`: the benchmark's frozen held-out suites, their content hashes, and whether
the slices build to those hashes here.

    diwbench suites                                  # list them
    diwbench suites --check thingi10k [--data DIR]   # build every slice, compare with the manifest
    diwbench suites freeze abc --out abc.toml        # write a manifest from a shipped recipe
    diwbench suites freeze my-abc --from-folder abc_chunk_0000/ --out my-abc.toml   # a folder of meshes
"""

from __future__ import annotations

import argparse

from diwbench.jsonio import add_json_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", nargs="?", choices=["list", "freeze"], default="list",
                        help="list the suites (default), or freeze one into a manifest")
    parser.add_argument("name", nargs="?", help="freeze: the suite's name (a shipped recipe, or any name with --from-folder)")
    parser.add_argument("--check", metavar="SUITE", action="append", default=[],
                        help="build a suite's slices and compare their digests with its manifest (repeatable)")
    parser.add_argument("--data", metavar="DIR", help="where the suite's meshes are (default: $DIWBENCH_SHARED_DATA or "
                                                      "../shared/data for the paper's meshes)")
    parser.add_argument("--from-folder", metavar="DIR", help="freeze: a folder of mesh files (e.g. an ABC chunk)")
    parser.add_argument("--table", metavar="CSV", help="freeze --from-folder: a slice table (mesh, cut_height, slice_scale)")
    parser.add_argument("--height", type=float, default=0.5, help="freeze --from-folder without a table: cut height (default 0.5)")
    parser.add_argument("--scale", type=float, default=0.6, help="freeze --from-folder without a table: slice scale (default 0.6)")
    parser.add_argument("--out", metavar="FILE.toml", help="freeze: the manifest to write (required)")
    add_json_argument(parser, "the suites")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from diwbench.benchmark import suites as S
    from diwbench.jsonio import emit_json

    console = Console(stderr=True)
    try:
        if args.action == "freeze":
            return _freeze(args, console)
        listed = [S.load_suite(n) for n in S.suite_names()]
        out = {"suites": [s.summary() for s in listed], "checks": []}
        for name in args.check:
            suite = S.load_suite(name)
            with console.status(f"building the {len(suite.slices)} slices of {suite.name}"):
                _, check = S.build_suite(suite, data_dir=args.data)
            check = {k: v for k, v in check.items() if k != "digests"}
            out["checks"].append(check)
            verdict = "[green]matches its manifest[/green]" if check["matches_manifest"] else \
                f"[red]differs from its manifest: {len(check['mismatched'])} slice digest(s), content hash " \
                f"{check['content_hash']} (frozen {suite.content_hash})[/red]"
            console.print(f"{suite.id}: {check['n_slices']} slices built; {verdict}")
    except (S.SuiteError, ValueError) as err:
        console.print(f"[red]diwbench suites: {err}[/red]")
        return 2
    if not emit_json(args.json, out):
        table = Table(title="diwbench suites (diwbench evaluate --suite NAME)")
        for col in ("name", "id", "source", "slices", "unbuilt", "description"):
            table.add_column(col, no_wrap=col != "description")
        for s in listed:
            table.add_row(s.name, s.id, s.source, str(len(s.slices)), str(len(s.unbuilt)), s.description)
        Console(width=200).print(table) if not Console().is_terminal else Console().print(table)
    return 0


def _freeze(args, console) -> int:
    from pathlib import Path

    from diwbench.benchmark import suites as S
    from diwbench.geometry.config import SliceConfig

    if not args.name or not args.out:
        raise ValueError("freeze needs the suite's name and --out FILE.toml")
    if args.from_folder:
        source, description = "mesh-folder", f"meshes of {Path(args.from_folder).name}"
        specs = S.folder_specs(args.from_folder, args.table, args.height, args.scale)
    else:
        source, description, specs = S.recipe_specs(args.name, args.data)
    with console.status(f"slicing {len(specs)} slices for {args.name}"):
        suite = S.freeze_suite(args.name, source, specs, SliceConfig(), args.out, description)
    console.print(f"wrote {args.out}: {suite.id}, {len(suite.slices)} slices, {len(suite.unbuilt)} that do not build")
    return 0
