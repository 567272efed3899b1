"""How far an episode can drift between machines: returns under a 1e-12 perturbation.

The registered envs start every machine from the same shipped state and the kernels are
compiled for one instruction set, so an episode is the same bit for bit wherever it runs
with the pinned software. What remains (another Numba or LLVM version, a CPU without
AVX2/FMA, a user's own ``NUMBA_CPU_NAME``) changes last bits, which the chaotic jammed
sleeve amplifies. Its honest measure: perturb the start state's positions by ``--eps`` m
(Gaussian, seeded) and rerun the same seed with the same controller. Prints JSON: per env
and agent, the per-seed returns, the perturbed returns and the statistics of their
difference (its standard deviation is the spread to quote next to a results table).

    .venv/bin/python benchmarks/reproducibility.py --env JamSegment-v1 --agent bang-bang \
        --episodes 10 --seed 20000 --out docs/results/drift_v1_bang-bang.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def episode(env, ctl, seed: int, eps: float, noise_seed: int,
            touch: bool = False) -> float:
    """Return of one episode of ``seed``; the start positions perturbed by ``eps`` m
    (``touch``: set even when ``eps`` is 0, which rebuilds the neighbour list: the
    control that isolates the perturbation from the rebuild)."""
    obs, _ = env.reset(seed=seed)
    if eps > 0 or touch:
        w = env.segment.world
        free = np.flatnonzero(~np.asarray(w.fixed, dtype=bool))
        x = w.positions[free]
        x = x + eps * np.random.default_rng(noise_seed).standard_normal(x.shape)
        w.set_positions(free, x)
    state, start, total, done = None, True, 0.0, False
    while not done:
        a, state = ctl.predict(obs, state=state, episode_start=np.array([start]))
        start = False
        obs, r, term, trunc, _ = env.step(a)
        total += float(r)
        done = term or trunc
    return total


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="JamSegment-v1")
    p.add_argument("--agent", default="bang-bang")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=20000)
    p.add_argument("--eps", type=float, default=1e-12, help="perturbation, m")
    p.add_argument("--noise-seed", type=int, default=0,
                   help="added to the episode seed to seed the perturbation")
    p.add_argument("--control", action="store_true", help="the perturbed run sets the "
                   "positions unchanged (eps ignored): the effect of the rebuild alone")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes {args.episodes}: must be >= 1")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        if args.out.exists():
            print(f"note: overwriting {args.out}", file=sys.stderr)
        args.out.write_text("")  # writable before the work starts

    import gymnasium as gym

    import jamgym  # noqa: F401
    from agents.controllers import make_controller
    from envs.shipped import machine

    env = gym.make(args.env).unwrapped
    ctl = make_controller(args.agent, env)
    t0 = time.perf_counter()
    ref, pert = [], []
    for i in range(args.episodes):
        s = args.seed + i
        ref.append(episode(env, ctl, s, 0.0, 0))
        pert.append(episode(env, ctl, s, 0.0 if args.control else args.eps,
                            s + args.noise_seed, touch=args.control))
        print(f"seed {s}: {ref[-1]:.6f} perturbed {pert[-1]:.6f}", file=sys.stderr,
              flush=True)
    d = np.array(pert) - np.array(ref)
    out = {"env": args.env, "agent": args.agent,
           "eps_m": 0.0 if args.control else args.eps, "control": args.control,
           "noise_seed": args.noise_seed, "seeds": [
        args.seed, args.seed + args.episodes - 1], "returns": ref, "perturbed": pert,
        "mean_return": float(np.mean(ref)),
        "sem_return": float(np.std(ref, ddof=1) / math.sqrt(len(ref))) if len(ref) > 1
        else float("nan"),
        "diff_std": float(np.std(d, ddof=1)) if len(d) > 1 else float("nan"),
        "diff_abs_median": float(np.median(np.abs(d))), "diff_abs_max": float(np.abs(d).max()),
        "mean_diff": float(d.mean()), "wall_s": time.perf_counter() - t0,
        "machine": machine()}
    text = json.dumps(out, indent=1)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
