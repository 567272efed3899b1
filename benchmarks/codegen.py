"""The speed cost of pinning the kernels' instruction set, in one command.

jamgym compiles its Numba kernels for ``x86-64-v3`` on every x86-64 machine (so that a seed
names the same episode everywhere, docs/reproducibility.md). This times the default planar
segment (jammed, ``seg.run``) and ``JamSegment-v1`` (env steps/s) with the kernels compiled
for the pinned target, for the host CPU (``JAMGYM_NUMBA_CPU=host``, Numba's default), and
optionally for ``generic`` x86-64 (no AVX, no FMA), each in its own process (warm-up run
first; the first run of a target compiles it, about a minute), one after the other, and
prints JSON with the rates and their ratios to the pinned one.

    .venv/bin/python benchmarks/codegen.py --repeats 3 --generic
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
import gymnasium as gym
import numpy as np
import jamgym
from jamgym import Segment, SegmentConfig, kernels
from numba.core import config
seg = Segment(SegmentConfig(), seed=0)
seg.set_vacuum(1.0)
seg.run(0.002)  # compile / load, warm up
best = float("inf")
for _ in range(int(sys.argv[1])):
    t = time.perf_counter(); seg.run(0.02); best = min(best, time.perf_counter() - t)
env = gym.make("JamSegment-v1")
env.reset(seed=0)
env.step(np.array([1.0, 0.5], dtype=np.float32))
best_env = float("inf")
for _ in range(int(sys.argv[1])):
    env.reset(seed=0)
    t = time.perf_counter()
    for _ in range(10):
        env.step(np.array([1.0, 0.5], dtype=np.float32))
    best_env = min(best_env, time.perf_counter() - t)
import llvmlite.binding as ll
print(json.dumps({"mode": kernels.cpu_target_mode, "target": config.CPU_NAME or
                  ll.get_host_cpu_name(), "sim_s_per_s": 0.02 / best,
                  "env_steps_per_s": 10 / best_env}))
"""


def run(extra: dict[str, str], repeats: int) -> dict:
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", **extra}
    for k in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "JAMGYM_NUMBA_CPU"):
        if k not in extra:
            env.pop(k, None)
    out = subprocess.run([sys.executable, "-c", CHILD, str(repeats)], cwd=ROOT, env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=3, help="timed runs per target (best)")
    p.add_argument("--generic", action="store_true", help="also time generic x86-64")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats {args.repeats}: must be >= 1")
    cases = {"pinned": {}, "host": {"JAMGYM_NUMBA_CPU": "host"}}
    if args.generic:
        cases["generic"] = {"NUMBA_CPU_NAME": "generic"}
    res = {name: run(extra, args.repeats) for name, extra in cases.items()}
    ref = res["pinned"]
    for r in res.values():
        r["sim_ratio_to_pinned"] = r["sim_s_per_s"] / ref["sim_s_per_s"]
        r["env_ratio_to_pinned"] = r["env_steps_per_s"] / ref["env_steps_per_s"]
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
