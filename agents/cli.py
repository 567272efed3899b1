"""The ``jamgym`` command line."""

from __future__ import annotations

import argparse
import json
import sys


def _demo(args: argparse.Namespace) -> int:
    from jamgym.demo import granular_demo

    summary = granular_demo(out_dir=args.out)
    print(json.dumps(summary, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``jamgym`` command."""
    parser = argparse.ArgumentParser(prog="jamgym", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="run the main job on the built-in default scenario")
    p.add_argument("--out", default="out/demo", help="output folder for PNG files")
    p.set_defaults(func=_demo)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
