"""``jamgym calibrate``: fit the reduced-order segment to the DEM.

Runs the DEM protocols of the calibration (:func:`jamgym.calibrate.dem_plan`: small-load
stiffness against vacuum, finite tip loads, shape locking, jam shortening, free vibration,
payload sag) through the sweep machinery (cached in ``OUT/cache``, resumable; local or
Ray workers; the committed sweeps' rows are imported, not recomputed), the same protocols
on :class:`jamgym.ReducedSegment`, and a staged least-squares fit of the sleeve law.
Writes ``reduced_2d.json`` (versioned: commit, DEM config, every data point with its
error in %, the fitted fields) and one PNG per protocol (DEM and model overlaid).
``--dem cached`` fits to what the cache holds (no DEM runs); ``--dem shipped`` refits to
the DEM points stored in the shipped calibration, without running the DEM.

Example::

    jamgym calibrate --dim 2 --workers 1 --out out/calibrate
    cp out/calibrate/reduced_2d.json jamgym/data/    # ship it
    jamgym calibrate --dim 3 --workers 2 --out out/calibrate3d   # the 3D default
"""

from __future__ import annotations

import argparse

from agents._cliutil import INPUT_ERRORS, UsageError, prepare_out, usage_error

__all__ = ["add_parser", "calibrate_main", "OUTPUTS"]

#: the files ``jamgym calibrate`` writes in ``--out`` (besides ``cache/`` and ``dem/``)
OUTPUTS = ("reduced_2d.json", "cal_stiffness.png", "cal_deflection.png", "cal_locking.png",
           "cal_shortening_sag.png", "cal_vibration.png")


def outputs(dim: int) -> tuple[str, ...]:
    """The files of a ``--dim`` run."""
    return (f"reduced_{dim}d.json",) + OUTPUTS[1:]


def _prepare(args: argparse.Namespace) -> dict:
    from agents.studies import _check_workers
    from jamgym._checks import check_int

    check_int("--seed", args.seed, 0, None)
    _check_workers(args)
    points = records = None
    if args.dem == "shipped":
        from jamgym.calibrate import load_calibration, shipped_points

        try:
            points = shipped_points(args.dim)
            records = load_calibration(args.dim).get("records")
        except (OSError, ValueError) as err:
            raise UsageError(f"--dem shipped: {err}") from None
    prepare_out(args.out, outputs(args.dim), overwrite=args.overwrite)
    return {"points": points, "records": records}


def calibrate_main(args: argparse.Namespace) -> int:
    """Run ``jamgym calibrate``."""
    try:
        plan = _prepare(args)
    except INPUT_ERRORS as err:
        return usage_error("calibrate", err)
    from jamgym.calibrate import calibrate

    doc = calibrate(args.out, args.dim, seed=args.seed, points=plan["points"],
                    backend=args.backend, workers=args.workers, address=args.address,
                    reference=not args.no_reference, progress=not args.quiet,
                    records=plan["records"], cached_only=args.dem == "cached")
    print(f"{'point':<36} {'role':>8} {'DEM':>12} {'model':>12} {'error %':>9}")
    for p in doc["points"]:
        print(f"{p['name']:<36} {p['role']:>8} {p['dem']:>12.5g} {p['model']:>12.5g} "
              f"{p['error_pct']:>+9.2f}")
    print("fitted: " + ", ".join(f"{k}={v:.5g}" for k, v in doc["fitted"].items()))
    for role, s in doc["summary"].items():
        if s["n"]:
            print(f"{role}: {s['n']} points, max |error| {s['max_abs_error_pct']:.1f} %, "
                  f"median {s['median_abs_error_pct']:.1f} %")
    return 0


def add_parser(sub) -> None:
    from agents.studies import _common

    p = sub.add_parser("calibrate", help="fit the reduced-order segment to DEM protocols "
                       "(cached, resumable)", description=__doc__.split("\n\n")[0])
    p.add_argument("--dim", type=int, choices=(2, 3), default=2,
                   help="2: the planar default; 3: the 3D default (SegmentConfig(dim=3))")
    p.add_argument("--out", default="out/calibrate", help="output folder")
    p.add_argument("--seed", type=int, default=0,
                   help="packing seed of the DEM runs beyond the committed multi-seed data")
    p.add_argument("--dem", choices=("run", "cached", "shipped"), default="run",
                   help="run: the DEM plan through the cache; cached: only what the cache "
                        "holds (no DEM runs); shipped: refit to the DEM points stored in "
                        "the shipped calibration (no DEM run)")
    p.add_argument("--no-reference", action="store_true",
                   help="do not import the committed sweeps' rows (recompute them)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the results of an earlier run in --out (default: refuse; "
                        "an interrupted run resumes from the cache without it)")
    _common(p)
    p.set_defaults(func=calibrate_main)
