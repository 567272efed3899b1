"""The 3D discrete elastic rod (:mod:`jamgym.kernels.rod`): forces and torques against a
NumPy reference energy (finite differences), then the bare 3D core against beam theory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jamgym import ContactModel, World, step_worlds
from jamgym.kernels import rod as rk


def _transport(v, t1, t2):
    b = np.cross(t1, t2)
    s = np.linalg.norm(b)
    c = float(t1 @ t2)
    if s < 1e-14:
        return v.copy()
    n = b / s
    return v * c + np.cross(n, v) * s + n * (n @ v) * (1 - c)


def _energy(x, theta, u0, t0, ei, gj, lbar, clamp_e, clamp_u, ei2=None, clamp_th=0.0):
    """Reference energy of an open rod x[0..n] clamped before node 0 (edge -1 = clamp_e,
    director clamp_u, twist angle clamp_th), with the reference frames transported in time
    from (u0, t0). ``ei2`` given: anisotropic bending, EI1 = ei against deflection along the
    material director m1, EI2 = ei2 along m2 (Bergou et al. 2008)."""
    e = np.diff(x, axis=0)
    t = e / np.linalg.norm(e, axis=1)[:, None]
    u = np.array([_transport(u0[k], t0[k], t[k]) for k in range(len(e))])
    es = [clamp_e] + list(e)
    ts = [clamp_e / np.linalg.norm(clamp_e)] + list(t)
    us = [clamp_u] + list(u)
    th = np.concatenate([[clamp_th], theta])
    energy = 0.0
    for j in range(len(e)):
        a, b = es[j], es[j + 1]
        # turning angle phi: |kb| = 2 tan(phi/2)
        phi = np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b)
        if ei2 is None:
            energy += ei / (2 * lbar) * (2 * np.tan(phi / 2)) ** 2
        else:  # the curvature binormal on each edge's material frame
            kb = 2 * np.tan(phi / 2) * np.cross(a, b) / np.linalg.norm(np.cross(a, b))
            for q in (j, j + 1):
                m1 = np.cos(th[q]) * us[q] + np.sin(th[q]) * np.cross(ts[q], us[q])
                m2 = np.cross(ts[q], m1)
                energy += (ei * (kb @ m2) ** 2 + ei2 * (kb @ m1) ** 2) / (4 * lbar)
        p = _transport(us[j], ts[j], ts[j + 1])
        mref = np.arctan2(np.cross(p, us[j + 1]) @ ts[j + 1], p @ us[j + 1])
        m = th[j + 1] - th[j] + mref
        energy += gj / (2 * lbar) * m * m
    return energy


def _kernel_tables(x, theta, u0, t0, ei, gj, lbar, clamp_e, clamp_u, ei2=None, clamp_th=0.0):
    n = len(x) - 1
    redge = np.stack([np.arange(n), np.arange(1, n + 1)], axis=1).astype(np.int64)
    rjoint = np.stack([np.arange(-1, n - 1), np.arange(n)], axis=1).astype(np.int64)
    rstate = np.zeros((n, rk.N_STATE))
    rstate[:, rk.S_TH] = theta
    rstate[:, rk.S_U:rk.S_U + 3] = u0
    rstate[:, rk.S_T:rk.S_T + 3] = t0
    rjpar = np.zeros((n, rk.N_JPAR))
    rjpar[:, rk.J_EI] = ei
    rjpar[:, rk.J_EI2] = ei if ei2 is None else ei2
    rjpar[:, rk.J_GJ] = gj
    rjpar[:, rk.J_LBAR] = lbar
    rjpar[0, rk.J_E:rk.J_E + 3] = clamp_e
    rjpar[0, rk.J_U:rk.J_U + 3] = clamp_u
    rjpar[0, rk.J_TH] = clamp_th
    return redge, rjoint, rstate, rjpar


@pytest.mark.parametrize("ei2, clamp_th", [(None, 0.0), (0.5e-3, 0.0), (6e-3, 0.7)],
                         ids=["isotropic", "EI2 < EI1", "EI2 > EI1, turned clamp"])
def test_forces_and_torques_are_the_gradient_of_the_reference_energy(ei2, clamp_th):
    rng = np.random.default_rng(1)
    n = 6
    dx = 0.01
    # a bent, twisted rod with arbitrary reference directors on its current tangents (the
    # kernel transports the frames every step, so the gradient is the one at zero lag)
    s = np.arange(n + 1) * dx
    x = np.stack([s, 0.02 * np.sin(40 * s), 0.015 * (1 - np.cos(30 * s))], axis=1)
    x += 1e-3 * rng.standard_normal(x.shape)
    e0 = np.diff(x, axis=0)
    t0 = e0 / np.linalg.norm(e0, axis=1)[:, None]
    u0 = np.cross(t0, [0.3, 0.5, 0.8])
    u0 /= np.linalg.norm(u0, axis=1)[:, None]
    theta = 0.3 * rng.standard_normal(n)
    ei, gj, lbar = 2e-3, 1.5e-3, dx
    clamp_e = np.array([dx, 0.0, 0.0])
    clamp_u = np.array([0.0, 1.0, 0.0])
    args = (ei, gj, lbar, clamp_e, clamp_u, ei2, clamp_th)
    redge, rjoint, rstate, rjpar = _kernel_tables(x, theta, u0, t0, *args)
    f = np.zeros_like(x)
    inv = np.arange(n + 1)
    rk.update_frames(x, inv, redge, rstate)
    energy = rk.rod_forces(x, f, inv, redge, rjoint, rstate, rjpar)
    assert energy == pytest.approx(_energy(x, theta, u0, t0, *args), rel=1e-12)
    h = 1e-7
    fd = np.zeros_like(x)
    for i in range(n + 1):
        for k in range(3):
            xp, xm = x.copy(), x.copy()
            xp[i, k] += h
            xm[i, k] -= h
            fd[i, k] = -(_energy(xp, theta, u0, t0, *args)
                         - _energy(xm, theta, u0, t0, *args)) / (2 * h)
    np.testing.assert_allclose(f, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
    tq = np.zeros(n)
    for q in range(n):
        tp, tm = theta.copy(), theta.copy()
        tp[q] += h
        tm[q] -= h
        tq[q] = -(_energy(x, tp, u0, t0, *args) - _energy(x, tm, u0, t0, *args)) / (2 * h)
    np.testing.assert_allclose(rstate[:, rk.S_TAU], tq, rtol=1e-5, atol=1e-6 * np.abs(tq).max())


# ---------------------------------------------------------------------- the bare 3D core
# A clamped, axially bonded chain with the 3D rod's bending and twist: the same geometry
# and references as the planar core (tests/jamgym/test_core_validation.py): L = 0.15 m,
# r = 1 mm, E = 50 kPa, rho = 1070 kg/m^3, nu = 0.5; statics by dynamic relaxation.
L = 0.15
R = 1e-3
E = 50e3
RHO = 1070.0
NU = 0.5
ELASTICA_TIP = {1.0: (0.3017, 0.0564), 2.0: (0.4935, 0.1606), 5.0: (0.7138, 0.3876),
                10.0: (0.8106, 0.5550)}  # Bisshopp & Drucker (1945): alpha -> (v/L, u/L)


def _props(n):
    dx = L / (n - 1)
    area = math.pi * R**2
    inertia = math.pi * R**4 / 4
    g = E / (2 * (1 + NU))
    return {"dx": dx, "A": area, "EI": E * inertia, "GJ": g * 2 * inertia,
            "rhoJ": RHO * 2 * inertia, "EA": E * area}


def core3d(n: int = 21, damping: float = 0.0, bond_damping: float = 0.1, bending=None):
    """(world, rod, properties) of the bare 3D core along +x, clamped at node 0 with its
    material director along +y (``bending``: the rod's bending_stiffness, default EI)."""
    p = _props(n)
    w = World(dim=3, dt=1e-5, gravity=(0.0, 0.0, 0.0),
              contact=ContactModel(stiffness=1.0, restitution=0.5, friction=0.0))
    x = np.zeros((n, 3))
    x[:, 0] = np.arange(n) * p["dx"]
    ids = w.add_particles(x, 0.3 * p["dx"], density=1000.0)  # radii that never touch
    m = np.full(n, RHO * p["A"] * p["dx"])
    m[[0, -1]] *= 0.5
    w.set_mass(ids, m)
    w.set_fixed(ids[:1])
    k = p["EA"] / p["dx"]
    w.add_bonds(np.stack([ids[:-1], ids[1:]], axis=1), k,
                2 * bond_damping * math.sqrt(k * 0.5 * m[1]))
    rod = w.add_rod(ids, p["EI"] if bending is None else bending, p["GJ"], p["rhoJ"] * p["dx"],
                    clamp_direction=(1, 0, 0), clamp_director=(0, 1, 0))
    w.damping_rate = damping
    w.dt = 0.3 * 2.0 / (2 * math.sqrt(E / RHO) / p["dx"])  # 0.3 of the axial bound
    return w, rod, p


def omega1(p) -> float:
    """First cantilever bending frequency 1.8751^2 sqrt(EI / (rho A L^4)), rad/s."""
    return 1.875104068711961**2 * math.sqrt(p["EI"] / (RHO * p["A"] * L**4))


def relax(w: World, omega: float, tol: float = 1e-6, max_periods: float = 400.0) -> None:
    """Dynamic relaxation until, over a chunk of 1/omega, the largest speed is below
    ``tol omega L``, the tip moved less than ``tol L``, and the twist angles moved less
    than ``tol`` of their size (at least 1e-6 rad)."""
    prev = w.positions[-1].copy()
    th_prev = w.rod_twist(0)
    t = 0.0
    while t < max_periods / omega:
        w.run(1.0 / omega)
        t += 1.0 / omega
        tip = w.positions[-1].copy()
        th = w.rod_twist(0)
        scale = max(float(np.abs(th).max()), 1e-6)  # rad; untwisted rods: round-off 1e-12
        if float(np.abs(w.velocities).max()) < tol * omega * L \
                and float(np.abs(tip - prev).max()) < tol * L \
                and float(np.abs(th - th_prev).max()) < tol * scale:
            assert len(w.contacts().pairs) == 0
            return
        prev = tip
        th_prev = th
    raise AssertionError("dynamic relaxation did not converge")


def _load(w: World, force) -> None:
    f = np.zeros((w.n, 3))
    f[-1] = force
    w.set_external_force(np.arange(w.n), f)


def test_pure_torsion_rotation_is_TL_over_GJ():
    n = 61
    w, rod, p = core3d(n)
    # twist mode 1: omega = (pi / 2) sqrt(G J / (rho J)) / L; critical-ish damping
    w_t = 0.5 * math.pi * math.sqrt(p["GJ"] / p["rhoJ"]) / L
    w.damping_rate = 2.0 * w_t
    torque = 1e-7
    tq = np.zeros(n - 1)
    tq[-1] = torque
    w.set_rod_torque(rod, tq)
    relax(w, w_t)
    theta = w.rod_twist(rod)
    # the last edge's angle sits at its midpoint s = L - dx/2: exactly T s / GJ there
    assert theta[-1] == pytest.approx(torque * (L - p["dx"] / 2) / p["GJ"], rel=1e-6)
    assert theta[-1] == pytest.approx(torque * L / p["GJ"], rel=0.01)
    # the twist is linear along the rod, and a pure twist leaves the axis straight
    s = (np.arange(n - 1) + 0.5) * p["dx"]
    np.testing.assert_allclose(theta, torque * s / p["GJ"], rtol=1e-6)
    assert np.abs(w.positions[:, 1:]).max() < 1e-12


@pytest.mark.parametrize("plane", [1, 2])
def test_small_tip_load_in_two_planes(plane):
    w, rod, p = core3d(21)
    w1 = omega1(p)
    w.damping_rate = 2 * w1
    force = 1e-3 * p["EI"] / L**2  # alpha = 1e-3
    f = np.zeros(3)
    f[plane] = force
    _load(w, f)
    relax(w, w1, tol=1e-9)  # fully settled (at 1e-6 the creep stops the check ~1e-3 early)
    tip = w.positions[-1]
    # n = 21: the discretisation's +0.5 / (n - 1)^2 = +1.25e-3 (as the planar core)
    assert tip[plane] == pytest.approx(force * L**3 / (3 * p["EI"]) * (1 + 1.25e-3), rel=2e-4)
    assert tip[plane] == pytest.approx(force * L**3 / (3 * p["EI"]), rel=0.005)
    assert abs(tip[3 - plane]) < 1e-9 * L
    assert abs(w.rod_twist(rod)).max() < 1e-9


def test_anisotropic_cantilever_deflects_by_the_stiffness_of_each_plane():
    """A rectangular-like section, EI1 = 4 EI2 (EI1 against deflection along the clamp's
    material director m1 = y, EI2 along m2 = t x m1 = z), n = 41: a small tip load along
    m1, along m2 and at 45 deg between them. Each deflection component is
    ``F_i L^3 / (3 EI_i)``, so under the 45 deg load the tip moves at atan(EI1 / EI2) from
    m1, not along the load. (The error, +3.1e-4 in every case, is the discretisation's
    0.5 / (n - 1)^2, as for the isotropic rod.)"""
    n = 41
    p = _props(n)
    ei1, ei2 = 4 * p["EI"], p["EI"]
    force = 1e-3 * ei2 / L**2
    tips = []
    for direction in ((0, 1, 0), (0, 0, 1), (0, 1 / math.sqrt(2), 1 / math.sqrt(2))):
        w, rod, p = core3d(n, bending=(ei1, ei2))
        w1 = omega1(p)  # the soft plane's (EI2 = EI)
        w.damping_rate = 2 * w1
        _load(w, force * np.array(direction))
        relax(w, w1, tol=1e-9)  # the tip deflects 3e-4 L at most: converge well below
        tips.append(w.positions[-1].copy())
        assert abs(w.rod_twist(rod)).max() < 1e-6  # bending-twist coupling: 2nd order
    (_, y1, z1), (_, y2, z2), (_, y3, z3) = tips
    d1, d2 = force * L**3 / (3 * ei1), force * L**3 / (3 * ei2)
    assert y1 == pytest.approx(d1, rel=1e-3) and abs(z1) < 1e-6 * d1
    assert z2 == pytest.approx(d2, rel=1e-3) and abs(y2) < 1e-6 * d2
    assert y3 == pytest.approx(d1 / math.sqrt(2), rel=1e-3)
    assert z3 == pytest.approx(d2 / math.sqrt(2), rel=1e-3)
    assert math.atan2(z3, y3) == pytest.approx(math.atan(ei1 / ei2), abs=1e-6)
    assert math.atan2(z3, y3) - math.pi / 4 > 0.5  # 31 deg off the load


@pytest.mark.slow
@pytest.mark.parametrize("plane", [1, 2])
@pytest.mark.parametrize("alpha", sorted(ELASTICA_TIP))
def test_elastica_tip_load_in_two_planes(alpha, plane):
    w, rod, p = core3d(21)
    w1 = omega1(p)
    w.damping_rate = 2 * w1
    f = np.zeros(3)
    f[plane] = alpha * p["EI"] / L**2
    _load(w, f)
    relax(w, w1)
    tip = w.positions[-1]
    v_ref, u_ref = ELASTICA_TIP[alpha]
    assert abs(tip[plane] / L - v_ref) < 0.01
    assert abs((L - tip[0]) / L - u_ref) < 0.01
    assert abs(tip[3 - plane]) < 1e-9 * L  # it stays in its plane


def _buckling(ratio: float) -> tuple[float, float, float, dict]:
    """Axial dead load ratio * P_cr with a lateral imperfection 1e-4 P in the oblique
    plane (y + z); returns (lateral tip deflection / L, its angle from y (rad), P,
    properties)."""
    w, rod, p = core3d(21)
    p_cr = math.pi**2 * p["EI"] / (4 * L**2)
    w_soft = omega1(p) * math.sqrt(0.03)
    w.damping_rate = 2 * w_soft
    P = ratio * p_cr
    h = 1e-4 * P / math.sqrt(2)
    _load(w, (-P, h, h))
    relax(w, w_soft, max_periods=60.0)
    y, z = w.positions[-1, 1:]
    return math.hypot(y, z) / L, math.atan2(z, y), P, p


@pytest.mark.slow
def test_fixed_free_buckling_bracket_in_an_oblique_plane():
    """P_cr = pi^2 EI / (4 L^2) bracketed within 3 %, in the plane of the imperfection
    (45 deg between y and z): at 0.97 P_cr the beam-column deflection
    ``H (tan kL - kL) / (P k)``; at 1.03 P_cr the post-buckled elastica ``2 p L / K(p)``,
    ``K(p) = sqrt(P / EI) L``."""
    from scipy.optimize import brentq
    from scipy.special import ellipk

    d_lo, ang_lo, P, p = _buckling(0.97)
    kl = math.sqrt(P / p["EI"]) * L
    d_bc = 1e-4 * (math.tan(kl) - kl) / kl  # H / P = 1e-4, over L
    assert 0 < d_lo < 0.01
    assert d_lo == pytest.approx(d_bc, rel=0.05)  # 33 x as sensitive as P_cr itself
    d_hi, ang_hi, P, p = _buckling(1.03)
    k_target = math.sqrt(P / p["EI"]) * L
    pp = math.sqrt(brentq(lambda m: ellipk(m) - k_target, 1e-12, 0.5))
    assert d_hi > 0.1
    assert abs(d_hi - 2 * pp / k_target) < 0.02
    assert ang_lo == pytest.approx(math.pi / 4, abs=1e-6)
    assert ang_hi == pytest.approx(math.pi / 4, abs=1e-6)


def test_first_bending_frequency_out_of_plane():
    """f_1 within 2 %: undamped, released from the first mode shape at 1e-3 L along z."""
    w, rod, p = core3d(21, bond_damping=0.0)
    f_ref = omega1(p) / (2 * math.pi)
    b = 1.875104068711961 / L
    s_mode = (math.cosh(b * L) + math.cos(b * L)) / (math.sinh(b * L) + math.sin(b * L))
    xs = np.linspace(0.0, L, 21)
    phi = np.cosh(b * xs) - np.cos(b * xs) - s_mode * (np.sinh(b * xs) - np.sin(b * xs))
    pos = np.stack([xs, np.zeros(21), 1e-3 * L * phi / phi[-1]], axis=1)
    w.set_positions(np.arange(21), pos)
    every = 8
    n = int(5.0 / f_ref / (every * w.dt)) + 1
    ts = np.empty(n)
    zs = np.empty(n)
    for k in range(n):
        ts[k] = w.time
        zs[k] = w.positions[-1, 2]
        w.step(every)
    sgn = np.signbit(zs)
    idx = np.flatnonzero(sgn[1:] != sgn[:-1])
    cross = ts[idx] + (ts[idx + 1] - ts[idx]) * zs[idx] / (zs[idx] - zs[idx + 1])
    period = 2.0 * (cross[-1] - cross[0]) / (len(cross) - 1)
    assert len(cross) >= 9
    assert 1.0 / period == pytest.approx(f_ref, rel=0.02)


def test_rod_state_restores_and_batches_bit_for_bit():
    a, rod, p = core3d(11, damping=1.0)
    _load(a, (0.0, 1e-9, 2e-9))
    a.set_rod_torque(rod, 1e-9)
    a.step(500)
    state = a.get_state()
    a.step(700)
    b, _, _ = core3d(11, damping=1.0)
    b.set_state(state)
    _load(b, (0.0, 1e-9, 2e-9))
    b.set_rod_torque(rod, 1e-9)
    assert step_worlds([b], [300, 400]) == [None]
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.rod_twist(rod), b.rod_twist(rod))
    assert a.bonded_energy()["bending"] == b.bonded_energy()["bending"] > 0


def test_add_rod_errors_name_the_argument():
    w2 = World(dim=2)
    w2.add_particles([[0, 0], [1, 0]], 0.1)
    with pytest.raises(ValueError, match="add_rod is the 3D rod"):
        w2.add_rod([0, 1], 1.0)
    w3 = World(dim=3)
    w3.add_particles([[0, 0, 0], [1, 0, 0]], 0.1)
    with pytest.raises(ValueError, match="need >= 2 nodes"):
        w3.add_rod([0], 1.0)
    with pytest.raises(ValueError, match="bending_stiffness"):
        w3.add_rod([0, 1], -1.0)
    # the pair (EI1, EI2): each entry finite and >= 0, exactly two of them
    bad = {(-1.0, 2.0): r"bending_stiffness\[0\]=-1.0 is outside the valid range \[0, inf\)",
           (1.0, math.inf): r"bending_stiffness\[1\]=inf is outside the valid range \[0, inf\)",
           (1.0, math.nan): r"bending_stiffness\[1\]=nan is outside the valid range \[0, inf\)",
           (1.0, 2.0, 3.0): r"bending_stiffness must be EI or a pair \(EI1, EI2\), each in "
                            r"\[0, inf\), got \(1.0, 2.0, 3.0\)",
           (): r"bending_stiffness must be EI or a pair .* got \(\)"}
    for value, message in bad.items():
        with pytest.raises(ValueError, match=message):
            w3.add_rod([0, 1], value)
    with pytest.raises(ValueError, match=r"bending_stiffness=nan is outside the valid range"):
        w3.add_rod([0, 1], math.nan)
    with pytest.raises(ValueError, match="a closed rod needs >= 3 nodes"):
        w3.add_rod([0, 1], 1.0, closed=True)
    with pytest.raises(ValueError, match="clamp_director must not be along"):
        w3.add_rod([0, 1], 1.0, clamp_direction=(1, 0, 0), clamp_director=(2, 0, 0))


@pytest.mark.parametrize("ei2_over_ei1", [None, 0.25], ids=["isotropic", "EI2 = EI1 / 4"])
def test_energy_is_conserved_in_undamped_bending_twisting_motion(ei2_over_ei1):
    """Released from a bent, twisted state (bending in two planes and twist coupled through
    the reference twist, and with two bending stiffnesses through the material frame too),
    the undamped rod keeps its total energy: translational and twist kinetic energy plus
    stretch, bending and twist energy."""
    n = 11
    ei = _props(n)["EI"]
    bending = None if ei2_over_ei1 is None else (ei, ei2_over_ei1 * ei)
    w, rod, p = core3d(n, bond_damping=0.0, bending=bending)
    w.dt /= 4  # symplectic Euler's energy error in the stiff axial modes is ~(omega dt)^2
    s = np.arange(n) * p["dx"]
    pos = np.stack([s, 0.2 * s**2 / L, 0.1 * s**3 / L**2], axis=1)
    w.set_positions(np.arange(n), pos)
    tq = np.zeros(n - 1)
    tq[-1] = 2e-8
    w.set_rod_torque(rod, tq)
    w.step(8000)  # twist builds up while it moves; then no external work
    w.set_rod_torque(rod, 0.0)
    inertia = p["rhoJ"] * p["dx"]

    def total():
        be = w.bonded_energy()
        return (w.kinetic_energy() + 0.5 * inertia * float((w.rod_twist_rate(rod) ** 2).sum())
                + be["bond"] + be["bending"])

    w.step(1)
    e0 = total()
    es = []
    for _ in range(40):
        w.step(2000)
        es.append(total())
    assert np.abs(w.rod_twist(rod)).max() > 0.1  # it really twists (past +-pi, in fact)
    # bounded fluctuation, no drift (the reference twist is kept continuous past +-pi;
    # without that the energy grew 1e7-fold here)
    es = np.array([e0] + es)
    assert np.max(np.abs(es - es.mean())) < 0.03 * es.mean()
    assert abs(np.mean(es[-10:]) - np.mean(es[:10])) < 0.01 * es.mean()


def _twisted_ring(ratio: float, n: int = 80,
                  duration: float = 40.0) -> tuple[float, float, float]:
    """A naturally straight ring (R = 5 cm, the core's section) closed with total twist
    ``ratio`` x Michell's critical twist, released from a small out-of-plane perturbation
    (modes 2 and 3, 1e-3 R), damped; returns the out-of-plane amplitude (distance from the
    best-fit plane, / R) at the start, its largest value sampled every second, and its
    value after ``duration`` s. (Beyond the threshold the buckled ring grows until it passes
    through itself, which nothing here prevents, unwinds and flattens again: the largest
    value is the signature.)"""
    R = 0.05
    p = _props(n)
    dx = 2 * math.pi * R / n
    phi_c = 2 * math.pi * math.sqrt(3) * p["EI"] / p["GJ"]  # = 2 pi sqrt(3) (1 + nu)
    w = World(dim=3, dt=1e-5, gravity=(0.0, 0.0, 0.0),
              contact=ContactModel(stiffness=1.0, restitution=0.5, friction=0.0))
    ph = 2 * math.pi * np.arange(n) / n
    x = np.stack([R * np.cos(ph), R * np.sin(ph),
                  1e-3 * R * (np.cos(2 * ph) + 0.5 * np.sin(3 * ph))], axis=1)
    ids = w.add_particles(x, 0.3 * dx, density=1000.0)
    m = RHO * p["A"] * dx
    w.set_mass(ids, np.full(n, m))
    k = p["EA"] / dx
    w.add_bonds(np.stack([ids, np.roll(ids, -1)], axis=1), k, 0.2 * math.sqrt(0.5 * k * m))
    w.add_rod(ids, p["EI"], p["GJ"], p["rhoJ"] * dx, closed=True, closure_twist=ratio * phi_c)
    w.damping_rate = 2.0
    w.dt = 0.3 * 2.0 / (2 * math.sqrt(E / RHO) / dx)

    def amplitude() -> float:
        xx = w.positions - w.positions.mean(axis=0)
        normal = np.linalg.svd(xx, full_matrices=False)[2][-1]  # rigid tilts do not count
        return float(np.abs(xx @ normal).max()) / R

    a0 = amplitude()
    peak = a0
    for _ in range(int(duration)):
        w.run(1.0)
        peak = max(peak, amplitude())
    return a0, peak, amplitude()


@pytest.mark.slow
def test_michell_instability_of_a_twisted_ring():
    """Michell (1889): a twisted ring stays planar below the critical total twist
    ``2 pi sqrt(3) E I / (G J) = 2 pi sqrt(3) (1 + nu)`` and buckles out of plane above it;
    bracketed within 3 %, and within 1 % (the twist-bending coupling through the reference
    twist)."""
    a0, peak, end = _twisted_ring(0.97)
    assert end < 1e-5 * a0 and peak == a0
    a0, peak, end = _twisted_ring(1.03)
    assert peak > 100 * a0
    # and within 1 % with 80 nodes: slow decay at 0.99, slow growth at 1.01
    a0, peak, end = _twisted_ring(0.99)
    assert end < 0.01 * a0
    a0, peak, end = _twisted_ring(1.01)
    assert end > 1.2 * a0


@pytest.mark.parametrize("column", ["twist", "twist_rate"])
def test_nonfinite_twist_state_is_a_simulation_error(column):
    """A rod's own degrees of freedom (the edges' twist angles and their rates) are
    watched like the particles': a NaN there stops the run with a SimulationError, never
    a NaN state handed back."""
    from jamgym import SimulationError
    from jamgym.kernels import rod as rk

    w, _, _ = core3d(n=11)
    w.step(20)
    w._rstate[4, rk.S_TH if column == "twist" else rk.S_OM] = math.nan
    with pytest.raises(SimulationError, match="diverged"):
        w.step(200)
