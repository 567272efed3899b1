"""``jamgym characterise``: the bench test a laboratory would run, on the DEM segment.

``--test cantilever``: displacement-controlled bending (:func:`jamgym.bench.cantilever_test`);
``--test three-point``: the same on two supports with a midspan indenter
(:func:`jamgym.bench.three_point_test`, ``--span``);
``--test vibration``: free vibration after releasing a load
(:func:`jamgym.vibration.free_vibration`). Each runs at every vacuum level and packing
seed through the sweep machinery (cached, resumable, local or Ray workers) and writes
``results.csv`` (tidy: one row per vacuum and seed) and ``sweep.json``; the bending tests
add ``loops.png`` (the force-deflection loops, coloured by vacuum) and ``stiffness.png``
(initial and secant stiffness against vacuum, with the jammed/vented ratios that published
jamming devices report marked), the vibration ``ringdown.png`` (the tip's free decay,
one panel per vacuum level) and ``damping.png`` (damping ratio against the bending strain's
amplitude, with the published range for dry granular soils marked).

Example::

    jamgym characterise --dim 2 --orientation horizontal --vacuum 0:1:3 --seeds 2 \\
        --out out/characterise
    jamgym characterise --test three-point --vacuum 0,1 --out out/three_point
    jamgym characterise --test vibration --orientation hanging --vacuum 0,1 --seeds 5 \\
        --load 0.05 --record-time 1 --out out/vibration
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from agents._cliutil import INPUT_ERRORS, UsageError, prepare_out, usage_error

__all__ = ["add_parser", "characterise_main", "PUBLISHED_RATIOS", "SOIL_DAMPING",
           "plot_loops", "plot_stiffness", "plot_ringdown", "plot_damping"]

#: jammed/vented bending-stiffness ratios of published granular-jamming devices
PUBLISHED_RATIOS = (
    (8.0, "up to 8x: jamming add-ons on a PneuFlex actuator (Wall, Deimel & Brock, "
          "ICRA 2015)"),
    (5.52, "5.52x: hybrid jamming finger (Soft Robotics, doi 10.1089/soro.2019.0093)"),
    (2.0, "2x: the low end of the published range"),
)

#: damping ratio of dry sands against cyclic strain amplitude, read off the published
#: design curves (Seed and Idriss, EERC 70-10, 1970; Hardin and Drnevich, J. Soil Mech.
#: Found. Div. 98, 1972): (strain, lowest, highest)
SOIL_DAMPING = ((1e-6, 0.005, 0.01), (1e-5, 0.007, 0.02), (1e-4, 0.02, 0.05),
                (1e-3, 0.07, 0.15))
TESTS = ("cantilever", "three-point", "vibration")


def _amplitudes(text: str) -> tuple[float, ...]:
    try:
        amps = tuple(float(a) * 1e-3 for a in text.split(","))
    except ValueError:
        raise UsageError(f"--amplitudes {text!r} must be comma-separated numbers (mm)") \
            from None
    if not amps or any(a <= 0 for a in amps):
        raise UsageError(f"--amplitudes {text!r}: every amplitude must be > 0 mm")
    return amps


def _prepare(args: argparse.Namespace) -> dict:
    from agents.studies import _check_workers
    from jamgym import SegmentConfig
    from jamgym._checks import check_int, check_real
    from jamgym.sweep import grid, make_tasks, parse_param

    if args.test not in TESTS:
        raise UsageError(f"--test {args.test!r} must be one of {', '.join(TESTS)}")
    check_int("--seeds", args.seeds, 1, None)
    check_int("--first-seed", args.first_seed, 0, None)
    rate = check_real("--rate", args.rate, 0.0, 50.0, lo_open=True) * 1e-3  # mm/s
    _check_workers(args)
    name, values = parse_param(f"vacuum={args.vacuum}")
    points = grid([(name, values)])
    try:
        fields = json.loads(args.config) if args.config else {}
    except json.JSONDecodeError as err:
        raise UsageError(f"--config {args.config!r} is not JSON: {err}") from None
    if not isinstance(fields, dict):
        raise UsageError(f"--config must be a JSON object of SegmentConfig fields, got "
                         f"{args.config!r}")
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    base = SegmentConfig(**{"dim": args.dim, **fields})
    # the plots' name of the segment: the default, or the changed fields
    changed = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in fields.items())
    label = f"{args.dim}D, {changed}" if changed else f"{args.dim}D default"
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    if args.test == "vibration":
        kw = {"orientation": args.orientation, "release": args.release, "path": args.path,
              "record_time": check_real("--record-time", args.record_time, 0.05, 60.0)}
        if args.load is not None:
            kw["load"] = check_real("--load", args.load, 0.0, 10.0, lo_open=True)
        make_tasks(points, seeds, measure="vibration", measure_kw=kw, base=base)
        prepare_out(args.out, ["results.csv", "results.parquet", "sweep.json",
                               "ringdown.png", "damping.png"], overwrite=True)
        return {"points": points, "seeds": seeds, "base": base, "kw": kw,
                "measure": "vibration", "label": label}
    amps = _amplitudes(args.amplitudes)
    kw = {"orientation": args.orientation, "amplitudes": list(amps), "rate": rate}
    span = None
    if args.test == "three-point":
        from jamgym.bench import support_span

        if args.span is None:
            span = support_span(base)
        else:
            check_real("--span", args.span, 2e3 * base.dx, 1e3 * base.length)
            span = kw["span"] = support_span(base, args.span * 1e-3)
        limit, what = 0.25 * span, f"a quarter of the {span * 1e3:.4g} mm span"
    else:
        limit, what = 0.5 * base.length, "half the segment's length"
    if max(amps) > limit:
        raise UsageError(f"--amplitudes: {max(amps) * 1e3:g} mm is beyond the valid "
                         f"range (0, {limit * 1e3:g}] mm ({what})")
    damping = check_real("--damping", args.damping, 0.0, 1000.0)
    if damping:
        kw["load_damping_rate"] = damping
    make_tasks(points, seeds, measure=args.test, measure_kw=kw, base=base)
    prepare_out(args.out, ["results.csv", "results.parquet", "sweep.json", "loops.png",
                           "stiffness.png"], overwrite=True)
    return {"points": points, "seeds": seeds, "base": base, "kw": kw,
            "measure": args.test, "span": span, "label": label}


def _loops(out: Path, rows: list[dict]) -> list[tuple[dict, dict]]:
    """(row, cached detail) of every successful row."""
    found = []
    for r in rows:
        if r.get("status") != "ok":
            continue
        p = out / "cache" / f"{r['key']}.json"
        try:
            entry = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        found.append((r, entry["outcome"]["detail"]))
    return found


def _finish(fig, ax, path: Path, xlabel: str, ylabel: str, title: str,
            legend: int = 8) -> Path:
    """Label ``ax``, save ``fig`` as ``path`` (PNG, 120 dpi) and close it."""
    import matplotlib.pyplot as plt

    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=legend)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_loops(loops: list[tuple[dict, dict]], path: Path, title: str,
               where: str = "tip") -> Path:
    """Force against deflection of every loop, coloured by vacuum (PNG); ``where`` names
    the loaded point (``"tip"``, ``"midspan"``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(7, 5))
    cmap = plt.get_cmap("viridis")
    seen = set()
    for r, det in sorted(loops, key=lambda x: x[0]["vacuum"]):
        v = float(r["vacuum"])
        label = f"v = {v:g}" if v not in seen else None
        seen.add(v)
        ax.plot(1e3 * np.asarray(det["deflection"]), np.asarray(det["force"]),
                color=cmap(v), lw=0.8, label=label)
    ax.axhline(0.0, color="0.6", lw=0.5)
    ax.axvline(0.0, color="0.6", lw=0.5)
    return _finish(fig, ax, path, f"{where} deflection (mm)",
                   f"indenter force on the {where} (N)", title)


def plot_stiffness(rows: list[dict], amplitudes: tuple[float, ...], path: Path,
                   title: str, where: str = "tip") -> Path:
    """Initial and secant stiffness against vacuum (log scale), with the published
    jammed/vented ratios drawn over the vented mean of each measure (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ok = [r for r in rows if r.get("status") == "ok"]
    fig, ax = plt.subplots(figsize=(7, 5))
    measures = [("initial_stiffness", "initial (probe chord)")] + [
        (f"secant_stiffness_{a * 1e3:g}mm", f"secant at {a * 1e3:g} mm") for a in amplitudes]
    for i, (key, label) in enumerate(measures):
        v = np.array([float(r["vacuum"]) for r in ok])
        k = np.array([float(r.get(key, np.nan)) for r in ok])
        ax.scatter(v, k, s=14, color=f"C{i}", label=label)
        levels = sorted(set(v))
        means = [np.nanmean(k[v == x]) for x in levels]
        ax.plot(levels, means, color=f"C{i}", lw=1)
        if 0.0 in levels and i == 1:
            vented = means[levels.index(0.0)]
            for ratio, text in PUBLISHED_RATIOS:
                ax.axhline(ratio * vented, color="0.5", ls=":", lw=0.8)
                ax.text(0.02, ratio * vented, f" {text}; times the vented {label}",
                        fontsize=6, va="bottom",
                        color="0.3", transform=ax.get_yaxis_transform())
    ax.set_yscale("log")
    return _finish(fig, ax, path, "vacuum level v", f"{where} stiffness (N/m)", title)


def plot_ringdown(records: list[tuple[dict, dict]], path: Path, title: str) -> Path:
    """The tip's free decay after the release, one panel per vacuum level, one line per
    packing seed (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    levels = sorted({float(r["vacuum"]) for r, _ in records})
    fig, axes = plt.subplots(len(levels), 1, figsize=(7, 2.6 * len(levels) + 0.8),
                             squeeze=False)
    for ax, v in zip(axes[:, 0], levels, strict=True):
        for i, (r, det) in enumerate(x for x in records if float(x[0]["vacuum"]) == v):
            x = np.asarray(det["deflection"])
            step = max(1, len(x) // 3000)  # light PNGs: ~3000 points a line
            scale = abs(det["release_amplitude"]) or 1.0
            ax.plot(np.asarray(det["time"])[::step], x[::step] / scale, color=f"C{i % 10}",
                    lw=0.6, label=f"seed {r['seed']}")
        ax.axhline(0.0, color="0.6", lw=0.5)
        ax.set_ylabel(f"v = {v:g}\ntip / release")
        ax.legend(fontsize=6, ncol=5, loc="upper right")
    axes[-1, 0].set_xlabel("time after the release (s)")
    axes[0, 0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_damping(records: list[tuple[dict, dict]], path: Path, title: str) -> Path:
    """Damping ratio of the fundamental against the bending strain's amplitude, half
    cycle by half cycle, coloured by vacuum, over the published range for dry sands
    (:data:`SOIL_DAMPING`) (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(7, 5))
    cmap = plt.get_cmap("viridis")
    soil = np.array(SOIL_DAMPING)
    ax.fill_between(soil[:, 0], soil[:, 1], soil[:, 2], color="0.85",
                    label="dry sands (Seed & Idriss 1970; Hardin & Drnevich 1972)")
    seen = set()
    for r, det in sorted(records, key=lambda x: x[0]["vacuum"]):
        dec = det["decrement"]
        amp = np.asarray(dec["amplitude"])
        zeta = np.asarray(dec["damping_ratio"])
        modes = det["modes"]
        if not len(amp) or not modes or not r.get("strain_amplitude"):
            continue
        strain = amp / modes[0]["amplitude"] * float(r["strain_amplitude"])
        v = float(r["vacuum"])
        label = f"v = {v:g}" if v not in seen else None
        seen.add(v)
        ok = zeta > 0
        ax.scatter(strain[ok], zeta[ok], s=6, color=cmap(v), label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    return _finish(fig, ax, path, "bending strain amplitude at the sleeve's outer surface",
                   "damping ratio (log decrement, per half cycle)", title, legend=7)


def characterise_main(args: argparse.Namespace) -> int:
    """Run ``jamgym characterise``."""
    from jamgym.sweep import run_sweep

    try:
        plan = _prepare(args)
    except INPUT_ERRORS as err:
        return usage_error("characterise", err)
    res = run_sweep(plan["points"], plan["seeds"], measure=plan["measure"],
                    measure_kw=plan["kw"], base=plan["base"], out=args.out,
                    backend=args.backend, workers=args.workers, address=args.address,
                    progress=not args.quiet, plot=False, meta={"argv": sys.argv})
    out = Path(args.out)
    if plan["measure"] == "vibration":
        title = (f"{plan['label']}, free vibration ({args.release} release, "
                 f"{args.path} path), {args.orientation}")
        records = _loops(out, res.rows)
        if records:
            plot_ringdown(records, out / "ringdown.png", title)
            plot_damping(records, out / "damping.png", title)
        cols = ["vacuum", "seed", "release_amplitude", "frequency", "damping_ratio",
                "strain_amplitude", "set_deflection"]
    else:
        cols = _cantilever_plots(args, plan, res, out)
    print("  ".join(f"{c:>22}" for c in cols))
    for r in res.ok:
        print("  ".join(f"{r.get(c, float('nan')):>22.5g}" for c in cols))
    print(f"{len(res.rows)} tests: {res.computed} computed, {res.cached} from the cache, "
          f"{res.failed} failed; {res.wall_time:.1f} s wall; results in {args.out}/")
    return 0 if res.failed == 0 else 1


def _cantilever_plots(args, plan, res, out: Path) -> list[str]:
    """The bending test's plots; returns the columns to print."""
    amps = tuple(plan["kw"]["amplitudes"])
    title = f"{plan['label']}, {args.test}, {args.orientation}"
    where = "midspan" if args.test == "three-point" else "tip"
    if plan["span"] is not None:
        title += f", span {plan['span'] * 1e3:.4g} mm"
    loops = _loops(out, res.rows)
    if loops:
        plot_loops(loops, out / "loops.png", title, where)
        plot_stiffness(res.rows, amps, out / "stiffness.png", title, where)
    return ["vacuum", "seed", "initial_stiffness"] + [
        f"secant_stiffness_{a * 1e3:g}mm" for a in amps] + ["yield_deflection"]


def add_parser(sub) -> None:
    from agents.studies import _common

    p = sub.add_parser("characterise", help="displacement-controlled bending test of the "
                       "segment against vacuum (cached, resumable)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--dim", type=int, choices=(2, 3), default=2, help="planar or 3D default")
    p.add_argument("--test", default="cantilever",
                   help="cantilever (displacement-controlled bending of the clamped "
                   "segment), three-point (on two supports, a midspan indenter) or "
                   "vibration (free vibration after a release)")
    p.add_argument("--orientation", choices=("horizontal", "hanging"), default="horizontal")
    p.add_argument("--vacuum", default="0,1", help="vacuum levels: lo:hi:n or a,b,c")
    p.add_argument("--amplitudes", default="5,10,20", help="cycle amplitudes, mm")
    p.add_argument("--rate", type=float, default=5.0, help="mean indenter speed, mm/s")
    p.add_argument("--span", type=float, default=None,
                   help="three-point: distance between the supports, mm (default: the "
                   "segment's length; rounded to an even number of core spacings)")
    p.add_argument("--damping", type=float, default=0.0,
                   help="background damping during the loading, 1/s (default 0: its drag "
                   "shows as hysteresis; the jammed sleeve rings without it)")
    p.add_argument("--seeds", type=int, default=1, help="packing seeds per vacuum level")
    p.add_argument("--first-seed", type=int, default=0, help="first packing seed")
    p.add_argument("--release", choices=("tip", "tendon"), default="tip",
                   help="vibration: release a tip force or the tendon")
    p.add_argument("--load", type=float, default=None,
                   help="vibration: the released load, N (default 0.05 tip, 1 tendon)")
    p.add_argument("--path", choices=("straight", "settled"), default="straight",
                   help="vibration: jam the straight segment, or settle it vented first "
                   "(the envs' path)")
    p.add_argument("--record-time", type=float, default=1.0,
                   help="vibration: record after the release, s")
    p.add_argument("--config", default=None,
                   help='SegmentConfig fields as JSON, e.g. \'{"sleeve": false}\'')
    p.add_argument("--out", default="out/characterise", help="output folder")
    _common(p)
    p.set_defaults(func=characterise_main)
