#!/usr/bin/env python3
"""Where the time goes in the granular benchmark: force loop vs neighbour rebuild vs
integration, sampled along the run.

The case of benchmarks/granular.py is stepped in chunks; after each chunk the compiled
kernels of ``jamgym.kernels`` are timed on copies of the world's internal state (pair
forces, wall forces, kick + drift, one rebuild), and the chunk's time is modelled as
``steps * (pair + wall + integrate) + rebuilds * rebuild``. The model is compared with the
measured chunk time (the remainder is loop overhead and the force-array reset).

This reads World internals (``_x``, ``_start``, ...) and kernel signatures as of the
skeleton commit: if those change it fails loudly rather than report wrong numbers.

usage:
    python benchmarks/profile_world.py --size 10000 [--steps 20000] [--chunks 10]
        [--skin 5e-4] [--no-sort] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import granular  # noqa: E402


def _best(fn, reps: int) -> float:
    """Median seconds of ``reps`` calls."""
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def sample(w, reps: int) -> dict:
    from jamgym.kernels import contact as ck
    from jamgym.kernels import integrate as ik

    n = w.n
    nw = w.n_walls
    x, v, om = w._x, w._v, w._w
    f = np.zeros_like(w._f)
    t = np.zeros_like(w._t)
    hist = w._hist.copy()
    rhist = w._rhist.copy()
    whist3 = w._whist.reshape(n, nw, 3).copy()
    wrhist3 = w._wrhist.reshape(n, nw, 3).copy()
    dt = w.dt

    def pair():
        ck.pair_forces(x, v, om, w._rad, w._inv_m, w._start, w._nbr, hist, rhist, w._period,
                       w._cp, dt, f, t)

    def wall():
        ck.wall_forces(x, v, om, w._rad, w._inv_m, w._fixed, w._wp, w._wn, w._wv, whist3,
                       wrhist3, w._wcp, dt, f, t)

    def reset():
        f[:] = 0.0
        t[:] = 0.0

    xc, vc, wc, xr = x.copy(), v.copy(), om.copy(), w._xref.copy()
    half2 = 0.25 * w.skin**2

    def integ():
        ik.kick(vc, wc, f, t, w._inv_m, w._inv_I, w._fixed, w._g, 0.0, w.dim == 2)
        ik.drift(xc, vc, xr, 0.0, half2, w.dim == 2)

    copies = {}

    def fresh():
        for k in ("_x", "_v", "_w", "_f", "_t", "_fext", "_xref", "_rad", "_inv_m", "_inv_I",
                  "_fixed", "_ids", "_start", "_nbr", "_hist", "_rhist"):
            copies[k] = getattr(w, k).copy()
        copies["wh"] = w._whist.reshape(n, 3 * nw).copy()
        copies["wrh"] = w._wrhist.reshape(n, 3 * nw).copy()

    def rebuild():
        c = copies
        ik.rebuild(c["_x"], c["_v"], c["_w"], c["_f"], c["_t"], c["_fext"], c["_xref"],
                   c["_rad"], c["_inv_m"], c["_inv_I"], c["_fixed"], c["_ids"], c["wh"],
                   c["wrh"], c["_start"], c["_nbr"], c["_hist"], c["_rhist"], w.skin,
                   w._period, w._box_lo, w.dim == 2, w._sort, w._excl, max(4 * n, 64))

    tr = []
    for _ in range(max(3, reps // 4)):
        fresh()
        s = time.perf_counter()
        rebuild()
        tr.append(time.perf_counter() - s)
    return {
        "pair_s": _best(pair, reps), "wall_s": _best(wall, reps),
        "reset_s": _best(reset, reps), "integrate_s": _best(integ, reps),
        "rebuild_s": float(np.median(tr)),
        "listed_pairs": int(w._start[-1]),
        "touching_pairs": len(w.contacts().pairs),
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=10000)
    ap.add_argument("--dim", type=int, default=3, choices=(2, 3))
    ap.add_argument("--steps", type=int, default=granular.STEPS)
    ap.add_argument("--chunks", type=int, default=10)
    ap.add_argument("--skin", type=float, default=granular.SKIN)
    ap.add_argument("--no-sort", action="store_true")
    ap.add_argument("--reps", type=int, default=0, help="kernel calls per sample (auto)")
    ap.add_argument("--jamgym-path", help="import jamgym from this folder (holding jamgym/)")
    ap.add_argument("--jamgym-ref", help="profile a snapshot of this git ref (e.g. HEAD)")
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    granular.use_jamgym(a.jamgym_path, a.jamgym_ref)
    import numba

    numba.set_num_threads(1)
    granular.warm_up(a.dim, sort=not a.no_sort)
    w, _ = granular.make_world(a.size, a.dim, skin=a.skin, sort=not a.no_sort)
    reps = a.reps or max(5, int(2e6 / a.size))
    per = a.steps // a.chunks
    samples = []
    tot = {"pair": 0.0, "wall": 0.0, "reset": 0.0, "integrate": 0.0, "rebuild": 0.0}
    measured = 0.0
    for _ in range(a.chunks):
        r0 = w.rebuilds
        s = time.perf_counter()
        w.step(per)
        el = time.perf_counter() - s
        measured += el
        nreb = w.rebuilds - r0
        sm = sample(w, reps)
        sm.update(step=w.steps, chunk_s=el, chunk_rebuilds=nreb)
        model = {"pair": per * sm["pair_s"], "wall": per * sm["wall_s"],
                 "reset": per * sm["reset_s"], "integrate": per * sm["integrate_s"],
                 "rebuild": nreb * sm["rebuild_s"]}
        for key, val in model.items():
            tot[key] += val
        sm["model_s"] = sum(model.values())
        samples.append(sm)
        print(f"  step {w.steps}: chunk {el:.2f} s, model {sm['model_s']:.2f} s, "
              f"pair {1e3 * sm['pair_s']:.3f} ms, wall {1e3 * sm['wall_s']:.3f} ms, "
              f"integ {1e3 * sm['integrate_s']:.3f} ms, rebuild {1e3 * sm['rebuild_s']:.2f}"
              f" ms x {nreb}, listed/touching {sm['listed_pairs']}/{sm['touching_pairs']}",
              file=sys.stderr, flush=True)
    model_total = sum(tot.values())
    res = {
        "jamgym": granular.jamgym_source(), "N": a.size, "dim": a.dim,
        "steps": per * a.chunks, "skin": a.skin,
        "sort": not a.no_sort, "measured_loop_s": measured,
        "particle_steps_per_s": a.size * per * a.chunks / measured,
        "rebuilds": int(w.rebuilds),
        "model_s": tot, "model_total_s": model_total,
        "model_fraction": {k: v / model_total for k, v in tot.items()},
        "unexplained_s": measured - model_total,
        "samples": samples,
    }
    text = json.dumps(res, indent=1)
    print(text)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text + "\n")
    return res


if __name__ == "__main__":
    main()
