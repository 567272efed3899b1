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


def _figures(args: argparse.Namespace) -> int:
    from jamgym.figures import format_table, proposal_figures

    rows = proposal_figures(out_dir=args.out, dim=args.dim, duration=args.duration,
                            seed=args.seed)
    print(format_table(rows))
    print(f"figures written to {args.out}/")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``jamgym`` command."""
    parser = argparse.ArgumentParser(prog="jamgym", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("figures", help="the proposal's Fig. 1-3, proposal and default segment")
    p.add_argument("--out", default="out/figures", help="output folder for PNG files")
    p.add_argument("--duration", type=float, default=0.4,
                   help="loaded run length, s (3D: times sqrt(mass_scaling))")
    p.add_argument("--seed", type=int, default=0, help="bead packing seed")
    p.add_argument("--dim", type=int, choices=(2, 3), default=2,
                   help="2: the proposal's and the default planar segment; 3: the default "
                        "3D segment (times x sqrt(mass_scaling))")
    p.set_defaults(func=_figures)
    p = sub.add_parser("granular-demo", help="a short granular settling demo (World only)")
    p.add_argument("--out", default="out/demo", help="output folder for PNG files")
    p.set_defaults(func=_demo)
    # the agents' subcommands register themselves (heavy imports stay inside their handlers)
    from agents import evaluate, studies, train

    evaluate.add_parser(sub)
    train.add_parser(sub)
    studies.add_parser(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
