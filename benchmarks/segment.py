#!/usr/bin/env python3
"""Speed benchmark: jamming segments, and the bare core against PyElastica 1.0.

Everything runs on one core (``NUMBA_NUM_THREADS=1``, ``numba.set_num_threads(1)``); only
the stepping is timed, after a warm-up that pays the Numba compile.

1. Segments: simulated seconds per wall second of ``SegmentConfig.proposal()`` (vented),
   of the physical default ``SegmentConfig()`` and of the 3D default
   ``SegmentConfig(dim=3)`` (and, for reference, the 3D default without its mass scaling,
   vented), vented (v = 0) and jammed (v = 1 after
   a vacuum ramp over 50 ms and 50 ms of settling, both untimed; vented cases get a 50 ms
   untimed warm-up). Each case is timed over ``--duration`` simulated seconds, replayed
   from the same saved state (at least ``--repeats`` times and ``--min-wall`` wall
   seconds); reported: dt, particle count, steps/s, ns per particle-step.

2. The bare core against PyElastica 1.0 on the same 50-element cantilever: L = 0.15 m,
   r = 5 mm, E = 1 MPa, rho = 1070 kg/m^3 (the default core), clamped base, a small tip
   load F (no gravity) and a uniform viscous damping rate (1/s) on both, so that both settle
   to the static deflection. Each code runs at its own step: jamgym at its automatic
   ``Segment.dt``, PyElastica (PositionVerlet) at the largest step it runs stably, found by
   doubling from ``0.01 dx`` (PyElastica's examples' scaling) until a trial fails and
   bisecting to ``--rtol``. A trial passes when the tip stays finite and within 3 x the
   Euler-Bernoulli deflection at every check, and the final deflection is settled and within
   5 % of ``F L^3 / (3 E I)``; the step found is confirmed by a longer run. jamgym's own
   limit is found the same way (setting ``world.dt`` past its automatic bound). Timed runs
   of both codes alternate in one process; reported: wall seconds per simulated second and
   the ratio PyElastica / jamgym (target of the issue: >= 10).

usage:
    python benchmarks/segment.py --out benchmarks/out/segment.json
    python benchmarks/segment.py --skip-segments          # the cantilever only
    python benchmarks/segment.py --quick                  # short smoke run
Install the comparison code with ``pip install -e '.[bench]'`` (pyelastica==1.0.0).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import granular  # noqa: E402

# --------------------------------------------------------------------------- the rod
ROD_L = 0.15  # m
ROD_R = 5e-3  # m
ROD_E = 1.0e6  # Pa
ROD_RHO = 1070.0  # kg/m^3
ROD_ELEMENTS = 50
F_TIP = 5e-4  # N: tip deflection 1.15 mm = 0.76 % of L (linear regime)
DAMP_RATE = 24.0  # 1/s, about 2 omega_1 (omega_1 = 1.875^2 sqrt(EI / (rho A L^4)) = 12 /s)
ROD_T = 1.0  # simulated seconds of a trial / timed run (settles to ~1e-4 of the load)
CONFIRM_T = 3.0  # simulated seconds of the run confirming the largest stable step
CHECKS = 10  # tip checks per trial
BOUND_FACTOR = 3.0  # "bounded": |tip| <= 3 x the static deflection at every check
DEFL_TOL = 0.05  # final deflection within 5 % of Euler-Bernoulli
SETTLE_TOL = 0.005  # last-check change below 0.5 % of the deflection

# segments: vacuum ramp and settling before the jammed timing
RAMP_S = 0.05
RAMP_STEPS = 50
SETTLE_S = 0.05


def rod_constants() -> dict:
    """Section properties and the analytic static tip deflections of the cantilever."""
    area = math.pi * ROD_R**2
    inertia = 0.25 * math.pi * ROD_R**4
    ei = ROD_E * inertia
    dx = ROD_L / ROD_ELEMENTS
    eb = F_TIP * ROD_L**3 / (3.0 * ei)
    # PyElastica's defaults: G = E / (2 (1 + 0.5)), shear coefficient alpha_c = 27/28
    shear = F_TIP * ROD_L / (27.0 / 28.0 * ROD_E / 3.0 * area)
    # OneEndFixedBC holds the director of the first element: its half next to the base
    # node is its Voronoi domain and cannot bend, the free length is L - dx/2
    pye = F_TIP * (ROD_L - 0.5 * dx) ** 3 / (3.0 * ei) + shear
    omega1 = 1.875104**2 * math.sqrt(ei / (ROD_RHO * area * ROD_L**4))
    return {
        "length_m": ROD_L, "radius_m": ROD_R, "youngs_modulus_Pa": ROD_E,
        "density_kg_m3": ROD_RHO, "elements": ROD_ELEMENTS, "nodes": ROD_ELEMENTS + 1,
        "dx_m": dx, "EI_Nm2": ei, "EA_N": ROD_E * area, "mass_kg": ROD_RHO * area * ROD_L,
        "tip_force_N": F_TIP, "gravity": 0.0, "damping_rate_1_s": DAMP_RATE,
        "omega1_rad_s": omega1, "axial_wave_speed_m_s": math.sqrt(ROD_E / ROD_RHO),
        "deflection_euler_bernoulli_m": eb,
        "deflection_shear_term_m": shear,
        "deflection_expected_pyelastica_m": pye,
        "deflection_expected_pyelastica_note": (
            "F (L - dx/2)^3 / (3 EI) + F L / (alpha_c G A), alpha_c = 27/28, G = E/3: "
            "OneEndFixedBC fixes the first element's director, so bending starts dx/2 "
            "from the base node"),
    }


# --------------------------------------------------------------------------- adapters
class JamgymRod:
    """The bare jamgym core as the cantilever (``dt=None``: the automatic step)."""

    code = "jamgym"

    def __init__(self, dt: float | None = None) -> None:
        from jamgym.segment import Segment, SegmentConfig

        cfg = SegmentConfig(
            sleeve=False, n_core=ROD_ELEMENTS + 1, axis=(1.0, 0.0), length=ROD_L,
            core_radius=ROD_R, core_youngs_modulus=ROD_E, core_density=ROD_RHO,
            gravity=(0.0, 0.0), damping_rate=DAMP_RATE)
        self.seg = Segment(cfg)
        self.auto_dt = self.seg.dt
        self.bound = self.seg.stable_dt_bound()
        if dt is not None:
            self.seg.world.dt = dt  # may exceed the automatic bound: for the stability probe
        self.dt = self.seg.world.dt
        self.seg.set_tip_force((0.0, -F_TIP))
        self.n = self.seg.world.n

    def advance(self, duration: float) -> tuple[float, bool]:
        """Run ``duration`` s; returns (wall seconds, finite)."""
        from jamgym.world import SimulationError

        t = time.perf_counter()
        try:
            self.seg.run(duration)
        except SimulationError:
            return time.perf_counter() - t, False
        return time.perf_counter() - t, True

    def deflection(self) -> float:
        """Downward tip deflection, m."""
        return -self.seg.tip_deflection()


class ElasticaRod:
    """The same cantilever in PyElastica 1.0 (Cosserat rod, PositionVerlet)."""

    code = "pyelastica"

    def __init__(self, dt: float) -> None:
        import elastica as ea

        class Cantilever(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
            pass

        sim = Cantilever()
        rod = ea.CosseratRod.straight_rod(
            ROD_ELEMENTS, np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]),
            ROD_L, ROD_R, ROD_RHO, youngs_modulus=ROD_E)
        sim.append(rod)
        sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,),
                                 constrained_director_idx=(0,))
        # a step load like jamgym's set_tip_force (full force from the first step on)
        sim.add_forcing_to(rod).using(ea.EndpointForces, start_force=np.zeros(3),
                                      end_force=np.array([0.0, -F_TIP, 0.0]),
                                      ramp_up_time=1e-12)
        # velocity (and omega) *= exp(-rate dt) each step: the same rate as jamgym's
        # background damping -m rate v
        sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=DAMP_RATE,
                              time_step=dt)
        sim.finalize()
        self.sim = sim
        self.rod = rod
        self.stepper = ea.PositionVerlet()
        self.dt = float(dt)
        self.t = 0.0
        self.n = ROD_ELEMENTS + 1

    def advance(self, duration: float) -> tuple[float, bool]:
        n = int(round(duration / self.dt))
        step = self.stepper.step
        sim = self.sim
        dt = self.dt
        tt = self.t
        t = time.perf_counter()
        for _ in range(n):
            tt = step(sim, tt, dt)
        wall = time.perf_counter() - t
        self.t = float(tt)
        return wall, bool(np.isfinite(self.rod.position_collection).all())

    def deflection(self) -> float:
        return float(-self.rod.position_collection[1, -1])


# --------------------------------------------------------------------------- stability
def trial(make, dt: float, duration: float = ROD_T, checks: int = CHECKS) -> dict:
    """Run the loaded cantilever at ``dt``; pass when finite, bounded and settled to the
    Euler-Bernoulli deflection (see the module docstring)."""
    eb = rod_constants()["deflection_euler_bernoulli_m"]
    t0 = time.perf_counter()
    try:
        sim = make(dt)
    except ValueError as err:  # a step the code refuses outright
        return {"dt": dt, "ok": False, "reason": f"rejected: {err}"}
    build = time.perf_counter() - t0
    wall = 0.0
    prev = 0.0
    d = 0.0
    for k in range(checks):
        try:
            w, finite = sim.advance(duration / checks)
        except ValueError as err:  # e.g. jamgym's contact-step check
            return {"dt": dt, "ok": False, "reason": f"rejected: {err}"}
        wall += w
        prev, d = d, sim.deflection()
        if not finite or not math.isfinite(d):
            return {"dt": dt, "ok": False, "reason": f"non-finite at check {k + 1}",
                    "wall_s": wall, "build_s": build}
        if abs(d) > BOUND_FACTOR * eb:
            return {"dt": dt, "ok": False, "wall_s": wall, "build_s": build,
                    "reason": f"unbounded at check {k + 1}: tip {d:.4g} m = {d / eb:.3g} x "
                              "static"}
    ok = abs(d / eb - 1.0) <= DEFL_TOL and abs(d - prev) <= SETTLE_TOL * eb
    rec = {"dt": dt, "ok": ok, "deflection_m": d, "deflection_over_eb": d / eb,
           "last_check_change_over_eb": (d - prev) / eb, "wall_s": wall, "build_s": build}
    if not ok:
        rec["reason"] = "deflection off or not settled"
    return rec


def largest_stable_dt(make, dt0: float, rtol: float, grow: float = 2.0) -> dict:
    """Largest dt passing :func:`trial`: double (or halve) from ``dt0`` to bracket, then
    bisect geometrically until hi / lo <= 1 + rtol; confirm lo by a ``CONFIRM_T`` run."""
    log = []

    def ok(dt: float) -> bool:
        r = trial(make, dt)
        log.append(r)
        return r["ok"]

    lo = hi = None
    if ok(dt0):
        lo = dt0
        while hi is None and len(log) < 12:
            d = lo * grow
            if ok(d):
                lo = d
            else:
                hi = d
    else:
        hi = dt0
        while lo is None and len(log) < 12:
            d = hi / grow
            if ok(d):
                lo = d
            else:
                hi = d
    if lo is None or hi is None:
        return {"dt_stable": lo, "dt_unstable": hi, "trials": log,
                "note": "no bracket found in 12 trials"}
    while hi / lo > 1.0 + rtol:
        mid = math.sqrt(lo * hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    confirm = []
    for _ in range(3):
        r = trial(make, lo, duration=CONFIRM_T, checks=3 * CHECKS)
        confirm.append(r)
        if r["ok"]:
            break
        hi = lo
        lo = lo / (1.0 + rtol)
    return {"dt_stable": lo, "dt_unstable": hi, "bracket_ratio": hi / lo,
            "start_dt": dt0, "trials": log, "confirm": confirm,
            "confirmed": bool(confirm[-1]["ok"])}


# --------------------------------------------------------------------------- timing
def timed_rod(make, dt: float) -> dict:
    """One timed ROD_T run from rest (build untimed); wall per simulated second."""
    sim = make(dt)
    w1, f1 = sim.advance(0.9 * ROD_T)
    d1 = sim.deflection()
    w2, f2 = sim.advance(0.1 * ROD_T)
    d = sim.deflection()
    steps = int(round(0.9 * ROD_T / sim.dt)) + int(round(0.1 * ROD_T / sim.dt))
    wall = w1 + w2
    sim_s = steps * sim.dt
    return {"dt": sim.dt, "steps": steps, "sim_s": sim_s, "wall_s": wall,
            "wall_s_per_sim_s": wall / sim_s, "sim_s_per_wall_s": sim_s / wall,
            "steps_per_s": steps / wall, "us_per_step": 1e6 * wall / steps,
            "ns_per_node_step": 1e9 * wall / (steps * sim.n), "finite": f1 and f2,
            "deflection_m": d, "deflection_change_last_0.1s_m": d - d1}


def summarize(runs: list[dict]) -> dict:
    walls = [r["wall_s_per_sim_s"] for r in runs]
    best = min(runs, key=lambda r: r["wall_s_per_sim_s"])
    out = dict(best)
    out["wall_s_per_sim_s_best"] = min(walls)
    out["wall_s_per_sim_s_median"] = statistics.median(walls)
    out["wall_s_per_sim_s_runs"] = walls
    return out


def call_overhead(calls: int = 2000) -> dict:
    """Python cost of one ``Segment.step`` call: ``step(1)`` x calls vs ``step(calls)``."""
    sim = JamgymRod()
    seg = sim.seg
    seg.step(10)
    t = time.perf_counter()
    for _ in range(calls):
        seg.step(1)
    one = (time.perf_counter() - t) / calls
    t = time.perf_counter()
    seg.step(calls)
    many = (time.perf_counter() - t) / calls
    return {"us_per_step_calling_step_1": 1e6 * one, "us_per_step_in_one_call": 1e6 * many,
            "overhead_us_per_call": 1e6 * (one - many), "calls": calls}


def rod_benchmark(repeats: int, rtol: float, skip_pyelastica: bool) -> dict:
    out: dict = {"rod": rod_constants(), "loadavg_start": granular.loadavg()}
    eb = out["rod"]["deflection_euler_bernoulli_m"]
    # jamgym: automatic step, warm-up (compile / cache load), its own stability limit
    t = time.perf_counter()
    w = JamgymRod()
    w.advance(0.01)
    jg = {"dt_auto": w.auto_dt, "stable_dt_bound": w.bound,
          "dt_safety": w.seg.config.dt_safety, "nodes": w.n,
          "warmup_s": time.perf_counter() - t}
    jg["limit"] = largest_stable_dt(JamgymRod, w.auto_dt, rtol)
    jg["call_overhead"] = call_overhead()
    out["jamgym"] = jg
    pye = None
    if not skip_pyelastica:
        try:
            import elastica
        except ImportError as err:
            out["pyelastica"] = {
                "skipped": True,
                "note": f"PyElastica not importable ({err}); pip install -e '.[bench]' "
                        "(pyelastica==1.0.0)"}
        else:
            from importlib.metadata import version

            pye = {"version": version("pyelastica"), "module": elastica.__name__}
            dt0 = 0.01 * out["rod"]["dx_m"]
            t = time.perf_counter()
            e = ElasticaRod(dt0)
            e.advance(50 * dt0)
            pye["warmup_s"] = time.perf_counter() - t
            pye["dt_method"] = (
                "PositionVerlet; start dt0 = 0.01 dx (PyElastica's examples' scaling, s per "
                "m of dx); double until a trial fails, bisect geometrically to hi/lo <= "
                f"1 + {rtol:g}; trial: {ROD_T:g} s from rest under the step tip load, tip "
                f"finite and |tip| <= {BOUND_FACTOR:g} x EB at {CHECKS} checks, final tip "
                f"within {100 * DEFL_TOL:g} % of EB and settled; confirmed by a "
                f"{CONFIRM_T:g} s run")
            pye["limit"] = largest_stable_dt(ElasticaRod, dt0, rtol)
            out["pyelastica"] = pye
    else:
        out["pyelastica"] = {"skipped": True, "note": "--skip-pyelastica"}
    jg_lim = jg["limit"].get("dt_stable")
    pye_dt = pye["limit"].get("dt_stable") if pye else None
    # timed runs, alternating the codes in this process
    runs: dict[str, list[dict]] = {"jamgym_auto_dt": [], "jamgym_limit_dt": [],
                                   "pyelastica": []}
    loads = [granular.loadavg()]
    for _ in range(max(repeats, 1)):
        runs["jamgym_auto_dt"].append(timed_rod(JamgymRod, None))
        if pye_dt:
            runs["pyelastica"].append(timed_rod(ElasticaRod, pye_dt))
        if jg_lim:
            runs["jamgym_limit_dt"].append(timed_rod(JamgymRod, jg_lim))
        loads.append(granular.loadavg())
    timing = {k: summarize(v) for k, v in runs.items() if v}
    timing["loadavg"] = loads
    out["timing"] = timing
    dj = timing["jamgym_auto_dt"]["deflection_m"]
    agree = {"euler_bernoulli_m": eb, "jamgym_m": dj, "jamgym_over_eb": dj / eb,
             "expected_pyelastica_m": out["rod"]["deflection_expected_pyelastica_m"]}
    if "pyelastica" in timing:
        dp = timing["pyelastica"]["deflection_m"]
        agree.update(pyelastica_m=dp, pyelastica_over_eb=dp / eb,
                     pyelastica_over_expected=dp / agree["expected_pyelastica_m"],
                     jamgym_over_pyelastica=dj / dp)
        pw = timing["pyelastica"]["wall_s_per_sim_s_best"]
        ja = timing["jamgym_auto_dt"]["wall_s_per_sim_s_best"]
        ratios = {
            "pyelastica_over_jamgym_auto_dt": pw / ja,
            "pyelastica_over_jamgym_auto_dt_median": (
                timing["pyelastica"]["wall_s_per_sim_s_median"]
                / timing["jamgym_auto_dt"]["wall_s_per_sim_s_median"]),
            "per_step_cost_ratio": (timing["pyelastica"]["us_per_step"]
                                    / timing["jamgym_auto_dt"]["us_per_step"]),
            "step_size_ratio_pyelastica_over_jamgym_auto": pye_dt / jg["dt_auto"],
            "target": 10.0,
        }
        if "jamgym_limit_dt" in timing:
            ratios["pyelastica_over_jamgym_at_its_limit_dt"] = (
                pw / timing["jamgym_limit_dt"]["wall_s_per_sim_s_best"])
            ratios["pyelastica_over_jamgym_at_its_limit_dt_median"] = (
                timing["pyelastica"]["wall_s_per_sim_s_median"]
                / timing["jamgym_limit_dt"]["wall_s_per_sim_s_median"])
        ratios["note"] = ("best = fastest of the alternating runs of each code; median the "
                          "median run; PyElastica at its largest stable dt, jamgym at its "
                          "automatic dt (headline) and at its own largest stable dt")
        ratios["meets_target_at_auto_dt"] = ratios["pyelastica_over_jamgym_auto_dt"] >= 10.0
        out["ratio"] = ratios
    out["deflection_agreement"] = agree
    out["issue_reference_not_measured_here"] = (
        "issue text: PyElastica 0.12 s wall per simulated second, MuJoCo flexcomp rod 0.17 s "
        "at dt = 1e-3 (measured elsewhere on this machine class)")
    out["loadavg_end"] = granular.loadavg()
    return out


# --------------------------------------------------------------------------- segments
def segment_case(name: str, cfg, vacuum: float, duration: float, repeats: int,
                 min_wall: float, max_chunks: int, seed: int = 0) -> dict:
    """Build (untimed), warm up / ramp the vacuum (untimed), then time chunks."""
    from jamgym.segment import Segment

    load0 = granular.loadavg()
    t = time.perf_counter()
    seg = Segment(cfg, seed=seed)
    build_s = time.perf_counter() - t
    w = seg.world
    t = time.perf_counter()
    if vacuum > 0:
        for k in range(RAMP_STEPS):
            seg.set_vacuum(vacuum * (k + 1) / RAMP_STEPS)
            seg.run(RAMP_S / RAMP_STEPS)
    seg.run(SETTLE_S)
    prep_s = time.perf_counter() - t
    nsteps = int(round(duration / seg.dt))
    t_start = seg.time
    # every chunk replays the same interval from the same state (bit for bit): the
    # proposal's beads (no membrane) fall freely, so later intervals would cost more
    state = seg.get_state()
    chunk_s = []
    reb0 = w.rebuilds
    while len(chunk_s) < max(repeats, 1) or (sum(chunk_s) < min_wall
                                              and len(chunk_s) < max_chunks):
        seg.set_state(state)
        t = time.perf_counter()
        seg.step(nsteps)
        chunk_s.append(time.perf_counter() - t)
    wall = sum(chunk_s)
    steps = nsteps * len(chunk_s)
    sim_s = steps * seg.dt
    n = w.n
    rates = [nsteps * seg.dt / c for c in chunk_s]
    rec = {
        "case": name, "dim": cfg.dim, "mass_scaling": cfg.mass_scaling, "vacuum": vacuum,
        "jamming_model": cfg.jamming_model,
        "dt": seg.dt, "stable_dt_bound": seg.stable_dt_bound(), "dt_safety": cfg.dt_safety,
        "n_particles": n, "n_free": int((~w.fixed).sum()), "n_core": len(seg.parts.core),
        "n_beads": len(seg.parts.beads), "n_membrane": len(seg.parts.membrane),
        "build_s": build_s,
        "prep_s": prep_s,
        "prep": (f"vacuum ramp 0 -> {vacuum:g} over {RAMP_S * 1e3:g} ms, then "
                 f"{SETTLE_S * 1e3:g} ms settling" if vacuum > 0 else
                 f"{SETTLE_S * 1e3:g} ms warm-up run"),
        "timed_interval_s": [t_start, t_start + nsteps * seg.dt],
        "chunk_sim_s": nsteps * seg.dt, "chunks": len(chunk_s), "steps": steps,
        "sim_s": sim_s, "wall_s": wall,
        "sim_s_per_wall_s": sim_s / wall, "wall_s_per_sim_s": wall / sim_s,
        "sim_s_per_wall_s_best_chunk": max(rates),
        "sim_s_per_wall_s_median_chunk": statistics.median(rates),
        "steps_per_s": steps / wall, "ns_per_particle_step": 1e9 * wall / (n * steps),
        "rebuilds_per_chunk": (w.rebuilds - reb0) / len(chunk_s),
        "tip_deflection_m": seg.tip_deflection(),
        "loadavg": [load0, granular.loadavg()],
    }
    if len(seg.parts.beads):
        ov = seg.bead_overlaps()
        rec["max_bead_overlap_over_r"] = float(ov.max()) if len(ov) else 0.0
    return rec


def segment_benchmark(duration: float, repeats: int, min_wall: float,
                      max_chunks: int, only: list[str] | None = None) -> list[dict]:
    from jamgym.segment import SegmentConfig

    cases = [("proposal", SegmentConfig.proposal(), 0.0),
             ("default_vented", SegmentConfig(), 0.0),
             ("default_jammed", SegmentConfig(), 1.0),
             ("default3d_vented", SegmentConfig(dim=3), 0.0),
             ("default3d_jammed", SegmentConfig(dim=3), 1.0),
             ("default3d_vented_unscaled", SegmentConfig(dim=3, mass_scaling=1.0), 0.0)]
    if only:
        unknown = set(only) - {c[0] for c in cases}
        if unknown:
            raise SystemExit(f"--cases: unknown {sorted(unknown)}; valid: "
                             + ", ".join(c[0] for c in cases))
        cases = [c for c in cases if c[0] in only]
    out = []
    for name, cfg, v in cases:
        print(f"  segment {name} ...", file=sys.stderr, flush=True)
        out.append(segment_case(name, cfg, v, duration, repeats, min_wall, max_chunks))
    return out


# --------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=0.2,
                    help="simulated seconds per timed segment chunk (default 0.2)")
    ap.add_argument("--repeats", type=int, default=3, help="timed segment chunks at least")
    ap.add_argument("--rod-repeats", type=int, default=5,
                    help="timed cantilever runs per code, alternating (default 5)")
    ap.add_argument("--min-wall", type=float, default=2.0,
                    help="keep timing a segment case until this many wall seconds (2)")
    ap.add_argument("--max-chunks", type=int, default=50, help="cap on segment chunks (50)")
    ap.add_argument("--rtol", type=float, default=0.02,
                    help="relative bracket of the largest stable step (0.02)")
    ap.add_argument("--skip-segments", action="store_true")
    ap.add_argument("--cases", help="comma list of segment cases (default: all): proposal, "
                    "default_vented, default_jammed, default3d_vented, default3d_jammed, "
                    "default3d_vented_unscaled")
    ap.add_argument("--skip-rod", action="store_true")
    ap.add_argument("--skip-pyelastica", action="store_true")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: 0.02 s chunks, 1 repeat, rtol 0.2")
    ap.add_argument("--out", help="write the JSON here too")
    ap.add_argument("--jamgym-path", help="import jamgym from this folder (holding jamgym/)")
    ap.add_argument("--jamgym-ref", help="benchmark a snapshot of this git ref (e.g. HEAD)")
    a = ap.parse_args(argv)
    if a.quick:
        a.duration, a.repeats, a.rod_repeats, a.min_wall, a.rtol = 0.02, 1, 1, 0.0, 0.2
    granular.use_jamgym(a.jamgym_path, a.jamgym_ref)
    os.environ["NUMBA_NUM_THREADS"] = "1"  # before Numba is imported (jamgym, PyElastica)

    import numba

    numba.set_num_threads(1)
    result: dict = {
        "benchmark": "jamming segments; bare core vs PyElastica 1.0 (50-element cantilever)",
        "threads": 1, "numba_threads": numba.get_num_threads(),
        "python": platform.python_version(), "numba": numba.__version__,
        "numpy": np.__version__, "machine": platform.machine(),
        "cpu_count": os.cpu_count(), "jamgym": granular.jamgym_source(),
        "argv": sys.argv[1:] if argv is None else list(argv),
        "loadavg_start": granular.loadavg(),
    }
    if not a.skip_segments:
        result["segments"] = segment_benchmark(
            a.duration, a.repeats, a.min_wall, a.max_chunks,
            a.cases.split(",") if a.cases else None)
    if not a.skip_rod:
        print("  cantilever ...", file=sys.stderr, flush=True)
        result["cantilever"] = rod_benchmark(a.rod_repeats, a.rtol, a.skip_pyelastica)
    result["loadavg_end"] = granular.loadavg()
    granular.emit_json(result, a.out)
    return result


if __name__ == "__main__":
    main()
