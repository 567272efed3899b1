#!/usr/bin/env python3
"""Speed benchmark: env steps/s of ``JamSegment-v1`` (or ``--env``) with
``model="reduced"`` against the DEM env (``model="dem"``), in the same process, one Numba
thread.

Each env (``gymnasium.make("JamSegment-v1", model=...)``, default arguments) is built, reset
and stepped ``--warmup`` control steps (untimed: Numba compile and caches), then stepped
with seeded random piecewise-constant actions (each held 5-20 control steps; the same
sequence for both models), resetting (seed ``seed + episode``) at every episode end; the
resets are inside the timing, as a training run sees them. The DEM runs ``--dem-steps``
timed steps, the reduced env ``--reduced-steps``; the two alternate over ``--repeats``
repeats (so that a change in the machine's load hits both) and the best repeat of each
is reported (all are listed), as wall and CPU (process) time. Reported: env steps/s of
each, and the ratio reduced / DEM.

``--vector N``: also the native vector env of the reduced model with N sub-envs
(``gymnasium.make_vec``) at 1 and at ``--vector-threads`` threads, against the single
reduced env, all driven by the same kind of actions (sub-env ``i``: the piecewise-constant
sequence of seed ``seed + i``). The three alternate in ``--vector-trials`` trials of
``--vector-steps`` control steps each (a shared machine's load changes from second to
second); the best and the median trial of each are reported (all envs' steps per s) and
the vector envs' ratios to the single env.

The reduced env runs its own parameters (calibrated on the DEM default for the registered
config); this measures speed only.

usage:
    python benchmarks/reduced_env.py
    python benchmarks/reduced_env.py --env JamSegment3D-v0 --dem-steps 10 --reduced-steps 1000
    python benchmarks/reduced_env.py --dem-steps 20 --reduced-steps 2000 --repeats 3 \\
        --out benchmarks/out/reduced_env.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))  # the repository root, for the envs package


def _actions(n: int, seed: int, size: int = 2) -> np.ndarray:
    """``n`` random actions in [0, 1]^size, piecewise constant (held 5-20 steps each)."""
    rng = np.random.default_rng(seed)
    out = np.empty((n, size), np.float32)
    k = 0
    while k < n:
        hold = int(rng.integers(5, 21))
        out[k:k + hold] = rng.random(size)
        k += hold
    return out


def _time_steps(env, actions: np.ndarray, seed: int, episode: list[int]) -> tuple[float, float]:
    """Step ``env`` through ``actions`` (reset at episode ends, seeds counting on from
    ``episode[0]``); (wall s, CPU s)."""
    w0, c0 = time.perf_counter(), time.process_time()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            episode[0] += 1
            env.reset(seed=seed + episode[0])
    return time.perf_counter() - w0, time.process_time() - c0


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="JamSegment-v1",
                    choices=("JamSegment-v0", "JamSegment-v1", "JamSegment3D-v0"))
    ap.add_argument("--dem-steps", type=int, default=20, help="timed DEM control steps (20)")
    ap.add_argument("--reduced-steps", type=int, default=2000,
                    help="timed reduced control steps (2000)")
    ap.add_argument("--warmup", type=int, default=3, help="untimed control steps first (3)")
    ap.add_argument("--repeats", type=int, default=2, help="timed repeats, best reported (2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--vector", type=int, default=0,
                    help="also the reduced native vector env with N sub-envs (0: skip)")
    ap.add_argument("--vector-steps", type=int, default=100,
                    help="control steps per vector trial (100)")
    ap.add_argument("--vector-trials", type=int, default=12,
                    help="alternating trials of each layout (12)")
    ap.add_argument("--vector-threads", type=int, default=2, help="threads of the 2nd timing")
    ap.add_argument("--out", help="write the JSON here too")
    a = ap.parse_args(argv)

    import gymnasium
    import numba

    import jamgym  # noqa: F401  (registers the ids)

    numba.set_num_threads(1)
    envs, build = {}, {}
    for model in ("dem", "reduced"):
        t0 = time.perf_counter()
        envs[model] = gymnasium.make(a.env, model=model).unwrapped
        build[model] = time.perf_counter() - t0
    steps = {"dem": a.dem_steps, "reduced": a.reduced_steps}
    size = envs["dem"].action_space.shape[0]
    acts = {m: _actions(a.warmup + n, a.seed, size) for m, n in steps.items()}
    episodes = {m: [0] for m in steps}
    for m, e in envs.items():
        e.reset(seed=a.seed)
        _time_steps(e, acts[m][:a.warmup], a.seed, episodes[m])
    runs: dict[str, list[dict[str, float]]] = {m: [] for m in steps}
    for _ in range(a.repeats):
        for m, e in envs.items():
            wall, cpu = _time_steps(e, acts[m][a.warmup:], a.seed, episodes[m])
            runs[m].append({"wall_s": wall, "cpu_s": cpu, "steps_per_s": steps[m] / wall,
                            "steps_per_cpu_s": steps[m] / cpu})
    best = {m: max(r, key=lambda x: x["steps_per_s"]) for m, r in runs.items()}
    best_cpu = {m: max(x["steps_per_cpu_s"] for x in r) for m, r in runs.items()}
    out = {
        "benchmark": "reduced_env", "env_id": a.env, "threads": 1,
        "dt_s": {m: e.segment.dt for m, e in envs.items()},
        "physics_steps_per_control_step": {m: int(e._n_sub) for m, e in envs.items()},
        "build_s": build, "timed_steps": steps, "repeats": a.repeats,
        "steps_per_s": {m: b["steps_per_s"] for m, b in best.items()},
        "steps_per_cpu_s": best_cpu,
        "ratio_reduced_over_dem": best["reduced"]["steps_per_s"] / best["dem"]["steps_per_s"],
        "ratio_reduced_over_dem_cpu": best_cpu["reduced"] / best_cpu["dem"],
        "runs": runs,
        "note": "model='reduced' with the env's parameters (calibrated on the DEM default "
                "for the registered config): speed only",
        "machine": {"python": platform.python_version(), "numba": numba.__version__,
                    "cpu_count": os.cpu_count(), "processor": platform.processor()},
    }
    for e in envs.values():
        e.close()
    if a.vector > 0:
        n, steps, trials = a.vector, a.vector_steps, a.vector_trials
        acts = np.stack([_actions(a.warmup + steps * trials, a.seed + i, size)
                         for i in range(n)], axis=1)
        single = gymnasium.make(a.env, model="reduced").unwrapped
        venv = gymnasium.make_vec(a.env, num_envs=n, model="reduced")
        layouts = {"single_env": (single, 1, 1), "vector_1_thread": (venv, n, 1),
                   f"vector_{a.vector_threads}_threads": (venv, n, a.vector_threads)}
        single.reset(seed=a.seed)
        venv.reset(seed=a.seed)
        for b in acts[:a.warmup]:
            single.step(b[0])
            venv.step(b)
        rates: dict[str, list[float]] = {k: [] for k in layouts}
        ep = [0]
        for t in range(trials):
            block = acts[a.warmup + t * steps:a.warmup + (t + 1) * steps]
            for name, (env, k, threads) in layouts.items():
                numba.set_num_threads(threads)
                t0 = time.perf_counter()
                if k == 1:
                    _time_steps(env, block[:, 0], a.seed, ep)
                else:
                    for b in block:
                        env.step(b)
                rates[name].append(k * steps / (time.perf_counter() - t0))
        numba.set_num_threads(1)
        single.close()
        venv.close()
        best = {k: max(v) for k, v in rates.items()}
        med = {k: float(np.median(v)) for k, v in rates.items()}
        out["vector_reduced"] = {
            "num_envs": n, "steps_per_trial": steps, "trials": trials,
            "best_steps_per_s": best, "median_steps_per_s": med,
            "ratio_to_single_env_best": {k: best[k] / best["single_env"] for k in best},
            "ratio_to_single_env_median": {k: med[k] / med["single_env"] for k in med},
            "trials_steps_per_s": rates}
    text = json.dumps(out, indent=2)
    print(text)
    if a.out:
        os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
        with open(a.out, "w") as f:
            f.write(text + "\n")
    return out


if __name__ == "__main__":
    main()
