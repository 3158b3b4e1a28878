"""Entry point of `python -m diwbench.bench NAME ...` (and `diwbench bench NAME ...`): the result
is printed as JSON on stdout, and `--json FILE` also writes it to FILE."""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from diwbench.bench import BENCHMARKS
from diwbench.jsonio import json_safe, write_json


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in BENCHMARKS:
        names = ",".join(BENCHMARKS)
        print(f"usage: diwbench bench {{{names}}} [--json [FILE]] [options]", file=sys.stderr)
        for name, (_, text) in BENCHMARKS.items():
            print(f"  {name:8s} {text}", file=sys.stderr)
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    name = argv[0]
    module = importlib.import_module(BENCHMARKS[name][0])
    parser = argparse.ArgumentParser(prog=f"diwbench bench {name}", description=BENCHMARKS[name][1])
    parser.add_argument("--json", nargs="?", const="-", metavar="FILE",
                        help="also write the result as JSON to FILE (no FILE: stdout only, as without --json)")
    module.add_arguments(parser)
    args = parser.parse_args(argv[1:])
    try:
        result = module.run(args)
    except ValueError as err:
        print(f"{parser.prog}: error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(json_safe(result), indent=2))
    if args.json and args.json != "-":
        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
