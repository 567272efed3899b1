#!/usr/bin/env python3
"""Speed benchmark: ``JamSegment-v0`` env steps per second against its bare physics.

One ``JamSegmentEnv`` (default segment, one target shape) is reset and stepped ``--warmup``
control steps with a constant action (untimed; it also pays the Numba compile). From that
state, repeated ``--repeats`` times (the best repeat is reported, the others listed):

- env: ``--steps`` calls of ``env.step(action)`` on a copy of the env at that state;
- physics: ``--steps`` calls of ``seg.run(control_period)`` on the same segment, restored
  to the same state with the same loads and the vacuum held at its level there (the env
  instead integrates the vacuum lag in sub-intervals, resetting the vacuum between them).

Reported: env steps/s, simulated s per wall s of both, and the wrapper overhead
``(env wall / physics wall - 1) * 100`` percent (observation, reward terms, vacuum lag,
loads). Single-threaded (``numba.set_num_threads(1)``). The env and physics repeats
alternate, so that a change in the machine's load hits both.

Native vector env (``--vector 1,4,16``): for each N and each thread count in
``--threads`` (default 1,2), ``gymnasium.make_vec("JamSegment-v0", num_envs=N)`` is reset,
stepped ``--warmup`` times, then timed over ``--vector-steps`` steps (best of
``--repeats``), alternating with its physics alone: :func:`jamgym.world.step_worlds` on the
same N segments, one call per control step. Reported per N: env steps/s (all envs),
simulated s per wall s (summed over the envs), the overhead against the batched physics,
and the speed-up of each thread count over one thread.

usage:
    python benchmarks/env.py
    python benchmarks/env.py --steps 20 --warmup 5 --repeats 3 --out benchmarks/out/env.json
    python benchmarks/env.py --steps 10 --vector 1,4,16 --vector-steps 8 --repeats 2
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))  # the repository root, for the envs package
import granular  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20, help="timed control steps (20)")
    ap.add_argument("--warmup", type=int, default=5, help="untimed control steps first (5)")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats, best reported (3)")
    ap.add_argument("--control-period", type=float, default=0.02, help="s (0.02)")
    ap.add_argument("--action", default="0.5,0.5", help="constant action u,a (0.5,0.5)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--vector", default="1,4,16",
                    help="native vector env sizes N ('' to skip; default 1,4,16)")
    ap.add_argument("--vector-steps", type=int, default=8, help="timed vector steps (8)")
    ap.add_argument("--threads", default="1,2", help="Numba thread counts for the vector env")
    ap.add_argument("--out", help="write the JSON here too")
    a = ap.parse_args(argv)
    action = np.array([float(x) for x in a.action.split(",")], np.float32)

    import numba

    numba.set_num_threads(1)
    from envs.jam_segment import JamSegmentEnv

    t0 = time.perf_counter()
    env = JamSegmentEnv(control_period=a.control_period,
                        episode_length=a.warmup + a.steps + 1, target_actuations=(0.7,),
                        payload_time_range=(1.0, 1.0))  # no payload during the timing
    build_s = time.perf_counter() - t0
    env.reset(seed=a.seed)
    t0 = time.perf_counter()
    for _ in range(a.warmup):
        env.step(action)
    warmup_s = time.perf_counter() - t0
    snapshot = copy.deepcopy(env)  # the env at the start of every timed repeat
    seg_state = env.segment.get_state()
    vacuum = env.segment.vacuum

    seg = env.segment
    period = env._period
    env_walls, phys_walls, phys_steps = [], [], 0
    for _ in range(a.repeats):
        e = copy.deepcopy(snapshot)
        t0 = time.process_time()
        for _ in range(a.steps):
            e.step(action)
        env_walls.append(time.process_time() - t0)

        seg.set_state(seg_state)
        seg.set_vacuum(vacuum)
        seg.set_tendon_tension(float(action[1]) * env.max_actuation)
        s0 = seg.world.steps
        t0 = time.process_time()
        for _ in range(a.steps):
            seg.run(a.control_period)
        phys_walls.append(time.process_time() - t0)
        phys_steps = seg.world.steps - s0

    env_wall, phys_wall = min(env_walls), min(phys_walls)
    sim = a.steps * period
    result = {
        "benchmark": "JamSegment-v0 env step against seg.run(control_period)",
        "python": platform.python_version(), "numba": numba.__version__,
        "numpy": np.__version__, "machine": platform.machine(), "threads": 1,
        "loadavg": granular.loadavg(),
        "particles": int(seg.world.n), "dt": seg.dt, "control_period": period,
        "segment_steps_per_control_step": env._n_sub,
        "vacuum_sub_intervals": len(env._chunk_steps),
        "physics_segment_steps_per_run": phys_steps // a.steps,
        "action": action.tolist(), "warmup_steps": a.warmup, "timed_steps": a.steps,
        "repeats": a.repeats, "build_s": round(build_s, 3), "warmup_s": round(warmup_s, 3),
        "env": {"wall_s": env_walls, "steps_per_s": a.steps / env_wall,
                "sim_s_per_wall_s": sim / env_wall},
        "physics": {"wall_s": phys_walls, "steps_per_s": a.steps / phys_wall,
                    "sim_s_per_wall_s": phys_steps * seg.dt / phys_wall},
        "wrapper_overhead_percent": (env_wall / phys_wall - 1.0) * 100.0,
        "timer": "process_time (one thread)",
    }
    sizes = [int(x) for x in a.vector.split(",") if x.strip()]
    if sizes:
        result["vector"] = vector_figures(sizes, [int(x) for x in a.threads.split(",")],
                                          a, action)
    granular.emit_json(result, a.out)
    return result


def vector_figures(sizes: list[int], threads: list[int], a: argparse.Namespace,
                   action: np.ndarray) -> list[dict]:
    """Native vector env against its batched physics, per N and thread count (wall time)."""
    import gymnasium as gym
    import numba

    import jamgym  # noqa: F401
    from jamgym.world import step_worlds

    rows = []
    for n in sizes:
        vec = gym.make_vec("JamSegment-v0", num_envs=n, control_period=a.control_period,
                           episode_length=a.warmup + a.vector_steps + 1,
                           target_actuations=(0.7,), payload_time_range=(1.0, 1.0))
        acts = np.tile(action, (n, 1))
        vec.reset(seed=a.seed)
        for _ in range(a.warmup):
            vec.step(acts)
        envs = vec.unwrapped.envs
        start = [(e.segment.get_state(), e.segment.vacuum) for e in envs]
        snap = copy.deepcopy(envs)
        n_sub = envs[0]._n_sub
        period = envs[0]._period
        row = {"num_envs": n, "by_threads": {}}
        for k in threads:
            numba.set_num_threads(k)
            env_w, phys_w = [], []
            for _ in range(a.repeats):
                vec.unwrapped.envs = copy.deepcopy(snap)
                t0 = time.perf_counter()
                for _ in range(a.vector_steps):
                    vec.step(acts)
                env_w.append(time.perf_counter() - t0)
                segs = [e.segment for e in vec.unwrapped.envs]
                for s, (state, vac) in zip(segs, start, strict=True):
                    s.set_state(state)
                    s.set_vacuum(vac)
                    s.set_tendon_tension(float(action[1]) * envs[0].max_actuation)
                worlds = [s.world for s in segs]
                t0 = time.perf_counter()
                for _ in range(a.vector_steps):
                    step_worlds(worlds, [n_sub])
                phys_w.append(time.perf_counter() - t0)
            ew, pw = min(env_w), min(phys_w)
            row["by_threads"][str(k)] = {
                "env_wall_s": env_w, "physics_wall_s": phys_w,
                "env_steps_per_s": n * a.vector_steps / ew,
                "env_sim_s_per_wall_s": n * a.vector_steps * period / ew,
                "physics_sim_s_per_wall_s": n * a.vector_steps * n_sub * envs[0].segment.dt
                / pw,
                "overhead_percent": (ew / pw - 1.0) * 100.0}
        base = row["by_threads"][str(threads[0])]["env_steps_per_s"]
        for k in threads:
            r = row["by_threads"][str(k)]
            r[f"speedup_vs_{threads[0]}_thread"] = r["env_steps_per_s"] / base
        vec.close()
        rows.append(row)
        print(f"vector N={n}: " + ", ".join(
            f"{k} thr {row['by_threads'][str(k)]['env_steps_per_s']:.2f} steps/s"
            for k in threads), file=sys.stderr)
    numba.set_num_threads(1)
    return rows


if __name__ == "__main__":
    main()
