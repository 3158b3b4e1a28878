"""Entry point of `python -m diwbench.bench NAME ...`."""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from diwbench.bench import BENCHMARKS
from diwbench.bench.common import write_json


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in BENCHMARKS:
        names = ", ".join(BENCHMARKS)
        print(f"usage: python -m diwbench.bench {{{names}}} [options]", file=sys.stderr)
        for name, (_, text) in BENCHMARKS.items():
            print(f"  {name:8s} {text}", file=sys.stderr)
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    name = argv[0]
    module = importlib.import_module(BENCHMARKS[name][0])
    parser = argparse.ArgumentParser(prog=f"python -m diwbench.bench {name}", description=BENCHMARKS[name][1])
    parser.add_argument("--json", metavar="OUT", help="also write the results to this JSON file")
    module.add_arguments(parser)
    args = parser.parse_args(argv[1:])
    result = module.run(args)
    print(json.dumps(result, indent=2))
    if args.json:
        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
