#!/usr/bin/env python3
"""Speed benchmark: the planar reduced-order segment against the DEM segment, one run.

Single-threaded (``NUMBA_NUM_THREADS=1``); only stepping is timed, after a warm-up that
pays the Numba compile. Cases:

- ``ReducedSegment(ReducedConfig(dt=...))`` (placeholder sleeve law, gravity, a 20 g
  payload and a 0.02 N tip force) at vacuum 0 and 1, dt = 1e-3 s and 1e-2 s: each timed
  over ``--duration`` simulated seconds, replayed from one saved state, best of
  ``--repeats``;
- the DEM ``Segment(SegmentConfig())`` (vented, after its relaxation and 10 ms untimed)
  over ``--dem-duration`` simulated seconds (default 0.05 s).

Printed (and written with ``--out``): simulated seconds per CPU second of each case,
control steps of 20 ms per second, and the ratio reduced / DEM.

usage:
    python benchmarks/reduced.py [--out benchmarks/out/reduced.json] [--quick]
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import jamgym  # noqa: E402

CONTROL_PERIOD = 0.02  # s, the envs' default control step


def _cpu_time(fn) -> float:
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def bench_reduced(vacuum: float, dt: float, duration: float, repeats: int) -> dict:
    seg = jamgym.ReducedSegment(jamgym.ReducedConfig(dt=dt))
    seg.set_vacuum(vacuum)
    seg.set_payload(0.02)
    seg.set_tip_force(0.02 * seg.normal)
    seg.run(0.2)  # warm-up: compile, settle the load
    state = seg.get_state()
    best = float("inf")
    for _ in range(repeats):
        seg.set_state(state)
        best = min(best, _cpu_time(lambda: seg.run(duration)))
    rate = duration / best
    return {"model": "reduced", "vacuum": vacuum, "dt": dt, "simulated_s": duration,
            "cpu_s": best, "sim_s_per_cpu_s": rate,
            "control_steps_per_s": rate / CONTROL_PERIOD,
            "tip_deflection_m": seg.tip_deflection()}


def bench_dem(duration: float) -> dict:
    t0 = time.perf_counter()
    seg = jamgym.Segment(jamgym.SegmentConfig(), seed=0)
    build = time.perf_counter() - t0
    seg.run(0.01)  # untimed: the stepping kernels are compiled
    cpu = _cpu_time(lambda: seg.run(duration))
    rate = duration / cpu
    return {"model": "dem", "vacuum": 0.0, "dt": seg.dt, "simulated_s": duration,
            "cpu_s": cpu, "sim_s_per_cpu_s": rate,
            "control_steps_per_s": rate / CONTROL_PERIOD, "particles": seg.world.n,
            "build_s": build, "mass_kg": seg.mass}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0,
                    help="simulated s per timed reduced run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dem-duration", type=float, default=0.05,
                    help="simulated s of the timed DEM run")
    ap.add_argument("--quick", action="store_true", help="short runs (smoke test)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    if args.quick:
        args.duration, args.repeats, args.dem_duration = 2.0, 1, 0.005
    import numba

    numba.set_num_threads(1)
    cases = [bench_reduced(v, dt, args.duration, args.repeats)
             for dt in (1e-3, 1e-2) for v in (0.0, 1.0)]
    dem = bench_dem(args.dem_duration)
    for c in cases:
        c["ratio_vs_dem"] = c["sim_s_per_cpu_s"] / dem["sim_s_per_cpu_s"]
    out = {"benchmark": "reduced", "jamgym": jamgym.__version__,
           "python": platform.python_version(), "numba": numba.__version__,
           "machine": platform.machine(), "processor": platform.processor(),
           "threads": 1, "reduced": cases, "dem": dem}
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return out


if __name__ == "__main__":
    main()
