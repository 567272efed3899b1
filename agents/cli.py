"""The ``jamgym`` command line."""

from __future__ import annotations

import argparse
import json
import sys


def _demo(args: argparse.Namespace) -> int:
    from agents._cliutil import INPUT_ERRORS, prepare_out, usage_error

    try:
        prepare_out(args.out, ["granular_demo.png"], overwrite=args.overwrite)
    except INPUT_ERRORS as err:
        return usage_error("granular-demo", err)
    from jamgym.demo import granular_demo

    summary = granular_demo(out_dir=args.out)
    print(json.dumps(summary, indent=2))
    return 0


#: the figures ``jamgym figures`` writes per case
FIGURES = ("fig1_configurations", "fig2_centrelines", "fig3_tip")


def _figures(args: argparse.Namespace) -> int:
    from agents._cliutil import INPUT_ERRORS, prepare_out, usage_error
    from jamgym._checks import check_int, check_real

    cases = ("proposal", "default") if args.dim == 2 else ("default3d",)
    try:
        check_real("--duration", args.duration, 0.0, None, lo_open=True)
        check_int("--seed", args.seed, 0, None)
        prepare_out(args.out, [f"{c}_{f}.png" for c in cases for f in FIGURES],
                    overwrite=args.overwrite)
    except INPUT_ERRORS as err:
        return usage_error("figures", err)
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
    p.add_argument("--overwrite", action="store_true",
                   help="replace the figures of an earlier run in --out (default: refuse)")
    p.set_defaults(func=_figures)
    p = sub.add_parser("granular-demo", help="a short granular settling demo (World only)")
    p.add_argument("--out", default="out/demo", help="output folder for PNG files")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the figure of an earlier run in --out (default: refuse)")
    p.set_defaults(func=_demo)
    # the agents' subcommands register themselves (heavy imports stay inside their handlers)
    from agents import calibrate, characterise, evaluate, studies, train

    evaluate.add_parser(sub)
    train.add_parser(sub)
    studies.add_parser(sub)
    characterise.add_parser(sub)
    calibrate.add_parser(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
