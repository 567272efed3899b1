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
import inspect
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


def _call(kernel, values: dict):
    """Call a Numba kernel with its arguments picked by parameter name from ``values``
    (so the profiler survives reordered or added kernel arguments)."""
    names = list(inspect.signature(kernel.py_func).parameters)
    missing = [nm for nm in names if nm not in values]
    if missing:
        raise RuntimeError(f"profile_world: no value for {kernel.py_func.__name__}"
                           f"({', '.join(missing)}): update benchmarks/profile_world.py")
    return kernel(*[values[nm] for nm in names])


def _state(w) -> dict:
    """The kernels' argument names -> copies of the world's internal arrays."""
    n = w.n
    nw = w.n_walls
    d = {nm[1:]: getattr(w, nm).copy() for nm in
         ("_x", "_v", "_w", "_f", "_t", "_fext", "_xref", "_rad", "_inv_m", "_inv_I",
          "_fixed", "_ids", "_start", "_nbr", "_hist", "_rhist", "_period", "_box_lo",
          "_excl", "_cp", "_wcp", "_wp", "_wn", "_wv", "_g")}
    d.update(whist=w._whist.reshape(n, 3 * nw).copy(),
             wrhist=w._wrhist.reshape(n, 3 * nw).copy(), dt=w.dt, skin=w.skin,
             dim2=w.dim == 2, sort=w._sort, max_cells=max(4 * n, 64), h=0.0,
             half_skin2=0.25 * w.skin**2, vmax2=np.inf)
    if "wmask" in inspect.signature(_ck().wall_forces.py_func).parameters:
        d["wmask"] = np.zeros(n, dtype=np.int64)  # the walls each particle may touch
        _ck().wall_candidates(d["xref"], d["rad"], d["fixed"], d["wp"], d["wn"], d["skin"],
                              d["wmask"], d["whist"].reshape(n, nw, 3),
                              d["wrhist"].reshape(n, nw, 3))
    return d


def _ck():
    from jamgym.kernels import contact

    return contact


def _tiny(st: dict) -> dict:
    """A one-particle, no-pair version of a state: its kernel times are the call overhead
    (Numba's argument unboxing), subtracted from the full-size times."""
    t = dict(st)
    for k in ("x", "v", "w", "f", "t", "fext", "xref", "rad", "inv_m", "inv_I", "fixed",
              "whist", "wrhist", "wmask"):
        if k not in st:
            continue
        t[k] = st[k][:1].copy()
    t["ids"] = np.zeros(1, dtype=np.int64)
    t["start"] = np.zeros(2, dtype=np.int64)
    t["nbr"] = st["nbr"][:0].copy()
    t["hist"] = st["hist"][:0].copy()
    t["rhist"] = st["rhist"][:0].copy()
    t["excl"] = st["excl"][:0].copy()
    return t


def sample(w, reps: int) -> dict:
    from jamgym.kernels import contact as ck
    from jamgym.kernels import integrate as ik

    n = w.n
    nw = w.n_walls
    st = _state(w)
    st["f"][:] = 0.0
    st["t"][:] = 0.0
    wall = dict(st, whist=st["whist"].reshape(n, nw, 3), wrhist=st["wrhist"].reshape(n, nw, 3))

    def reset():
        st["f"][:] = 0.0
        st["t"][:] = 0.0

    tiny = _tiny(st)
    twall = dict(tiny, whist=tiny["whist"].reshape(1, nw, 3),
                 wrhist=tiny["wrhist"].reshape(1, nw, 3))

    def timed(kernel, full, small):
        over = _best(lambda: _call(kernel, small), reps)
        return max(_best(lambda: _call(kernel, full), reps) - over, 0.0), over

    tr = []
    for _ in range(max(3, reps // 4)):
        fresh = _state(w)  # rebuild sorts in place: start from the same state each time
        s = time.perf_counter()
        _call(ik.rebuild, fresh)
        tr.append(time.perf_counter() - s)
    pair, o1 = timed(ck.pair_forces, st, tiny)
    wl, o2 = timed(ck.wall_forces, wall, twall)
    k, o3 = timed(ik.kick, st, tiny)
    d, o4 = timed(ik.drift, st, tiny)
    rb_over = _best(lambda: _call(ik.rebuild, _tiny(_state(w))), 5)
    return {
        "pair_s": pair, "wall_s": wl, "reset_s": _best(reset, reps), "integrate_s": k + d,
        "rebuild_s": max(float(np.median(tr)) - rb_over, 0.0),
        "call_overhead_s": {"pair": o1, "wall": o2, "kick": o3, "drift": o4},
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
