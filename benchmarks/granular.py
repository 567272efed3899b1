#!/usr/bin/env python3
"""Speed benchmark: the granular peer case (../shared/bench/peers/README.md) on jamgym.World.

N monodisperse spheres (radius 2 mm, density 2500 kg/m^3) on the jittered cubic lattice of
``gen_config.py`` (spacing 4.8 mm, jitter +-0.3 mm, seed 12345, 10 layers) fall under
gravity into a box with five walls (open top): x in [0, nx S], y in [0, ny S], floor z = 0.
Linear spring-dashpot normal law (k_n = 1e4 N/m, gamma_n = 6660 1/s), Cundall-Strack
tangential spring k_t = 2/7 k_n, mu = 0.5, skin 0.5 mm, dt = 1e-5 s, 20000 steps.

The figure of merit is particle-steps per second, ``N * steps / loop seconds``, where only
the stepping is timed (the Numba compile is paid beforehand by a tiny warm-up world).
``--dim 2`` runs the 2D analogue (discs on a jittered square lattice, 10 layers).

usage:
    python benchmarks/granular.py                       # N = 1000, 10000, 100000
    python benchmarks/granular.py --sizes 1000,10000 --steps 20000 --out bench.json
    python benchmarks/granular.py --sizes 100000 --steps 5000   # shorter run, reported
    python benchmarks/granular.py --dim 2 --sizes 1000,10000
    python benchmarks/granular.py --compile-time --sizes 1000
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

# --------------------------------------------------------------------------- the case
R = 0.002
D = 2 * R
RHO = 2500.0
S = 1.2 * D
JIT = 0.3e-3
SEED = 12345
LAYERS = 10
G = 9.81
DT = 1e-5
STEPS = 20000
SKIN = 0.5e-3
KN = 1.0e4
GAMMA_N = 6660.0
KT = 2.0 / 7.0 * KN
MU = 0.5
SIZES_3D = {1000: (10, 10, 10), 10000: (25, 40, 10), 100000: (100, 100, 10)}


def lattice_shape(n: int, dim: int) -> tuple[int, ...]:
    """Lattice counts per axis: gen_config.py's for its sizes, else near-square, 10 layers."""
    if dim == 3:
        if n in SIZES_3D:
            return SIZES_3D[n]
        if n % LAYERS:
            raise ValueError(f"N={n} must be a multiple of {LAYERS} (layers)")
        a = n // LAYERS
        nx = int(math.isqrt(a))
        while a % nx:
            nx -= 1
        return nx, a // nx, LAYERS
    if n % LAYERS:
        raise ValueError(f"N={n} must be a multiple of {LAYERS} (layers)")
    return n // LAYERS, LAYERS


def lattice(n: int, dim: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Initial centres (n, dim) and the box extents (dim,), exactly as gen_config.py."""
    shape = lattice_shape(n, dim)
    rng = np.random.default_rng(SEED)
    grids = np.meshgrid(*[np.arange(k) for k in shape], indexing="ij")
    pos = np.stack([(g.ravel() + 0.5) * S for g in grids], axis=1)
    pos += rng.uniform(-JIT, JIT, size=pos.shape)
    assert len(pos) == n
    box = np.array([k * S for k in shape], dtype=float)
    return pos, box


def contact_model():
    from jamgym import ContactModel

    return ContactModel(stiffness=KN, damping_rate=GAMMA_N, tangential_stiffness=KT,
                        friction=MU)


def make_world(n: int, dim: int = 3, skin: float = SKIN, sort: bool = True,
               integrator: str = "euler", parallel: bool | None = None):
    """The benchmark world with n particles (positions as gen_config.py)."""
    from jamgym import World

    pos, box = lattice(n, dim)
    kw = dict(dim=dim, dt=DT, gravity=(0.0,) * (dim - 1) + (-G,), contact=contact_model(),
              integrator=integrator, skin=skin, sort=sort)
    if parallel is not None and "parallel" in inspect.signature(World).parameters:
        kw["parallel"] = parallel
    w = World(**kw)
    w.add_particles(pos, R, density=RHO)
    e = np.eye(dim)
    for a in range(dim - 1):  # side walls at 0 and at the box edge on each lateral axis
        w.add_wall(np.zeros(dim), e[a])
        p = np.zeros(dim)
        p[a] = box[a]
        w.add_wall(p, -e[a])
    w.add_wall(np.zeros(dim), e[dim - 1])  # floor, open top
    return w, box


# --------------------------------------------------------------------------- contacts
def count_contacts(pos: np.ndarray, rad: np.ndarray, box: np.ndarray) -> dict:
    """Geometric contact count shared with peers.py (same analysis for every code).

    Pairs touch when |x_i - x_j| < r_i + r_j; wall contacts are overlaps with the planes
    x = 0, x = box_x, y = 0, y = box_y (3D) and the floor (last axis = 0).
    """
    pos = np.ascontiguousarray(pos, dtype=float)
    rad = np.ascontiguousarray(rad, dtype=float)
    n, dim = pos.shape
    pairs = _count_pairs(pos, rad)
    walls = 0
    for a in range(dim - 1):
        walls += int((pos[:, a] < rad).sum()) + int((pos[:, a] > box[a] - rad).sum())
    walls += int((pos[:, dim - 1] < rad).sum())
    return {"pairs": int(pairs), "wall_contacts": walls,
            "contacts_per_particle": (2 * pairs + walls) / n,
            "pair_contacts_per_particle": 2 * pairs / n}


def _count_pairs(pos: np.ndarray, rad: np.ndarray) -> int:
    try:
        from scipy.spatial import cKDTree
    except ImportError:  # `make install` has no scipy: a small cell list in numpy
        return _count_pairs_numpy(pos, rad)
    tree = cKDTree(pos)
    rmax = float(rad.max())
    cand = tree.query_pairs(2 * rmax, output_type="ndarray")
    if len(cand) == 0:
        return 0
    d = np.linalg.norm(pos[cand[:, 0]] - pos[cand[:, 1]], axis=1)
    return int((d < rad[cand[:, 0]] + rad[cand[:, 1]]).sum())


def _count_pairs_numpy(pos: np.ndarray, rad: np.ndarray) -> int:
    cs = 2 * float(rad.max())
    cell = np.floor((pos - pos.min(axis=0)) / cs).astype(np.int64)
    dim = pos.shape[1]
    total = 0
    offsets = np.array(np.meshgrid(*[[-1, 0, 1]] * dim, indexing="ij")).reshape(dim, -1).T
    span = cell.max(axis=0) + 3
    mult = np.cumprod(np.concatenate([[1], span[:-1]]))
    key = ((cell + 1) * mult).sum(axis=1)
    order = np.argsort(key, kind="stable")
    skey = key[order]
    for off in offsets:
        nkey = ((cell + 1 + off) * mult).sum(axis=1)
        lo = np.searchsorted(skey, nkey, "left")
        hi = np.searchsorted(skey, nkey, "right")
        cnt = hi - lo
        if cnt.sum() == 0:
            continue
        i = np.repeat(np.arange(len(pos)), cnt)
        j = order[np.concatenate([np.arange(a, b) for a, b in zip(lo, hi, strict=True)])]
        keep = i < j
        i, j = i[keep], j[keep]
        d = np.linalg.norm(pos[i] - pos[j], axis=1)
        total += int((d < rad[i] + rad[j]).sum())
    return total


# --------------------------------------------------------------------------- running
def warm_up(dim: int, sort: bool = True, integrator: str = "euler",
            parallel: bool | None = None) -> float:
    """Compile (or load from cache) every kernel on a tiny world; returns the seconds."""
    t0 = time.perf_counter()
    w, _ = make_world(40, dim, sort=sort, integrator=integrator, parallel=parallel)
    w.step(50)
    w.contacts()
    w.wall_contacts()
    w.kinetic_energy()
    return time.perf_counter() - t0


def run_case(n: int, steps: int, dim: int = 3, skin: float = SKIN, sort: bool = True,
             integrator: str = "euler", parallel: bool | None = None, chunks: int = 10,
             progress: bool = True) -> dict:
    """Run one size; returns the JSON record (rates, rebuilds, contacts, energies)."""
    t0 = time.perf_counter()
    w, box = make_world(n, dim, skin=skin, sort=sort, integrator=integrator,
                        parallel=parallel)
    setup_s = time.perf_counter() - t0
    load0 = os.getloadavg()[0]
    chunk_steps = [steps // chunks + (1 if k < steps % chunks else 0) for k in range(chunks)]
    chunk_steps = [c for c in chunk_steps if c > 0]
    chunk_s = []
    chunk_reb = []
    loop = 0.0
    cpu = 0.0
    for c in chunk_steps:
        r0 = w.rebuilds
        t = time.perf_counter()
        tc = time.process_time()
        w.step(c)
        dt_c = time.perf_counter() - t
        cpu += time.process_time() - tc
        loop += dt_c
        chunk_s.append(dt_c)
        chunk_reb.append(w.rebuilds - r0)
        if progress:
            print(f"  [{dim}D N={n}] {w.steps}/{steps} steps, {loop:.1f} s, "
                  f"{w.rebuilds} rebuilds", file=sys.stderr, flush=True)
    load1 = os.getloadavg()[0]
    # contacts as the engine reports them, and the common geometric analysis
    nc = len(w.contacts().pairs)
    nwc = len(w.wall_contacts().pairs)
    geo = count_contacts(np.asarray(w.positions), np.asarray(w.radii), box)
    ke = w.kinetic_energy()
    m = np.asarray(w.masses)
    vel = np.asarray(w.velocities)
    ke_t = float(0.5 * (m * (vel**2).sum(axis=1)).sum())
    return {
        "code": "jamgym", "dim": dim, "N": n, "steps": steps, "dt": DT, "skin": skin,
        "sort": sort, "integrator": integrator, "parallel": getattr(w, "parallel", None),
        "loop_s": loop, "setup_s": setup_s,
        # process CPU time of the loop: cpu/loop well below 1 (threads=1) means this run
        # was descheduled by other work on the machine and its rate is pessimistic
        "loop_cpu_s": cpu, "cpu_fraction": cpu / loop,
        "particle_steps_per_s": n * steps / loop,
        "us_per_particle_step": 1e6 * loop / (n * steps),
        "rebuilds": int(w.rebuilds),
        "steps_per_rebuild": steps / max(int(w.rebuilds), 1),
        "pairs": nc, "wall_contacts": nwc,
        "contacts_per_particle": (2 * nc + nwc) / n,
        "pair_contacts_per_particle": 2 * nc / n,
        "geometric": geo,
        "kinetic_energy": ke, "kinetic_energy_translational": ke_t,
        "kinetic_energy_rotational": ke - ke_t,
        "max_height": float(np.asarray(w.positions)[:, dim - 1].max()),
        "chunk_steps": chunk_steps, "chunk_s": chunk_s, "chunk_rebuilds": chunk_reb,
        "loadavg_1min": [load0, load1],
    }


HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def use_jamgym(path: str | None = None, ref: str | None = None) -> str | None:
    """Make ``import jamgym`` load from ``path`` (a folder holding jamgym/) or from a
    snapshot of git ``ref`` extracted to benchmarks/out/snap_<sha>/ (others may be editing
    the working tree while a benchmark runs). Returns the folder put first on sys.path."""
    if ref:
        sha = subprocess.run(["git", "rev-parse", ref], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout.strip()
        path = os.path.join(HERE, "out", f"snap_{sha[:12]}")
        if not os.path.exists(os.path.join(path, "jamgym", "__init__.py")):
            os.makedirs(path, exist_ok=True)
            arch = subprocess.run(["git", "archive", sha, "jamgym"], cwd=ROOT,
                                  capture_output=True, check=True).stdout
            subprocess.run(["tar", "-x", "-C", path], input=arch, check=True)
    if path:
        path = os.path.abspath(path)
        if "jamgym" in sys.modules:
            raise RuntimeError("use_jamgym must run before jamgym is imported")
        sys.path.insert(0, path)
        os.environ["PYTHONPATH"] = os.pathsep.join(
            [path] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
    return path


def jamgym_source() -> dict:
    """Where jamgym was imported from, and the git state of that checkout."""
    import jamgym

    src = os.path.dirname(os.path.dirname(os.path.abspath(jamgym.__file__)))
    info = {"path": src}
    if os.path.samefile(src, ROOT):
        def git(*args):
            return subprocess.run(["git", *args], cwd=ROOT, capture_output=True,
                                  text=True).stdout.strip()

        info["commit"] = git("rev-parse", "HEAD")
        info["dirty_files"] = [ln[3:] for ln in git("status", "--porcelain",
                                                     "jamgym").splitlines()]
    return info


def compile_time(dim: int = 3) -> dict:
    """Cold- and warm-cache time of ``import jamgym`` + first small step, in subprocesses."""
    here = os.path.dirname(os.path.abspath(__file__))
    code = (
        "import time; t0 = time.perf_counter()\n"
        f"import sys; sys.path.insert(1, {here!r})\n"
        "import jamgym\n"
        "t1 = time.perf_counter()\n"
        "import granular\n"
        f"w, _ = granular.make_world(40, {dim})\n"
        "w.step(1)\n"
        "t2 = time.perf_counter()\n"
        "w.step(50); w.contacts(); w.wall_contacts()\n"
        "t3 = time.perf_counter()\n"
        "print(t1 - t0, t2 - t1, t3 - t0)\n"
    )
    out = {}
    with tempfile.TemporaryDirectory(prefix="jamgym_numba_cache_") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold", "warm"):
            t = time.perf_counter()
            # cwd = the empty cache folder, so '' on sys.path cannot shadow jamgym
            r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                               text=True, check=True, cwd=cache)
            wall = time.perf_counter() - t
            imp, first, total = (float(x) for x in r.stdout.split()[-3:])
            out[label] = {"process_s": wall, "import_s": imp, "first_step_s": first,
                          "import_plus_first_step_s": imp + first,
                          "with_reports_s": total}
    out["dim"] = dim
    out["note"] = ("subprocess with NUMBA_CACHE_DIR set to a fresh temporary directory; "
                   "'cold' compiles every kernel, 'warm' loads them from that cache")
    return out


def _parse_steps(text: str, sizes: list[int]) -> list[int]:
    vals = [int(s) for s in text.split(",") if s]
    if len(vals) == 1:
        return vals * len(sizes)
    if len(vals) != len(sizes):
        raise SystemExit(f"--steps needs 1 or {len(sizes)} values, got {text!r}")
    return vals


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="1000,10000,100000",
                    help="comma-separated particle counts (default 1000,10000,100000)")
    ap.add_argument("--steps", default=str(STEPS),
                    help="steps: one value, or one per size, e.g. 20000,20000,5000")
    ap.add_argument("--dim", type=int, default=3, choices=(2, 3))
    ap.add_argument("--threads", type=int, default=1,
                    help="numba.set_num_threads(K); World(parallel=True) if K > 1 and "
                         "World has that argument")
    ap.add_argument("--parallel", default="auto", choices=("auto", "on", "off"),
                    help="World(parallel=...): auto = on when --threads > 1; 'on' with "
                         "--threads 1 times the parallel kernels on one thread")
    ap.add_argument("--skin", type=float, default=SKIN, help="Verlet skin, m (0.5 mm)")
    ap.add_argument("--no-sort", action="store_true", help="World(sort=False)")
    ap.add_argument("--integrator", default="euler", choices=("euler", "verlet"))
    ap.add_argument("--repeats", type=int, default=1, help="runs per size (best is reported)")
    ap.add_argument("--compile-time", action="store_true",
                    help="also measure the cold/warm-cache compile time in subprocesses")
    ap.add_argument("--out", help="write the JSON here too")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    ap.add_argument("--jamgym-path", help="import jamgym from this folder (holding jamgym/)")
    ap.add_argument("--jamgym-ref", help="benchmark a snapshot of this git ref (e.g. HEAD)")
    a = ap.parse_args(argv)
    sizes = [int(s) for s in a.sizes.split(",") if s]
    steps = _parse_steps(a.steps, sizes)
    use_jamgym(a.jamgym_path, a.jamgym_ref)

    import numba

    from jamgym import World

    numba.set_num_threads(a.threads)
    has_parallel = "parallel" in inspect.signature(World).parameters
    want = {"auto": a.threads > 1, "on": True, "off": False}[a.parallel]
    parallel = want if has_parallel else None
    result: dict = {
        "benchmark": "granular peer case (shared/bench/peers/README.md)",
        "dim": a.dim, "threads": a.threads, "numba_threads": numba.get_num_threads(),
        "world_has_parallel": has_parallel, "parallel": parallel,
        "python": platform.python_version(), "numba": numba.__version__,
        "numpy": np.__version__, "machine": platform.machine(),
        "cpu_count": os.cpu_count(), "faithful_steps": STEPS,
        "jamgym": jamgym_source(),
    }
    if a.compile_time:
        result["compile"] = compile_time(a.dim)
    result["warmup_s"] = warm_up(a.dim, sort=not a.no_sort, integrator=a.integrator,
                                 parallel=parallel)
    runs = []
    for n, st in zip(sizes, steps, strict=True):
        reps = [run_case(n, st, a.dim, a.skin, not a.no_sort, a.integrator, parallel,
                         progress=not a.quiet) for _ in range(max(a.repeats, 1))]
        best = max(reps, key=lambda r: r["particle_steps_per_s"])
        best = dict(best)
        best["repeat_rates"] = [r["particle_steps_per_s"] for r in reps]
        best["reduced_steps"] = st != STEPS
        runs.append(best)
    result["runs"] = runs
    by_n = {r["N"]: r for r in runs}
    if 1000 in by_n and 100000 in by_n:
        r1, r2 = by_n[1000], by_n[100000]
        result["per_particle_cost_ratio_100k_vs_1k"] = (
            r1["particle_steps_per_s"] / r2["particle_steps_per_s"])
        result["per_particle_cost_ratio_steps"] = [r1["steps"], r2["steps"]]
    if len(runs) >= 2:
        lo, hi = runs[0], runs[-1]
        result["per_particle_cost_ratio_largest_vs_smallest"] = {
            "sizes": [lo["N"], hi["N"]],
            "ratio": lo["particle_steps_per_s"] / hi["particle_steps_per_s"]}
    emit_json(result, a.out)
    return result


def loadavg() -> str:
    """/proc/loadavg as text (1, 5, 15 min averages, runnable/total, last pid)."""
    try:
        with open("/proc/loadavg") as f:
            return f.read().strip()
    except OSError:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())


def emit_json(result: dict, out: str | None) -> None:
    """Print ``result`` as JSON and also write it to ``out`` when given."""
    text = json.dumps(result, indent=2)
    print(text)
    if out:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
