"""Sweeps (:mod:`jamgym.sweep`): grids, the stiffness measurement against Euler-Bernoulli,
the cache and resume, failure isolation, the local and Ray backends, plots, and the
Pareto search (:mod:`jamgym.optimize`)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from jamgym import Segment, SegmentConfig
from jamgym.measure import settle, steady_deflection, unbalanced_force
from jamgym.optimize import Dimension, optimize, pareto_front
from jamgym.sweep import Cache, grid, make_tasks, parse_param, read_points, read_table, run_sweep
from jamgym.sweep_plots import plot_sweep, ratios

BARE = SegmentConfig(sleeve=False, axis=(1.0, 0.0), gravity=(0.0, 0.0))
FAKE = "sweep_helpers:fake"


def _calls(path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


# ---------------------------------------------------------------------- grids
def test_parse_param_forms():
    assert parse_param("vacuum=0:1:5") == ("vacuum", (0.0, 0.25, 0.5, 0.75, 1.0))
    assert parse_param("bead_radius=2e-3:4e-3:3") == ("bead_radius", (2e-3, 3e-3, 4e-3))
    assert parse_param("n_core=11,21") == ("n_core", (11, 21))
    assert parse_param("sleeve=false") == ("sleeve", (False,))
    assert parse_param("friction = 0.3") == ("friction", (0.3,))


@pytest.mark.parametrize("text, match", [
    ("vacuum", "name=lo:hi:n"),
    ("vacuum=0:1", "lo:hi:n"),
    ("vacuum=0:1:0", "n=0 must be >= 1"),
    ("bead_size=1,2", "'bead_size' is not 'vacuum' or a scalar SegmentConfig field"),
    ("axis=1,0", "'axis' is not"),
    ("n_core=10.5", "n_core=.* must be an integer"),
    ("friction=high", "friction='high' is not a number"),
])
def test_parse_param_errors_name_the_parameter(text, match):
    with pytest.raises(ValueError, match=match):
        parse_param(text)


def test_grid_is_the_cartesian_product_first_slowest():
    g = grid([("friction", (0.1, 0.2)), ("vacuum", (0.0, 0.5, 1.0))])
    assert len(g) == 6
    assert g[0] == {"friction": 0.1, "vacuum": 0.0}
    assert g[2] == {"friction": 0.1, "vacuum": 1.0}
    assert g[3] == {"friction": 0.2, "vacuum": 0.0}
    with pytest.raises(ValueError, match="repeat"):
        grid([("vacuum", (0,)), ("vacuum", (1,))])


def test_points_file_csv_and_json(tmp_path):
    (tmp_path / "p.csv").write_text("bead_radius,vacuum\n2e-3,0\n2.5e-3,1\n")
    (tmp_path / "p.json").write_text(json.dumps([{"bead_radius": 2e-3, "vacuum": 0},
                                                 {"bead_radius": 2.5e-3, "vacuum": 1}]))
    want = [{"bead_radius": 2e-3, "vacuum": 0.0}, {"bead_radius": 2.5e-3, "vacuum": 1.0}]
    assert read_points(tmp_path / "p.csv") == want
    assert read_points(tmp_path / "p.json") == want


def test_cache_key_depends_on_everything_the_result_depends_on():
    def key(points=({"vacuum": 1.0},), seed=0, kw=None, base=None):
        return make_tasks(list(points), (seed,), measure_kw=kw, base=base)[0].key

    k = key()
    assert key() == k
    assert key(seed=1) != k
    assert key(points=({"vacuum": 0.5},)) != k
    assert key(kw={"load": 0.01}) != k
    assert key(points=({"friction": 0.3, "vacuum": 1.0},)) != k
    # the key is of the resolved design: the same design reached two ways shares it
    assert key(points=({"friction": 0.3, "vacuum": 1.0},)) == \
        key(base=SegmentConfig(friction=0.3))
    assert key(points=({"friction": 0.4, "vacuum": 1.0},)) == k  # 0.4 is the default


def test_invalid_point_is_a_failed_row_naming_the_field():
    res = run_sweep([{"sleeve_thickness": 1e-3, "vacuum": 1.0}, {"vacuum": 2.0}],
                    backend="serial", progress=False)
    assert [r["status"] for r in res.rows] == ["failed", "failed"]
    assert "sleeve_thickness=0.001 must be at least one bead diameter" in res.rows[0]["error"]
    assert "vacuum=2.0 out of range [0, 1]" in res.rows[1]["error"]
    assert res.computed == 0 and res.failed == 2


# ---------------------------------------------------------------------- physics
@pytest.mark.slow
def test_sweep_stiffness_of_the_bare_core_is_3EI_over_L3(tmp_path):
    pts = grid([("core_youngs_modulus", (0.5e6, 2e6)), ("length", (0.12, 0.15)),
                ("vacuum", (0.0,))])
    res = run_sweep(pts, (0,), base=BARE, measure_kw={"load": 1e-3}, backend="local",
                    workers=2, out=tmp_path, progress=False)
    assert res.failed == 0 and len(res.rows) == 4
    for r in res.rows:
        cfg = BARE.with_(core_youngs_modulus=r["core_youngs_modulus"], length=r["length"])
        k_theory = 3.0 * cfg.EI / cfg.length**3
        assert r["converged"]
        assert r["stiffness"] == pytest.approx(k_theory, rel=0.02), r
        assert r["stiffness_err"] < 0.01 * r["stiffness"]


def test_steady_deflection_of_the_bare_core_is_FL3_over_3EI():
    f = 1e-3
    res = steady_deflection(BARE, 0.0, tip_force=f)
    assert res.converged
    assert res.deflection == pytest.approx(f * BARE.length**3 / (3 * BARE.EI), rel=0.02)
    assert abs(res.axial) < 0.01 * res.deflection  # small deflection: negligible shortening
    # a payload on a horizontal core under gravity deflects it by m g L^3 / (3 E I) (down,
    # opposite the left normal (0, 1) of the axis); a light core, so that its own weight
    # leaves it straight (q L^3 / E I = 0.05)
    cfg = BARE.with_(gravity=(0.0, -9.81), core_density=10.0)
    m = 1e-4
    res = steady_deflection(cfg, 0.0, tip_force=0.0, payload=m)
    assert res.deflection == pytest.approx(-m * 9.81 * cfg.length**3 / (3 * cfg.EI), rel=0.02)


def test_equilibrium_criterion_is_checked():
    seg = Segment(BARE.with_(damping_rate=20.0))
    assert unbalanced_force(seg) == 0.0  # straight, unloaded: nothing to balance
    f = 1e-3
    d_eb = f * BARE.length**3 / (3 * BARE.EI)  # Euler-Bernoulli static tip deflection
    e_el = 0.5 * f * d_eb  # elastic energy at equilibrium

    def kinetic() -> float:  # by hand from the particles, not the criterion's own ratio
        w = seg.world
        return 0.5 * float(np.sum(w.masses[:, None] * w.velocities**2))

    seg.set_tip_force(f * seg.normal)  # a sudden load: the core rings
    early = settle(seg, 0.0, max_settle=0.15)
    assert not early.converged
    # rightly refused: the tip is still far from the analytic equilibrium (measured: 0.60
    # of it) and the core still carries kinetic energy (0.11 of the elastic energy)
    assert abs(seg.tip_deflection() / d_eb - 1.0) > 0.1
    assert kinetic() > 1e-2 * e_el
    late = settle(seg, 0.0)
    assert late.converged
    # rightly accepted: at rest (4e-11 of the elastic energy) on the analytic deflection
    assert kinetic() < 1e-3 * e_el
    assert seg.tip_deflection() == pytest.approx(d_eb, rel=0.02)
    assert late.mean == pytest.approx(d_eb, rel=0.02)


# ---------------------------------------------------------------------- cache, resume
def test_cache_and_resume(tmp_path):
    log = tmp_path / "calls.txt"
    kw = {"log": str(log)}
    pts = grid([("friction", (0.1, 0.2, 0.3)), ("vacuum", (0.0, 1.0))])
    out = tmp_path / "sweep"
    first = run_sweep(pts[:2], (0, 1), measure=FAKE, measure_kw=kw, out=out,
                      backend="serial", progress=False)
    assert first.computed == 4 and first.cached == 0 and len(_calls(log)) == 4
    assert len(Cache(out / "cache")) == 4
    # more points and seeds: only the new tasks run; the old ones come from the cache
    full = run_sweep(pts, (0, 1, 2), measure=FAKE, measure_kw=kw, out=out,
                     backend="serial", progress=False)
    assert full.cached == 4 and full.computed == 18 - 4 and len(_calls(log)) == 18
    assert [r["cached"] for r in full.rows[:2]] == [True, True]
    for r in full.rows:
        assert r["value"] == pytest.approx(10 * r["friction"] + r["vacuum"] + r["seed"] / 100)
    table = read_table(out / "results.csv")
    assert len(table) == 18
    assert [t["value"] for t in table] == [r["value"] for r in full.rows]
    # the same sweep again computes nothing
    again = run_sweep(pts, (0, 1, 2), measure=FAKE, measure_kw=kw, out=out,
                      backend="serial", progress=False)
    assert again.computed == 0 and again.cached == 18 and len(_calls(log)) == 18
    assert [r["value"] for r in again.rows] == [r["value"] for r in full.rows]


def test_interrupted_sweep_resumes_without_recomputing(tmp_path):
    log = tmp_path / "calls.txt"
    flag = tmp_path / "ctrl-c"
    flag.touch()
    kw = {"log": str(log), "interrupt_at": 0.3, "interrupt_flag": str(flag)}
    pts = grid([("friction", (0.1, 0.2, 0.3, 0.5))])
    out = tmp_path / "sweep"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(pts, (0,), measure=FAKE, measure_kw=kw, out=out, backend="serial",
                  progress=False)
    done = read_table(out / "results.csv")  # what was finished is on disk
    assert [r["friction"] for r in done] == [0.1, 0.2]
    assert len(_calls(log)) == 3
    flag.unlink()
    res = run_sweep(pts, (0,), measure=FAKE, measure_kw=kw, out=out, backend="serial",
                    progress=False)
    assert res.complete and res.cached == 2 and res.computed == 2
    assert _calls(log)[3:] == ["0.3 1.0 0", "0.5 1.0 0"]  # only the unfinished points ran
    assert [r["value"] for r in res.rows] == pytest.approx([2.0, 3.0, 4.0, 6.0])


# ---------------------------------------------------------------------- failures
@pytest.mark.slow
def test_failures_are_isolated_and_recorded(tmp_path):
    log = tmp_path / "calls.txt"
    kw = {"log": str(log), "crash_at": 0.2, "raise_at": 0.3}
    pts = grid([("friction", (0.1, 0.2, 0.3, 0.5, 0.6))]) + [{"sleeve_thickness": 1e-3}]
    out = tmp_path / "sweep"
    res = run_sweep(pts, (0,), measure=FAKE, measure_kw=kw, out=out, backend="local",
                    workers=2, progress=False)
    assert res.complete
    by = {r.get("friction"): r for r in res.rows}
    status = [r["status"] for r in res.rows]
    assert status == ["ok", "failed", "failed", "ok", "ok", "failed"]
    assert by[0.2]["error"].startswith("worker process died")
    assert by[0.3]["error"] == "RuntimeError: measurement failed at friction=0.3"
    assert "sleeve_thickness" in res.rows[-1]["error"]
    for f in (0.1, 0.5, 0.6):
        assert by[f]["value"] == pytest.approx(10 * f + 1.0)  # vacuum 1 by default
    assert res.failed == 3
    table = read_table(out / "results.csv")
    assert [t["status"] for t in table] == status
    # rerun: the successes and the measurement's own error come from the cache; the task
    # whose worker died is tried again (and dies again)
    n = len(_calls(log))
    res2 = run_sweep(pts, (0,), measure=FAKE, measure_kw=kw, out=out, backend="local",
                     workers=2, progress=False)
    assert _calls(log)[n:] == ["0.2 1.0 0"]
    assert res2.computed == 1 and res2.cached == 4
    # retry_failed recomputes the cached failure as well
    n = len(_calls(log))
    res3 = run_sweep(pts, (0,), measure=FAKE, measure_kw=kw, out=out, backend="local",
                     workers=2, progress=False, retry_failed=True)
    assert sorted(_calls(log)[n:]) == ["0.2 1.0 0", "0.3 1.0 0"]
    assert res3.computed == 2 and res3.failed == 3


# ---------------------------------------------------------------------- backends
@pytest.mark.slow
def test_local_and_ray_backends_give_the_same_results(tmp_path):
    pytest.importorskip("ray")
    pts = grid([("core_youngs_modulus", (0.5e6, 1e6)), ("n_core", (6, 11)),
                ("vacuum", (0.0,))])
    kw = {"load": 2e-3}
    local = run_sweep(pts, (0,), base=BARE, measure_kw=kw, backend="local", workers=2,
                      out=tmp_path / "local", progress=False)
    ray = run_sweep(pts, (0,), base=BARE, measure_kw=kw, backend="ray", workers=2,
                    out=tmp_path / "ray", progress=False)
    assert local.failed == 0 and ray.failed == 0 and ray.computed == 4
    drop = {"wall_time", "host", "cached"}
    assert [{k: v for k, v in r.items() if k not in drop} for r in ray.rows] == \
        [{k: v for k, v in r.items() if k not in drop} for r in local.rows]
    # the same tasks have the same cache keys, so either cache serves the other backend
    assert sorted(p.name for p in (tmp_path / "ray" / "cache").glob("*.json")) == \
        sorted(p.name for p in (tmp_path / "local" / "cache").glob("*.json"))


def test_serial_equals_local_for_a_real_measurement(tmp_path):
    pts = [{"core_youngs_modulus": 1e6, "n_core": 6, "vacuum": 0.0}]
    a = run_sweep(pts, (0,), base=BARE, measure_kw={"load": 2e-3}, backend="serial",
                  progress=False)
    b = run_sweep(pts, (0,), base=BARE, measure_kw={"load": 2e-3}, backend="local",
                  workers=1, progress=False)
    assert a.rows[0]["stiffness"] == b.rows[0]["stiffness"]


# ---------------------------------------------------------------------- plots
def test_plots_and_ratio(tmp_path):
    rows = []
    for f in (0.1, 0.2):
        for r in (1e-3, 2e-3):
            for v in (0.0, 0.5, 1.0):
                for s in (0, 1):
                    k = (1 + 9 * v) * f * (1 + s) * r * 1e3
                    rows.append({"friction": f, "bead_radius": r, "vacuum": v, "seed": s,
                                 "status": "ok", "stiffness": k})
    rows.append({"friction": 0.1, "bead_radius": 1e-3, "vacuum": 1.0, "seed": 2,
                 "status": "failed", "error": "x"})
    rat = ratios(rows, ["friction", "bead_radius"])
    for _d, (mean, sd, n, vh, lo, hi) in rat.items():
        assert mean == pytest.approx(10.0) and sd == pytest.approx(0.0, abs=1e-12)
        assert n == 2 and vh == 1.0 and lo == pytest.approx(10.0) == hi
    paths = plot_sweep(rows, ["friction", "bead_radius", "vacuum"], tmp_path)
    names = {p.name for p in paths}
    assert {"stiffness_vs_vacuum.png", "stiffness_vs_friction.png",
            "stiffness_vs_bead_radius.png", "heatmap_friction_bead_radius.png",
            "heatmap_friction_vacuum.png", "ratio.png"} <= names
    assert all(p.stat().st_size > 5000 for p in paths)


# ---------------------------------------------------------------------- optimize
def test_pareto_front_against_brute_force():
    rng = np.random.default_rng(3)
    v, j = rng.random(200), rng.random(200)
    front = pareto_front(v, j)
    # brute force: i is on the front if no point is at least as good in both and better
    # in one; along the front, sorted by v, j strictly increases (the trade-off)
    brute = [i for i in range(200)
             if not any(v[k] <= v[i] and j[k] >= j[i] and (v[k] < v[i] or j[k] > j[i])
                        for k in range(200))]
    assert sorted(front.tolist()) == sorted(brute)
    assert np.all(np.diff(v[front]) > 0) and np.all(np.diff(j[front]) > 0)
    assert pareto_front([1, 2, math.nan], [1, 3, 9]).tolist() == [0, 1]


@pytest.mark.slow
def test_optimize_respects_the_mass_budget(tmp_path):
    pytest.importorskip("optuna")
    space = {"core_radius": Dimension(3e-3, 7e-3), "core_youngs_modulus": Dimension(0.5e6, 2e6)}
    base = BARE
    budget = SegmentConfig(sleeve=False, core_radius=5e-3).area * 0.15 * 1070.0
    res = optimize(4, space=space, base=base, mass_budget=budget, backend="serial",
                   out=tmp_path, progress=False, references=False,
                   measure_kw={"load": 2e-4})  # alpha = F L^2 / E I <= 0.14: linear
    ok = [r for r in res.trials if r["status"] == "ok"]
    over = [r for r in res.trials if r["status"] == "over budget"]
    assert len(ok) == 4
    assert all(r["mass"] <= budget for r in ok)
    assert all(r["mass"] > budget and r["core_radius"] > 5e-3 for r in over)
    assert all("k_vented" not in r for r in over)  # rejected before any simulation
    # bare core: no sleeve, so vented = jammed, and the stiffness is 3 E I / L^3
    for r in ok:
        cfg = base.with_(core_radius=r["core_radius"],
                         core_youngs_modulus=r["core_youngs_modulus"])
        assert r["k_vented"] == pytest.approx(r["k_jammed"], rel=1e-9)
        assert r["k_vented"] == pytest.approx(3 * cfg.EI / cfg.length**3, rel=0.02)
    assert res.front and all(f in ok for f in res.front)
    for name in ("trials.csv", "pareto.csv", "pareto.png", "optimize.json"):
        assert (tmp_path / name).exists()
    # the search is deterministic for its seed, so a rerun asks for the same designs and
    # takes every measurement from the cache
    n_cached = len(Cache(tmp_path / "cache"))
    again = optimize(4, space=space, base=base, mass_budget=budget, backend="serial",
                     out=tmp_path, progress=False, references=False,
                     measure_kw={"load": 2e-4})
    assert len(Cache(tmp_path / "cache")) == n_cached == 8
    assert again.trials == res.trials
