#!/usr/bin/env python3
"""A/B speed check of the default segments between jamgym source trees, on one core.

Each tree (a checkout, or a snapshot that ``granular.py --jamgym-ref REF`` writes to
``benchmarks/out/snap_<sha>``) runs in its own subprocess, alternating, ``--rounds`` times.
Per tree and dimension: ``Segment(SegmentConfig(dim=d), seed=0)``, 10 ms of warm-up, 50 ms
vented (timed), then from the same state a 50 ms ramp to v = 1, 50 ms of settling and
50 ms jammed (timed). Times are CPU seconds of the process (``time.process_time``).
Prints one JSON line per run: simulated seconds per CPU second for each case.

usage:
    python benchmarks/segment_ab.py benchmarks/out/snap_<old> benchmarks/out/snap_<new>
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

CHILD = r"""
import sys, time, json
sys.path.insert(0, sys.argv[1])
import numba
numba.set_num_threads(1)
import jamgym
from jamgym.segment import Segment, SegmentConfig
out = {"tree": sys.argv[1]}
for name, cfg in (("2d", SegmentConfig()), ("3d", SegmentConfig(dim=3))):
    seg = Segment(cfg, seed=0)
    seg.run(0.01)
    st = seg.get_state()
    t = time.process_time(); seg.run(0.05); out[name + "_vented"] = 0.05 / (time.process_time() - t)
    seg.set_state(st)
    for k in range(50):
        seg.set_vacuum((k + 1) / 50); seg.run(0.001)
    seg.run(0.05)
    t = time.process_time(); seg.run(0.05); out[name + "_jammed"] = 0.05 / (time.process_time() - t)
print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in out.items()}))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("trees", nargs="+", help="jamgym source trees (holding jamgym/)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (default 3)")
    a = ap.parse_args()
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    for _ in range(a.rounds):
        for tree in a.trees:
            res = subprocess.run([sys.executable, "-c", CHILD, tree], capture_output=True,
                                 text=True, env=env, check=True)
            print(res.stdout.strip(), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
