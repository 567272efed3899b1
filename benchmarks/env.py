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
loads). Single-threaded (``numba.set_num_threads(1)``).

usage:
    python benchmarks/env.py
    python benchmarks/env.py --steps 20 --warmup 5 --repeats 3 --out benchmarks/out/env.json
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
        t0 = time.perf_counter()
        for _ in range(a.steps):
            e.step(action)
        env_walls.append(time.perf_counter() - t0)

        seg.set_state(seg_state)
        seg.set_vacuum(vacuum)
        seg.set_tendon_tension(float(action[1]) * env.max_actuation)
        s0 = seg.world.steps
        t0 = time.perf_counter()
        for _ in range(a.steps):
            seg.run(a.control_period)
        phys_walls.append(time.perf_counter() - t0)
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
    }
    granular.emit_json(result, a.out)
    return result


if __name__ == "__main__":
    main()
