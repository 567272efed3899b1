"""The 3D reduced-order segment (``ReducedConfig(dim=3)``) against independent truth.

The planar model (a separate kernel) for bends in a plane, beam theory (static deflection,
first frequency with the mass scaling), isotropy about the axis, the radial return of the
sleeve law, the Newton Jacobian against differences of the residual, energy conservation,
exact state restore, batching and input validation.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from jamgym import ReducedConfig, ReducedSegment, ReducedSegment3D, SegmentConfig
from jamgym.kernels import reduced3d as k3
from jamgym.reduced import step_reduced

CORE3 = SegmentConfig(dim=3, sleeve=False)
NO_G3 = (0.0, 0.0, 0.0)


def bare3(**kw) -> ReducedConfig:
    """The bare 3D default core (no sleeve), no gravity, no damping."""
    kw = {"gravity": NO_G3, "damping_rate": 0.0, "bending_retardation": 0.0,
          "axial_retardation": 0.0, **kw}
    return ReducedConfig.from_segment(CORE3, **kw)


def sleeve3(**kw) -> ReducedConfig:
    """The placeholder sleeve law in 3D (a yield moment 0.005 N m when jammed)."""
    return ReducedConfig(dim=3, **kw)


def planar_pair(**kw) -> tuple[ReducedConfig, ReducedConfig]:
    """A planar config and its 3D twin bending in the plane (x, z): planar (x, y) is 3D
    (x, z), the one tendon anchored along n1 = +x."""
    c2 = ReducedConfig(shortening_time=0.01, compaction=0.5, **kw)
    c3 = c2.with_(dim=3, axis=(0.0, 0.0, -1.0), gravity=(0.0, 0.0, -9.81),
                  tendon_angles=(0.0,))
    return c2, c3


def drive(seg) -> list[np.ndarray]:
    """Tendon, jam, release, payload, partial vent: the tip after each phase."""
    out = []
    seg.set_tendon_tension(1.0)
    seg.run(0.5)
    out.append(seg.tip_position())
    seg.set_vacuum(1.0)
    seg.run(0.3)
    seg.set_tendon_tension(0.0)
    seg.run(0.5)
    out.append(seg.tip_position())
    seg.set_payload(0.05)
    seg.set_tip_force(np.r_[0.3, np.zeros(seg.dim - 1)])
    seg.run(0.3)
    out.append(seg.tip_position())
    seg.set_vacuum(0.3)
    seg.run(0.5)
    out.append(seg.tip_position())
    return out


@pytest.mark.parametrize("integrator, confined", [("euler", False), ("midpoint", False),
                                                  ("euler", True)])
def test_a_bend_in_a_plane_is_the_planar_model(integrator, confined):
    """The 3D kernel (curvature vectors, radial return, a Jacobian from the material
    tangent and differences) and the planar kernel (angles, analytic Hessian) are separate
    code; a bend in a plane must give the same trajectory to Newton's tolerance
    (measured: 1e-16 m) through tendon pull, jamming (yield), release, payload, tip load
    and partial venting, with nothing out of the plane; with the confinement too (its
    secant and tangent along the curvature vector, against the planar scalar law)."""
    extra = {"confinement_EI": 2e-3, "confinement_moment": 4e-3} if confined else {}
    c2, c3 = planar_pair(integrator=integrator, **extra)
    s2, s3 = ReducedSegment(c2), ReducedSegment(c3)
    assert isinstance(s3, ReducedSegment3D) and s3.dim == 3 and s2.dim == 2
    for a, b in zip(drive(s2), drive(s3), strict=True):
        assert abs(b[1]) == 0.0
        np.testing.assert_allclose([b[0], b[2]], a, rtol=0, atol=1e-10)
    assert np.abs(s2.plastic_curvature()).max() > 0.1  # it yielded
    np.testing.assert_allclose(-s3.plastic_curvature()[:, 1], s2.plastic_curvature(),
                               rtol=0, atol=1e-6)
    assert s3.shortening == pytest.approx(s2.shortening, abs=1e-14)


def test_static_tip_deflection_matches_euler_bernoulli():
    """Bare core, F = 1e-4 N along n2: F L^3 / (3 EI) within 1 % (the chain's +dx^2 /
    (2 L^2) = +0.125 %, as in the plane), nothing along n1 or the bending direction's
    normal."""
    cfg = bare3(dt=1.0)
    seg = ReducedSegment(cfg)
    F = 1e-4
    n2 = seg.frame[2]
    seg.set_tip_force(F * n2)
    seg.step(40)
    exact = F * cfg.length**3 / (3.0 * cfg.core_EI)
    lat = seg.tip_lateral()
    err = lat[1] / exact - 1.0
    assert abs(err - 1.0 / (2 * (cfg.n_nodes - 1) ** 2)) < 5e-4, err
    assert abs(lat[0]) < 1e-12 * exact


@pytest.mark.parametrize("scaling", [1.0, 25.0])
def test_first_frequency_follows_the_mass_scaling(scaling):
    """Free vibration of the bare 3D cantilever (implicit midpoint, no damping): f1 within
    3 % of 1.875^2 / (2 pi) sqrt(EI / (s m L^3)); the mass scaling ``s`` (the 3D DEM's 25)
    slows it by sqrt(s) without changing the static shape."""
    cfg = bare3(dt=1e-3 * math.sqrt(scaling), integrator="midpoint", mass_scaling=scaling)
    stat = ReducedSegment(cfg.with_(dt=1.0, integrator="euler"))
    stat.set_tip_force(1e-4 * stat.frame[1])
    stat.step(40)
    seg = ReducedSegment(cfg)
    st = seg.get_state()
    st["x"] = stat.core_positions()
    seg.set_state(st)
    n = 6001
    tip = np.empty(n)
    for k in range(n):
        seg.step(1)
        tip[k] = seg.tip_lateral()[0]
    t = (np.arange(n) + 1) * cfg.dt
    s = np.sign(tip)
    idx = np.flatnonzero(s[1:] != s[:-1])
    tz = t[idx] - tip[idx] * cfg.dt / (tip[idx + 1] - tip[idx])
    f = 0.5 * (len(tz) - 1) / (tz[-1] - tz[0])
    f_eb = 1.8751**2 / (2 * math.pi) * math.sqrt(cfg.core_EI
                                                 / (scaling * cfg.mass * cfg.length**3))
    assert len(tz) >= 20
    assert abs(f / f_eb - 1.0) < 0.03, (f, f_eb)


@pytest.mark.parametrize("phi", [0.0, 0.7, 2.0, 4.0])
def test_bending_and_yield_are_isotropic_about_the_axis(phi):
    """A jammed segment loaded beyond yield along any direction across its axis, unloaded
    and vented: the loaded and the locked tip offsets have the same size whatever the
    direction (to 1e-9 relative) and point along it; a second axis (horizontal, gravity
    off) gives the same numbers."""
    results = []
    for axis in ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0)):
        cfg = sleeve3(axis=axis, gravity=NO_G3, shortening_jammed=0.0, dt=2e-3)
        seg = ReducedSegment(cfg)
        d = math.cos(phi) * seg.frame[1] + math.sin(phi) * seg.frame[2]
        seg.set_vacuum(1.0)
        for k in range(1, 21):
            seg.set_tip_force(0.3 * k / 20 * d)
            seg.step(5)
        seg.step(200)
        loaded = seg.tip_lateral()
        seg.set_tip_force(np.zeros(3))
        seg.step(300)
        locked = seg.tip_lateral()
        direction = np.array([math.cos(phi), math.sin(phi)])
        np.testing.assert_allclose(loaded / np.linalg.norm(loaded), direction, atol=1e-9)
        # the locked offset lies on the same line (kinematic hardening may reverse it)
        assert abs(abs(locked @ direction) - np.linalg.norm(locked)) < 1e-9 * np.linalg.norm(
            locked)
        assert np.linalg.norm(seg.plastic_curvature(), axis=1).max() > 1.0  # it yielded
        results.append((loaded @ direction, locked @ direction))
    np.testing.assert_allclose(results[1], results[0], rtol=1e-9)
    ISO.setdefault("ref", results[0])
    np.testing.assert_allclose(results[0], ISO["ref"], rtol=1e-9)  # same for every phi


ISO: dict[str, tuple] = {}  # the first direction's result, for the others


def test_radial_return_lands_on_the_yield_surface():
    """The isotropic return mapping, by hand: a trial state beyond yield returns along
    ``xi`` onto ``|sigma - H q| = M_y``; plastic curvature and back-curvature move by
    ``(|xi| - M_y) / (EI_s + H)`` along ``xi / |xi|``; inside the surface nothing moves."""
    eis, hard, my = 2.0, 0.5, 0.1
    kap = np.array([0.3, -0.4, 0.12])
    kp = np.array([0.01, 0.02, -0.03])
    q = np.array([0.02, -0.01, 0.0])
    sig, kpn, qn = np.empty(3), np.empty(3), np.empty(3)
    k3.return_map3(kap, kp, q, eis, hard, my, sig, kpn, qn)
    xi = eis * (kap - kp) - hard * q
    nxi = np.linalg.norm(xi)
    dg = (nxi - my) / (eis + hard)
    np.testing.assert_allclose(kpn, kp + dg * xi / nxi, rtol=1e-14)
    np.testing.assert_allclose(qn, q + dg * xi / nxi, rtol=1e-14)
    assert np.linalg.norm(sig - hard * qn) == pytest.approx(my, rel=1e-12)
    small = kp + 0.2 * my / eis * np.array([0.6, 0.0, 0.8])
    k3.return_map3(small, kp, np.zeros(3), eis, hard, my, sig, kpn, qn)
    np.testing.assert_array_equal(kpn, kp)
    np.testing.assert_allclose(sig, eis * (small - kp), rtol=1e-14)


def _newton_system(seg: ReducedSegment3D, dX: np.ndarray):
    """The kernel's residual and banded Jacobian of one theta-step of ``seg`` at the
    increment ``dX`` (its start-of-step quantities as ``theta_step`` makes them)."""
    par, h = seg._par, seg.dt
    x, v = seg._x, seg._v
    nh = seg.config.n_nodes - 1
    kap0 = np.empty((nh, 3))
    k3.curvatures3(x, seg._lbar, par, kap0)
    len0 = np.linalg.norm(np.diff(x, axis=0), axis=1)
    L0 = par[k3.P_DX] * (1.0 - par[k3.P_EPS])
    n = x.shape[0]
    A = np.empty((3 * nh, 2 * k3.BW + 1))
    R = np.empty(3 * nh)
    k3._assemble(par, seg._tend, h, seg._mass, seg._lbar, x, v, dX, seg._kp.copy(),
                 seg._q.copy(), kap0, len0, L0, np.empty((n, 3)), np.empty((n, 3)), A, R,
                 np.zeros((32, 9)), np.empty(9), np.empty(9), True)
    D = np.zeros((3 * nh, 3 * nh))
    for i in range(3 * nh):
        for j in range(max(0, i - k3.BW), min(3 * nh, i + k3.BW + 1)):
            D[i, j] = A[i, k3.BW + j - i]
    return R, D


@pytest.mark.parametrize("integrator, confined", [("euler", False), ("midpoint", False),
                                                  ("euler", True)])
def test_newton_jacobian_matches_differences_of_the_residual(integrator, confined):
    """At a jammed, plastically flowing, out-of-plane state with a dashpot, a tendon and a
    tip load, the assembled Jacobian equals central differences of the residual (1e-7 of
    its largest entry, implicit Euler; the band holds every non-zero entry). The axial
    springs are kept in tension here: under compression the kernels (planar and 3D) drop
    the springs' negative geometric stiffness from the Jacobian on purpose (a modified
    Newton; the solution is the same). With the confinement saturated at some hinges
    (``EI_B kappa / M_c`` past 1) and not at others."""
    extra = {"confinement_EI": 0.01, "confinement_moment": 0.05} if confined else {}
    cfg = sleeve3(integrator=integrator, bending_retardation=2e-3, dt=2e-3, damping_rate=30.0,
                  **extra)
    seg = ReducedSegment(cfg)
    seg.set_tendon_tensions([1.0, 0.6, 0.0, 0.0])
    seg.run(0.3)
    seg.set_vacuum(1.0)
    seg.run(0.1)
    seg.set_tendon_tensions([0.0, 0.2, 0.0, 0.0])
    seg.set_tip_force(1.5 * seg.frame[2] + 2.0 * seg.frame[0])
    seg.run(1.0)
    assert np.abs(seg.plastic_curvature()).max() > 0
    length = np.linalg.norm(np.diff(seg._x, axis=0), axis=1)
    assert (length > cfg.dx * (1.0 - cfg.shortening(1.0))).all()  # springs in tension
    dX = np.zeros_like(seg._x)
    dX[1:] = seg.dt * seg._v[1:] + 1e-5 * np.sin(np.arange(3 * 20)).reshape(20, 3)
    kap = seg.curvature() + 0.0
    k3.curvatures3(seg._x + dX, seg._lbar, seg._par, kap)
    xi = cfg.sleeve_EI(1.0) * (kap - seg._kp) - cfg.hardening_modulus(1.0) * seg._q
    beyond = np.linalg.norm(xi, axis=1) / cfg.yield_moment(1.0)
    assert (beyond > 1.0).any() and (beyond < 1.0).any()  # plastic and elastic hinges
    if confined:
        sat = cfg.confinement_EI * np.linalg.norm(kap, axis=1) / cfg.confinement_moment
        assert (sat > 1.0).any() and (sat < 0.5).any(), sat
    seg._par[k3.P_GEOM] = 1.0  # the exact Jacobian (the default leaves out its geometric part)
    R0, D = _newton_system(seg, dX)
    seg._par[k3.P_GEOM] = 0.0
    _, D_default = _newton_system(seg, dX)
    J = np.zeros_like(D)
    e = 1e-9
    for c in range(D.shape[1]):
        dp = dX.copy()
        dp[1 + c // 3, c % 3] += e
        dm = dX.copy()
        dm[1 + c // 3, c % 3] -= e
        J[:, c] = (_newton_system(seg, dp)[0] - _newton_system(seg, dm)[0]) / (2 * e)
    # implicit midpoint: the dashpots' Jacobian takes the directions at the midpoint, not
    # at the step's end (measured 1.4e-6)
    tol = 1e-7 if integrator == "euler" else 1e-5
    assert np.abs(J - D).max() < tol * np.abs(J).max()
    # the default's missing geometric part is small (about |kb|) but not zero
    miss = np.abs(J - D_default).max() / np.abs(J).max()
    assert 1e-6 < miss < 0.05, miss


def test_the_approximate_jacobian_changes_only_the_convergence():
    """Newton with the default Jacobian (no geometric part) and with the exact one reach
    the same trajectory through jamming, yield and release (to 1e-9 m)."""
    out = []
    for geom in (0.0, 1.0):
        seg = ReducedSegment(sleeve3(dt=5e-3, mass_scaling=25.0))
        seg._par[k3.P_GEOM] = geom
        seg.set_tendon_tensions([1.5, 1.0, 0.0, 0.0])
        seg.run(1.0)
        seg.set_vacuum(1.0)
        seg.run(0.5)
        seg.set_tendon_tensions([0.0, 0.0, 0.0, 3.0])
        seg.run(1.0)
        assert seg.split_steps == 0
        out.append(seg.core_positions())
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=1e-9)


@pytest.mark.parametrize("confined", [False, True])
def test_energy_is_conserved_without_damping(confined):
    """Implicit midpoint, no damping, jammed below yield, gravity on: an oblique tip force
    on the segment at rest and a sideways kick make it swing out of any plane for 40 first
    periods; the total energy stays within 1e-5 of the swing's largest kinetic energy.
    With the confinement (its energy ``(M_c^2 / EI_B) log cosh(EI_B kappa / M_c)``) pushed
    past saturation at the base by the load, the same."""
    extra = {"confinement_EI": 0.01, "confinement_moment": 2e-4} if confined else {}
    cfg = sleeve3(dt=1e-3, integrator="midpoint", damping_rate=0.0, bending_retardation=0.0,
                  axial_retardation=0.0, shortening_jammed=0.0, **extra)
    seg = ReducedSegment(cfg)
    seg.set_vacuum(1.0)
    f = seg.frame
    seg.set_tip_force(0.01 * f[1])
    st = seg.get_state()
    st["v"] = np.outer(np.linspace(0.0, 1.0, cfg.n_nodes), 0.005 * f[2])
    st["v"][0] = 0.0
    seg.set_state(st)
    e0 = seg.energy()["total"]
    scale = drift = 0.0
    for _ in range(100):
        seg.step(100)
        e = seg.energy()
        scale = max(scale, e["kinetic"])
        drift = max(drift, abs(e["total"] - e0))
    assert np.abs(seg.plastic_curvature()).max() == 0.0
    if confined:
        kn = np.linalg.norm(seg.curvature(), axis=1)
        assert (cfg.confinement_EI * kn / cfg.confinement_moment).max() > 1.0
    lat = seg.tip_lateral()
    assert scale > 1e-6 and abs(lat[1]) > 1e-5  # it moved out of the n1 plane
    assert drift < 1e-5 * scale, (drift, scale)


def test_state_restore_and_pickle_continue_bit_for_bit():
    cfg = sleeve3(compaction=0.5)
    seg = ReducedSegment(cfg)
    seg.set_tendon_tensions([0.5, 1.0, 0.0, 0.2])
    seg.set_payload(0.02)
    seg.run(0.2)
    seg.set_vacuum(0.8)
    seg.run(0.1)
    st = seg.get_state()
    clone = pickle.loads(pickle.dumps(seg))
    assert isinstance(clone, ReducedSegment3D)
    seg.run(0.2)
    ref = seg.core_positions()
    other = ReducedSegment(cfg)
    other.set_state(st)
    other.run(0.2)
    clone.run(0.2)
    np.testing.assert_array_equal(other.core_positions(), ref)
    np.testing.assert_array_equal(clone.core_positions(), ref)
    np.testing.assert_array_equal(other.tendon_tensions, [0.5, 1.0, 0.0, 0.2])
    bad = dict(st, kappa_p=np.zeros((cfg.n_nodes - 1, 2)))
    with pytest.raises(ValueError, match="kappa_p"):
        other.set_state(bad)
    with pytest.raises(ValueError, match="tendon"):
        other.set_state(dict(st, tendon=np.zeros(3)))


def test_step_reduced_batches_3d_bit_for_bit():
    segs, ref = [], []
    for k in range(3):
        for out in (segs, ref):
            s = ReducedSegment(sleeve3())
            s.set_tendon_tensions([0.3 * k, 1.0, 0.0, 0.0])
            s.set_vacuum(0.5 * k)
            out.append(s)
    assert step_reduced(segs, 150) == [None] * 3
    for s in ref:
        s.step(150)
    for a, b in zip(segs, ref, strict=True):
        np.testing.assert_array_equal(a.core_positions(), b.core_positions())
    with pytest.raises(ValueError, match="all be planar or all 3D"):
        step_reduced([segs[0], ReducedSegment()], 1)


def test_tendons_and_frame_follow_the_dem_segment():
    """Anchors, bending direction and tension sharing are the 3D DEM segment's
    (:class:`jamgym.Segment`'s formulas, checked without building it)."""
    dem = SegmentConfig(dim=3, sleeve=False, bend_direction=0.4)
    cfg = ReducedConfig.from_segment(dem)
    seg = ReducedSegment(cfg)
    np.testing.assert_array_equal(seg.frame, dem.frame)
    ang = np.asarray(dem.tendon_angles)
    f = dem.frame
    off = dem.outer_radius
    np.testing.assert_allclose(seg.tendon_anchors, off * (np.cos(ang)[:, None] * f[1]
                                                          + np.sin(ang)[:, None] * f[2]))
    np.testing.assert_allclose(seg.normal, math.cos(0.4) * f[1] + math.sin(0.4) * f[2])
    seg.set_tendon_tension(2.0)
    np.testing.assert_allclose(seg.tendon_tensions,
                               2.0 * np.maximum(0.0, np.cos(ang - 0.4)), atol=1e-15)
    assert cfg.mass_scaling == dem.mass_scaling and cfg.dim == 3


@pytest.mark.parametrize(("kw", "match"), [
    ({"dim": 4}, "ReducedConfig.dim"),
    ({"dim": 3, "axis": (0.0, -1.0)}, "ReducedConfig.axis"),
    ({"dim": 3, "gravity": (0.0, -9.81)}, "ReducedConfig.gravity"),
    ({"dim": 2, "tendon_angles": (0.0, 1.0)}, "ReducedConfig.tendon_angles"),
    ({"dim": 3, "mass_scaling": 0.5}, "ReducedConfig.mass_scaling"),
    ({"dim": 2, "mass_scaling": 25.0}, "ReducedConfig.mass_scaling"),  # no planar scaling
    ({"dim": 2, "bend_direction": 0.5}, "ReducedConfig.bend_direction"),
])
def test_bad_config_names_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        ReducedConfig(**kw)


def test_bad_loads_name_the_load():
    seg = ReducedSegment(sleeve3())
    with pytest.raises(ValueError, match="tip force must be 3"):
        seg.set_tip_force([0.0, 1.0])
    with pytest.raises(ValueError, match="4 finite values"):
        seg.set_tendon_tensions([1.0, 2.0])
    with pytest.raises(ValueError, match="dim=2"):
        ReducedSegment3D(ReducedConfig())
    assert ReducedConfig(dim=3).with_(dim=2).axis == (0.0, -1.0)
