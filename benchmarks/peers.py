#!/usr/bin/env python3
"""jamgym vs LIGGGHTS vs LAMMPS on the granular peer case, in one command (`make bench-peers`).

Installs the Debian packages ``liggghts`` and ``lammps`` when their binaries are missing
(apt-get, needs root), copies ../shared/bench/peers/ (gen_config.py, in.liggghts,
in.lammps) into the git-ignored work folder benchmarks/peers_run/, generates the configs
there, then for every size runs jamgym (benchmarks/granular.py), LIGGGHTS and LAMMPS one
after the other, each on one core (OMP_NUM_THREADS=1, NUMBA_NUM_THREADS=1, serial runs).

Rates are ``N * steps / loop seconds``: for the peers the ``Loop time of`` line of the log
(setup and the final dump excluded), for jamgym the timed stepping only. The mean contacts
per particle of every code are computed by the same geometric analysis from the final
positions (peers: the final dumps) and also taken from the peers' thermo (c_zavg, pair
contacts only), so one can check they simulate the same thing.

usage:
    python benchmarks/peers.py                          # N = 1000, 10000, 20000 steps
    python benchmarks/peers.py --sizes 1000,10000,100000 --repeats 3 --out peers.json
    python benchmarks/peers.py --codes liggghts,lammps --sizes 100000
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
import granular  # noqa: E402

SHARED_DEFAULT = os.path.normpath(os.path.join(ROOT, "..", "shared", "bench", "peers"))
WORK_DEFAULT = os.path.join(HERE, "peers_run")
SHARED_FILES = ("gen_config.py", "in.liggghts", "in.lammps", "README.md")


# --------------------------------------------------------------------------- set-up
def find_binary(names: tuple[str, ...]) -> str | None:
    for nm in names:
        p = shutil.which(nm)
        if p:
            return p
    return None


LIGGGHTS_NAMES = ("liggghts", "lmp_liggghts")
LAMMPS_NAMES = ("lmp", "lmp_serial", "lammps")


def ensure_peers(install: bool) -> dict:
    """Paths of the peer binaries; apt-get installs the packages when one is missing."""
    found = {"liggghts": find_binary(LIGGGHTS_NAMES), "lammps": find_binary(LAMMPS_NAMES)}
    missing = [k for k, v in found.items() if v is None]
    if missing and install:
        if os.geteuid() != 0:
            raise SystemExit(f"peers missing ({', '.join(missing)}) and not root: run "
                             "'apt-get install -y liggghts lammps' first")
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        print(f"installing {' '.join(missing)} with apt-get ...", file=sys.stderr, flush=True)
        subprocess.run(["apt-get", "update", "-q"], check=True, env=env)
        subprocess.run(["apt-get", "install", "-y", "-q", *missing], check=True, env=env)
        found = {"liggghts": find_binary(LIGGGHTS_NAMES), "lammps": find_binary(LAMMPS_NAMES)}
    return found


def prepare_work(shared: str, work: str, sizes: list[int]) -> None:
    """Copy the shared case into ``work`` and generate configs/data_<N>.lmp there."""
    os.makedirs(work, exist_ok=True)
    for fn in SHARED_FILES:
        src = os.path.join(shared, fn)
        if os.path.exists(src):
            shutil.copyfile(src, os.path.join(work, fn))
    for d in ("configs", "results", os.path.join("results", "logs"), "run"):
        os.makedirs(os.path.join(work, d), exist_ok=True)
    if not all(os.path.exists(os.path.join(work, "configs", f"data_{n}.lmp")) for n in sizes):
        subprocess.run([sys.executable, "gen_config.py"], cwd=work, check=True,
                       stdout=subprocess.DEVNULL)
    for n in sizes:
        if not os.path.exists(os.path.join(work, "configs", f"data_{n}.lmp")):
            raise SystemExit(f"gen_config.py wrote no configs/data_{n}.lmp (it only knows "
                             f"{sorted(granular.SIZES_3D)})")


# --------------------------------------------------------------------------- parsing
LOOP_RE = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+)")


def parse_log(path: str) -> dict:
    """Loop time and the last thermo row (Step Atoms KinEng c_rke c_zavg) of a log."""
    text = open(path, errors="replace").read()
    m = LOOP_RE.findall(text)
    if not m:
        raise RuntimeError(f"no 'Loop time of' line in {path}")
    loop, procs, steps, atoms = m[-1]
    out = {"loop_s": float(loop), "procs": int(procs), "steps": int(steps),
           "atoms": int(atoms)}
    lines = text.splitlines()
    header = None
    last = None
    for k, ln in enumerate(lines):
        tok = ln.split()
        if tok and tok[0] == "Step":
            header = tok
            for ln2 in lines[k + 1:]:
                t2 = ln2.split()
                if not t2 or not re.match(r"^-?\d", t2[0]) or len(t2) != len(header):
                    break
                last = t2
    if header and last:
        row = dict(zip(header, (float(x) for x in last), strict=True))
        out["thermo_final"] = row
        ke = row.get("KinEng")
        rke = row.get("c_rke", row.get("rke"))  # LIGGGHTS prints compute names bare
        out["kinetic_energy_translational"] = ke
        out["kinetic_energy_rotational"] = rke
        if ke is not None and rke is not None:
            out["kinetic_energy"] = ke + rke
        out["thermo_pair_contacts_per_particle"] = row.get("c_zavg", row.get("zavg"))
    # timing breakdown: LAMMPS "Pair | min | avg | ...", LIGGGHTS "Pair  time (%) = t (p)"
    brk = {}
    for key, alts in (("pair", ("Pair",)), ("neigh", ("Neigh",)), ("comm", ("Comm",)),
                      ("output", ("Output", "Outpt")), ("modify", ("Modify",)),
                      ("other", ("Other",))):
        for nm in alts:
            v = re.findall(rf"^{nm}\s*\|\s*([0-9.eE+-]+)\s*\|\s*([0-9.eE+-]+)", text, re.M)
            if v:
                brk[key] = float(v[-1][1])
                break
            v = re.findall(rf"^{nm}\s+time \(%\) = ([0-9.eE+-]+)", text, re.M)
            if v:
                brk[key] = float(v[-1])
                break
            v = re.findall(rf"^{nm}\s*\|\s*\|\s*([0-9.eE+-]+)", text, re.M)  # LAMMPS Other
            if v:
                brk[key] = float(v[-1])
                break
    if brk:
        out["breakdown_s"] = brk
    nb = re.findall(r"Neighbor list builds\s*=\s*(\d+)", text)
    if nb:
        out["rebuilds"] = int(nb[-1])
    return out


def read_dump(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(positions, radii) from a write_dump custom file with columns id radius x y z ..."""
    with open(path) as f:
        lines = f.readlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS"))
    cols = lines[k].split()[2:]
    data = np.loadtxt(lines[k + 1:], ndmin=2)
    ix = cols.index
    order = np.argsort(data[:, ix("id")])
    data = data[order]
    return data[:, [ix("x"), ix("y"), ix("z")]], data[:, ix("radius")]


# --------------------------------------------------------------------------- running
def one_core_env() -> dict:
    return dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1",
                OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")


def run_peer(code: str, binary: str, work: str, n: int, steps: int, tag: str) -> dict:
    inp = "../in.liggghts" if code == "liggghts" else "../in.lammps"
    log = os.path.join("..", "results", "logs", f"log.{code}_{n}_{tag}")
    cmd = [binary, "-in", inp, "-var", "N", str(n), "-var", "steps", str(steps),
           "-var", "tag", tag, "-log", log, "-nocite", "-screen", "none"]
    run_dir = os.path.join(work, "run")
    load0 = os.getloadavg()[0]
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=run_dir, env=one_core_env(), capture_output=True, text=True)
    wall = time.perf_counter() - t
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    if r.returncode != 0:
        raise RuntimeError(f"{code} N={n} failed ({r.returncode}): {r.stderr[-2000:]}\n"
                           f"see {os.path.join(run_dir, log)}")
    rec = parse_log(os.path.join(run_dir, log))
    # whole-process CPU / wall (set-up and dump included): well below 1 = descheduled
    rec.update(code=code, N=n, wall_s=wall, process_cpu_s=cpu, cpu_fraction=cpu / wall,
               log=os.path.normpath(os.path.join(run_dir, log)),
               command=" ".join(cmd), loadavg_1min=[load0, os.getloadavg()[0]])
    rec["particle_steps_per_s"] = n * rec["steps"] / rec["loop_s"]
    dump = os.path.join(work, "results", f"final_{code}_{n}_{tag}.dump")
    if os.path.exists(dump):
        pos, rad = read_dump(dump)
        _, box = granular.lattice(n, 3)
        rec["geometric"] = granular.count_contacts(pos, rad, box)
        rec["contacts_per_particle"] = rec["geometric"]["contacts_per_particle"]
        rec["pair_contacts_per_particle"] = rec["geometric"]["pair_contacts_per_particle"]
        rec["max_height"] = float(pos[:, 2].max())
    return rec


def run_jamgym(work: str, n: int, steps: int, tag: str, extra: list[str]) -> dict:
    out = os.path.join(work, "results", f"jamgym_{n}_{tag}.json")
    cmd = [sys.executable, os.path.join(HERE, "granular.py"), "--sizes", str(n), "--steps",
           str(steps), "--threads", "1", "--quiet", "--out", out, *extra]
    load0 = os.getloadavg()[0]
    t = time.perf_counter()
    subprocess.run(cmd, env=one_core_env(), check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    with open(out) as f:
        res = json.load(f)
    rec = res["runs"][0]
    rec.update(wall_s=wall, warmup_s=res["warmup_s"], command=" ".join(cmd),
               jamgym_source=res.get("jamgym"),
               loadavg_1min=[load0, os.getloadavg()[0]])
    return rec


def summary(recs: list[dict]) -> dict:
    rates = [r["particle_steps_per_s"] for r in recs]
    best = max(recs, key=lambda r: r["particle_steps_per_s"])
    keep = ("loop_s", "steps", "rebuilds", "contacts_per_particle",
            "pair_contacts_per_particle", "thermo_pair_contacts_per_particle",
            "kinetic_energy", "kinetic_energy_translational", "kinetic_energy_rotational",
            "max_height", "breakdown_s", "log", "jamgym_source")
    s = {"particle_steps_per_s": best["particle_steps_per_s"],
         "median_particle_steps_per_s": float(np.median(rates)),
         "repeat_rates": rates,
         "repeat_cpu_fractions": [r.get("cpu_fraction") for r in recs]}
    s.update({k: best[k] for k in keep if k in best})
    return s


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="1000,10000", help="comma list (gen_config sizes)")
    ap.add_argument("--steps", default=str(granular.STEPS),
                    help="steps: one value or one per size")
    ap.add_argument("--codes", default="jamgym,liggghts,lammps")
    ap.add_argument("--repeats", type=int, default=1, help="runs per code and size")
    ap.add_argument("--shared", default=SHARED_DEFAULT, help="the shared peers folder")
    ap.add_argument("--work", default=WORK_DEFAULT, help="writable work folder")
    ap.add_argument("--no-install", action="store_true", help="never call apt-get")
    ap.add_argument("--jamgym-args", default="",
                    help="extra granular.py arguments, e.g. '--no-sort'")
    ap.add_argument("--jamgym-ref", help="benchmark a git snapshot of jamgym (e.g. HEAD), "
                    "not the working tree")
    ap.add_argument("--out", help="write the JSON here too")
    a = ap.parse_args(argv)
    if a.jamgym_ref:
        a.jamgym_args = f"{a.jamgym_args} --jamgym-ref {a.jamgym_ref}"
    sizes = [int(s) for s in a.sizes.split(",") if s]
    steps = granular._parse_steps(a.steps, sizes)
    codes = [c for c in a.codes.split(",") if c]
    peers = ensure_peers(install=not a.no_install) if set(codes) - {"jamgym"} else {}
    for c in codes:
        if c != "jamgym" and not peers.get(c):
            raise SystemExit(f"no {c} binary found")
    prepare_work(a.shared, a.work, sizes)
    result: dict = {"benchmark": "granular peer case, one core each, run sequentially",
                    "binaries": peers, "work": a.work, "cpu_count": os.cpu_count(),
                    "by_size": {}}
    for n, st in zip(sizes, steps, strict=True):
        recs: dict[str, list[dict]] = {c: [] for c in codes}
        for rep in range(max(a.repeats, 1)):
            for c in codes:
                tag = f"r{rep}"
                print(f"[peers] N={n} steps={st} {c} repeat {rep} ...", file=sys.stderr,
                      flush=True)
                if c == "jamgym":
                    rec = run_jamgym(a.work, n, st, tag, a.jamgym_args.split())
                else:
                    rec = run_peer(c, peers[c], a.work, n, st, tag)
                print(f"[peers]   {rec['particle_steps_per_s']:.3e} particle-steps/s "
                      f"(loop {rec['loop_s']:.2f} s)", file=sys.stderr, flush=True)
                recs[c].append(rec)
        entry = {"N": n, "steps": st, "reduced_steps": st != granular.STEPS}
        for c in codes:
            entry[c] = summary(recs[c])
        if "jamgym" in codes:
            for c in codes:
                if c != "jamgym":
                    entry[f"ratio_jamgym_over_{c}"] = (entry["jamgym"]["particle_steps_per_s"]
                                                       / entry[c]["particle_steps_per_s"])
                    entry[f"median_ratio_jamgym_over_{c}"] = (
                        entry["jamgym"]["median_particle_steps_per_s"]
                        / entry[c]["median_particle_steps_per_s"])
        result["by_size"][str(n)] = entry
    granular.emit_json(result, a.out)
    return result


if __name__ == "__main__":
    main()
