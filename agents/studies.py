"""``jamgym sweep`` and ``jamgym optimize``: design studies from the command line.

Examples::

    jamgym sweep --param vacuum=0:1:5 --seeds 3 --out out/sweeps/vacuum
    jamgym sweep --param bead_radius=1.5e-3:2.75e-3:6 --param vacuum=0,1 --seeds 2
    jamgym sweep --points points.csv --backend ray --address auto
    jamgym optimize --trials 40 --out out/optimize
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections import defaultdict
from pathlib import Path

from agents._cliutil import INPUT_ERRORS, UsageError, prepare_out, usage_error

__all__ = ["add_parser", "sweep_main", "optimize_main", "format_summary"]


def _base(name: str):
    from jamgym import SegmentConfig

    return SegmentConfig.proposal() if name == "proposal" else SegmentConfig()


def _measure_kw(args: argparse.Namespace) -> dict:
    kw = {}
    if args.measure == "stiffness" and args.load is not None:
        kw["load"] = args.load
    if args.measure == "deflection":
        if args.tip_force is not None:
            kw["tip_force"] = args.tip_force
        if args.payload is not None:
            kw["payload"] = args.payload
    return kw


def format_summary(rows: list[dict], params: list[str], quantity: str) -> str:
    """Mean +- sd over seeds of ``quantity`` per point, with failures."""
    groups: dict = defaultdict(list)
    fails: dict = defaultdict(list)
    for r in rows:
        key = tuple(r.get(p) for p in params)
        if r["status"] == "ok":
            groups[key].append(r)
        else:
            fails[key].append(r)
    head = [*params, f"{quantity} mean", "sd", "seeds", "converged"]
    lines = ["  ".join(f"{h:>14}" for h in head)]
    def order(key):  # numbers in numeric order, anything else after them by text
        return tuple((0, v, "") if isinstance(v, (int, float)) else (1, 0, str(v)) for v in key)

    for key in sorted(set(groups) | set(fails), key=order):
        ok = groups.get(key, [])
        vals = [r[quantity] for r in ok]
        mean = sum(vals) / len(vals) if vals else math.nan
        sd = (math.sqrt(sum((v - mean) ** 2 for v in vals) / (len(vals) - 1))
              if len(vals) > 1 else 0.0)
        conv = sum(bool(r.get("converged")) for r in ok)
        cells = [f"{v:>14.6g}" if isinstance(v, float) else f"{v!s:>14}" for v in key]
        cells += [f"{mean:>14.5g}", f"{sd:>14.3g}", f"{len(ok):>14d}", f"{conv:>13d}/"
                  f"{len(ok)}"]
        lines.append("  ".join(cells))
        for r in fails.get(key, []):
            lines.append(f"    seed {r['seed']}: FAILED {r['error']}")
    return "\n".join(lines)


def _check_workers(args: argparse.Namespace) -> None:
    """The backend options shared by ``sweep`` and ``optimize``."""
    import importlib.util

    from jamgym._checks import check_int

    if args.workers is not None:
        check_int("--workers", args.workers, 1, None)
    if args.backend == "ray" and importlib.util.find_spec("ray") is None:
        raise UsageError("--backend ray needs Ray: pip install 'jamgym[sweep]' (or pip "
                         "install ray)")


def _check_measure(name: str) -> None:
    """``--measure``: a built-in measurement or an importable ``module:function``."""
    import importlib

    from jamgym.sweep import MEASURES

    if name in MEASURES:
        return
    mod, sep, fn = name.partition(":")
    if not sep or not mod or not fn:
        raise UsageError(f"--measure {name!r} must be one of {', '.join(MEASURES)} or "
                         "module:function")
    try:
        func = getattr(importlib.import_module(mod), fn, None)
    except ImportError as err:
        raise UsageError(f"--measure {name!r}: module {mod!r} cannot be imported: "
                         f"{err}") from None
    if not callable(func):
        raise UsageError(f"--measure {name!r}: {mod!r} has no function {fn!r}")


def _prepare_sweep(args: argparse.Namespace) -> dict:
    """Check every input and output of ``jamgym sweep`` before any task runs."""
    from jamgym._checks import check_int, check_real
    from jamgym.sweep import grid, make_tasks, parse_param, read_points

    if not args.param and not args.points:
        raise UsageError("give --param name=lo:hi:n (repeatable) or --points FILE")
    params = [parse_param(p) for p in args.param]
    points = grid(params) if params else [{}]
    if args.points:
        if not Path(args.points).is_file():
            raise UsageError(f"--points {args.points!r} is not a file")
        listed = read_points(args.points)
        points = [{**q, **p} for q in listed for p in points] if params else listed
    check_int("--seeds", args.seeds, 1, None)
    check_int("--first-seed", args.first_seed, 0, None)
    for flag, value in (("--load", args.load), ("--tip-force", args.tip_force)):
        if value is not None:
            check_real(flag, value)
    if args.payload is not None:
        check_real("--payload", args.payload, 0.0, None)
    _check_measure(args.measure)
    _check_workers(args)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    base = _base(args.base)
    tasks = make_tasks(points, seeds, measure=args.measure, measure_kw=_measure_kw(args),
                       base=base)
    # rerunning a sweep (to resume it, or with more points or seeds) rewrites its tables
    # with every earlier row in them; a sweep that would drop earlier rows is refused
    out = Path(args.out)
    old = out / "results.csv"
    keep = True
    if old.is_file():
        try:
            with old.open(newline="") as fh:
                keys = {r.get("key") for r in csv.DictReader(fh)}
        except (OSError, UnicodeDecodeError, csv.Error):
            keys = {None}
        keep = keys <= {t.key for t in tasks}
    elif (out / "results.parquet").exists():
        keep = False
    prepare_out(out, ["results.csv", "results.parquet", "sweep.json"],
                overwrite=keep or args.overwrite)
    if args.cache is not None:
        prepare_out(args.cache, flag="--cache")
    return {"points": points, "seeds": seeds, "base": base}


def sweep_main(args: argparse.Namespace) -> int:
    """Run ``jamgym sweep``."""
    from jamgym.sweep import run_sweep

    try:
        plan = _prepare_sweep(args)
    except INPUT_ERRORS as err:
        return usage_error("sweep", err)
    res = run_sweep(plan["points"], plan["seeds"], measure=args.measure,
                    measure_kw=_measure_kw(args), base=plan["base"], out=args.out,
                    backend=args.backend, workers=args.workers, address=args.address,
                    retry_failed=args.retry_failed, progress=not args.quiet,
                    plot=not args.no_plot, meta={"argv": sys.argv}, cache=args.cache)
    quantity = "stiffness" if args.measure == "stiffness" else (
        "deflection" if args.measure == "deflection" else None)
    if quantity:
        print(format_summary(res.rows, res.params, quantity))
    print(f"{len(res.rows)} tasks: {res.computed} computed, {res.cached} from the cache, "
          f"{res.failed} failed; {res.wall_time:.1f} s wall; results in {args.out}/")
    return 0 if res.failed == 0 else 1


def _space(items: list[str] | None):
    from jamgym.optimize import Dimension
    from jamgym.sweep import DESIGN_FIELDS

    if not items:
        return None
    space = {}
    for it in items:
        name, _, spec = it.partition("=")
        name = name.strip()
        parts = spec.split(":")
        if not name or len(parts) not in (2, 3) or (len(parts) == 3 and parts[2] != "log"):
            raise UsageError(f"--space {it!r} must look like name=low:high or "
                             "name=low:high:log")
        if name not in DESIGN_FIELDS:
            raise UsageError(f"--space {it!r}: {name!r} is not a scalar SegmentConfig field "
                             f"(valid: {', '.join(DESIGN_FIELDS)})")
        try:
            space[name] = Dimension(float(parts[0]), float(parts[1]), log=len(parts) == 3)
        except ValueError as err:
            raise UsageError(f"--space {it!r}: {err}") from None
    return space


#: what ``jamgym optimize`` writes in its ``--out`` (besides its cache)
OPTIMIZE_FILES = ("trials.csv", "trials.parquet", "pareto.csv", "pareto.parquet",
                  "references.csv", "references.parquet", "optimize.json", "pareto.png")


def _prepare_optimize(args: argparse.Namespace) -> dict:
    """Check every input and output of ``jamgym optimize`` before any design is measured."""
    import importlib.util

    from jamgym._checks import check_int, check_real

    check_int("--trials", args.trials, 1, None)
    check_int("--seeds", args.seeds, 1, None)
    if args.batch is not None:
        check_int("--batch", args.batch, 1, None)
    if args.mass_budget is not None:
        check_real("--mass-budget", args.mass_budget, 0.0, None, lo_open=True)
    if args.load is not None:
        check_real("--load", args.load)
    check_int("--seed", args.seed, 0, None)
    space = _space(args.space)
    _check_workers(args)
    if importlib.util.find_spec("optuna") is None:
        raise UsageError("jamgym optimize needs Optuna: pip install 'jamgym[sweep]'")
    # an identical rerun takes its measurements from OUT/cache: --overwrite costs nothing
    prepare_out(args.out, OPTIMIZE_FILES, overwrite=args.overwrite)
    return {"space": space}


def optimize_main(args: argparse.Namespace) -> int:
    """Run ``jamgym optimize``."""
    from jamgym.optimize import optimize

    try:
        plan = _prepare_optimize(args)
    except INPUT_ERRORS as err:
        return usage_error("optimize", err)
    kw = {} if args.load is None else {"load": args.load}
    res = optimize(args.trials, space=plan["space"], mass_budget=args.mass_budget,
                   seeds=range(args.seeds), sampler=args.sampler, batch=args.batch,
                   seed=args.seed, out=args.out, backend=args.backend, workers=args.workers,
                   address=args.address, measure_kw=kw, progress=not args.quiet)
    names = [k for k in (res.front[0] if res.front else {}) if k not in (
        "trial", "status", "error", "k_vented_err", "k_jammed_err", "k_vented_sd",
        "k_jammed_sd", "converged")]
    print(f"Pareto front ({len(res.front)} of {sum(r['status'] == 'ok' for r in res.trials)} "
          f"measured designs; mass budget {res.mass_budget * 1e3:.1f} g):")
    print("  ".join(f"{n:>14}" for n in names))
    for r in res.front:
        print("  ".join(f"{r[n]:>14.5g}" for n in names))
    for r in res.references:
        if r["status"] == "ok":
            print(f"{r['design']} design: k_vented {r['k_vented']:.4g} N/m, k_jammed "
                  f"{r['k_jammed']:.4g} N/m, ratio {r['ratio']:.3g}, mass "
                  f"{r['mass'] * 1e3:.1f} g")
        else:
            print(f"{r['design']} design: FAILED {r['error']}")
    rej = sum(r["status"] in ("over budget", "invalid") for r in res.trials)
    print(f"{rej} designs rejected before simulation; {res.wall_time:.1f} s wall; "
          f"results in {args.out}/")
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (local) or CPUs of a local Ray instance "
                        "(default: all cores)")
    p.add_argument("--backend", choices=("local", "ray", "serial"), default="local",
                   help="local processes, a Ray cluster, or this process")
    p.add_argument("--address", default=None,
                   help="Ray cluster address ('auto' or host:port; default: start a local "
                        "Ray instance)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_parser(sub) -> None:
    """Register ``sweep`` and ``optimize`` on the ``jamgym`` subparsers."""
    p = sub.add_parser("sweep", help="parameter sweep of segment measurements (cached, "
                       "resumable; local or Ray workers)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--param", action="append", default=[],
                   help="name=lo:hi:n, name=a,b,c or name=value: 'vacuum' or a "
                        "SegmentConfig field (repeatable; the grid is their product)")
    p.add_argument("--points", default=None,
                   help="CSV (header: parameter names) or JSON file listing points")
    p.add_argument("--seeds", type=int, default=1, help="packing seeds per point")
    p.add_argument("--first-seed", type=int, default=0, help="first packing seed")
    p.add_argument("--measure", default="stiffness",
                   help="stiffness | deflection | cantilever | module:function")
    p.add_argument("--load", type=float, default=None,
                   help="stiffness: transverse tip load step, N (default 0.02)")
    p.add_argument("--tip-force", type=float, default=None,
                   help="deflection: transverse tip force, N (default 0.2)")
    p.add_argument("--payload", type=float, default=None,
                   help="deflection: tip payload, kg (default 0)")
    p.add_argument("--base", choices=("default", "proposal"), default="default",
                   help="design the points modify")
    p.add_argument("--out", default="out/sweep", help="output folder (cache, tables, plots)")
    p.add_argument("--cache", default=None,
                   help="cache folder (default OUT/cache; share one between sweeps, or use "
                        "an optimize run's OUT/cache)")
    p.add_argument("--retry-failed", action="store_true",
                   help="recompute tasks whose cached outcome is a failure")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG plots")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the tables of an earlier, different sweep in --out "
                        "(default: refuse; resuming or extending a sweep needs no flag)")
    _common(p)
    p.set_defaults(func=sweep_main)

    p = sub.add_parser("optimize", help="Pareto front of vented compliance against jammed "
                       "stiffness under a mass budget (Optuna)")
    p.add_argument("--trials", type=int, default=40, help="designs to measure")
    p.add_argument("--space", action="append", default=None,
                   help="name=low:high[:log] (repeatable; replaces the default space: bead "
                        "radius, packing fraction, friction, membrane E, sleeve thickness)")
    p.add_argument("--mass-budget", type=float, default=None,
                   help="largest segment mass, kg (default: the default design's)")
    p.add_argument("--seeds", type=int, default=1, help="packing seeds per design")
    p.add_argument("--sampler", choices=("tpe", "nsga2", "random"), default="tpe")
    p.add_argument("--batch", type=int, default=None, help="designs asked for at once")
    p.add_argument("--seed", type=int, default=0, help="sampler seed")
    p.add_argument("--load", type=float, default=None, help="tip load step, N")
    p.add_argument("--out", default="out/optimize", help="output folder")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the results of an earlier run in --out (default: refuse; "
                        "its measurements stay cached in OUT/cache)")
    _common(p)
    p.set_defaults(func=optimize_main)
