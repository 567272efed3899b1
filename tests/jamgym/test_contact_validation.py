"""Validation of the contact physics against independent analytic results.

Every reference value is computed here from its closed form (or quoted from the literature);
nothing is compared against numbers produced by jamgym itself.

* Linear spring-dashpot normal impact (pair, wall, and a fixed sphere resting on another
  fixed sphere): restitution and contact duration ``pi / sqrt(k/m* - (c/2m*)^2)``, for the
  restitution and the damping-rate forms.
* Hertz normal impact, Chung & Ooi (2011) tests 1 and 2: maximum overlap, peak force and
  contact time against the Hertz closed forms (and test 1 against the published numbers).
* Oblique impact with Coulomb friction, Chung & Ooi test 4 (gross sliding): tangential
  restitution ``1 - mu (1 + e_n) / tan(theta)`` and rebound spin
  ``2.5 mu (1 + e_n) v cos(theta) / R``.
* A sphere on an incline: rolling ``a = 5/7 g sin(theta)`` or sliding
  ``a = g (sin(theta) - mu cos(theta))``, in 3D and 2D.
* Conservation: energy of an elastic frictionless gas in a closed box, linear momentum in a
  periodic box, angular momentum (orbital + spin) of a frictional cluster in free space.
* Extras: rolling-resistance deceleration ``5/7 mu_r g``, a sphere dropped on a conveyor
  (moving wall) ending at ``2/7 U``, tangential contact vibration ``sqrt(3.5 k_t / m)``
  (default ``k_t = 2/7 k_n``; Mindlin ``8 G* sqrt(R delta)``), 2D discs on an incline.

Set ``JAMGYM_VALIDATION_TABLE=path`` to write a Markdown table of every measured value
against its reference (the validation table of docs/validation.md).

Reference: H. Chung and J. Y. Ooi, "Benchmark tests for verifying discrete element
modelling codes at particle impact level", Granular Matter 13 (2011) 643-656.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

import jamgym

G = 9.81
SPHERE_I = 0.4  # I = 0.4 m R^2 for a solid sphere

_ROWS: list[tuple[str, str, float, float]] = []


def _record(test: str, quantity: str, reference: float, measured: float) -> float:
    """Remember one measured value for the validation table; returns its relative error
    (the absolute error when the reference is 0, as for conserved-quantity drifts)."""
    _ROWS.append((test, quantity, float(reference), float(measured)))
    return _err(reference, measured)


def _err(reference: float, measured: float) -> float:
    return abs(measured) if reference == 0.0 else abs(measured / reference - 1.0)


@pytest.fixture(scope="module", autouse=True)
def _write_table():
    yield
    path = os.environ.get("JAMGYM_VALIDATION_TABLE")
    if not path:
        return
    with open(path, "w") as fh:
        fh.write("| test | quantity | reference | measured | rel. error |\n")
        fh.write("|---|---|---|---|---|\n")
        for test, q, ref, meas in _ROWS:
            fh.write(f"| {test} | {q} | {ref:.6g} | {meas:.6g} | {_err(ref, meas):.2e} |\n")


def sphere_mass(radius: float, density: float) -> float:
    return density * 4.0 / 3.0 * math.pi * radius**3


def linear_zeta(e: float) -> float:
    """Damping ratio of a linear spring-dashpot giving restitution e."""
    le = math.log(e)
    return -le / math.sqrt(math.pi**2 + le**2)


def hertz_closed_forms(m_star: float, r_star: float, e_star: float, v: float):
    """Elastic Hertz impact at normal approach speed v: (delta_max, F_max, t_c)."""
    d_max = (15.0 * m_star * v**2 / (16.0 * e_star * math.sqrt(r_star))) ** 0.4
    f_max = 4.0 / 3.0 * e_star * math.sqrt(r_star) * d_max**1.5
    t_c = 2.868 * (m_star**2 / (r_star * e_star**2 * v)) ** 0.2
    return d_max, f_max, t_c


def _crossings(times: np.ndarray, overlap: np.ndarray) -> tuple[float, float]:
    """Start and end of the (single) interval where ``overlap > 0``, linearly interpolated."""
    pos = np.flatnonzero(overlap > 0.0)
    assert pos.size > 0, "the particles never touched"
    a, b = pos[0], pos[-1]
    assert a > 0 and b + 1 < overlap.size, "contact not bracketed by the sampled window"
    assert pos.size == b - a + 1, "more than one contact interval"
    t1 = times[a - 1] + (times[a] - times[a - 1]) * overlap[a - 1] / (overlap[a - 1] - overlap[a])
    t2 = times[b] + (times[b + 1] - times[b]) * overlap[b] / (overlap[b] - overlap[b + 1])
    return t1, t2


def normal_impact(contact, radius, density, v, dt, n_steps, wall: bool, with_force=False,
                  fixed_base=False):
    """Head-on impact along x at closing speed v, stepping one step at a time.

    Pair: two equal spheres, +v/2 and -v/2. Wall: one sphere at -v onto the plane x = 0.
    ``fixed_base``: the sphere hits a fixed sphere that itself touches a second fixed sphere.
    Returns (times, overlaps, peak normal force, relative rebound velocity / v).
    """
    world = jamgym.World(dim=3, dt=dt, contact=contact, integrator="verlet")
    gap = 5.5 * v * dt  # start a few steps before touching
    r = radius
    if wall:
        world.add_particles([[r + gap, 0.0, 0.0]], r, density, velocities=[[-v, 0.0, 0.0]])
        world.add_wall([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    elif fixed_base:
        # fixed sphere 0 at the origin touching fixed sphere 1 (overlap 1 % of r)
        world.add_particles([[0.0, 0.0, 0.0], [-1.99 * r, 0.0, 0.0]], r, density, fixed=True)
        world.add_particles([[2 * r + gap, 0.0, 0.0]], r, density, velocities=[[-v, 0.0, 0.0]])
    else:
        world.add_particles([[0.0, 0.0, 0.0], [2 * r + gap, 0.0, 0.0]], r, density,
                            velocities=[[0.5 * v, 0.0, 0.0], [-0.5 * v, 0.0, 0.0]])
    times = np.empty(n_steps)
    overlaps = np.empty(n_steps)
    f_peak = 0.0
    for s in range(n_steps):
        x = world.positions
        times[s] = world.time
        if wall:
            overlaps[s] = r - x[0, 0]
        else:
            mover = 2 if fixed_base else 1
            overlaps[s] = 2 * r - (x[mover, 0] - x[0, 0])
        if with_force and overlaps[s] > 0.0:
            c = world.wall_contacts() if wall else world.contacts()
            f_peak = max(f_peak, float(c.normal_forces.max()))
        world.step(1)
    vel = world.velocities
    if wall:
        rebound = vel[0, 0] / v
    elif fixed_base:
        rebound = vel[2, 0] / v
    else:
        rebound = (vel[1, 0] - vel[0, 0]) / v
    return times, overlaps, f_peak, rebound


# ------------------------------------------------------------------ 1. linear normal impact
R_LIN, RHO_LIN, K_LIN, V_LIN = 0.01, 2500.0, 1.0e5, 0.5


@pytest.mark.parametrize("target", ["pair", "wall", "fixed_base"])
@pytest.mark.parametrize("e", [0.2, 0.5, 0.8, 1.0])
def test_linear_restitution_and_duration(e, target):
    m = sphere_mass(R_LIN, RHO_LIN)
    m_star = m / 2 if target == "pair" else m  # wall and fixed sphere: infinite mass
    zeta = linear_zeta(e)
    c = 2.0 * zeta * math.sqrt(K_LIN * m_star)
    t_c = math.pi / math.sqrt(K_LIN / m_star - (c / (2.0 * m_star)) ** 2)
    dt = t_c / 2000.0
    cm = jamgym.ContactModel(model="linear", stiffness=K_LIN, restitution=e, friction=0.0)
    times, ov, _, rebound = normal_impact(cm, R_LIN, RHO_LIN, V_LIN, dt, 2100,
                                          wall=target == "wall",
                                          fixed_base=target == "fixed_base")
    t1, t2 = _crossings(times, ov)
    name = f"linear {target} e={e}"
    _record(name, "restitution", e, rebound)
    assert abs(rebound - e) <= 0.01
    assert _record(name, "contact time (s)", t_c, t2 - t1) <= 0.01


@pytest.mark.parametrize("target", ["pair", "wall"])
@pytest.mark.parametrize("gamma_n", [20.0, 200.0, 1000.0])
def test_linear_damping_rate_form(gamma_n, target):
    m = sphere_mass(R_LIN, RHO_LIN)
    m_star = m / 2 if target == "pair" else m
    c = m_star * gamma_n  # LAMMPS gamma_n convention
    zeta = c / (2.0 * math.sqrt(K_LIN * m_star))
    assert zeta < 1.0
    e_ref = math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta**2))
    t_c = math.pi / math.sqrt(K_LIN / m_star - (c / (2.0 * m_star)) ** 2)
    dt = t_c / 2000.0
    cm = jamgym.ContactModel(model="linear", stiffness=K_LIN, damping_rate=gamma_n,
                             friction=0.0)
    times, ov, _, rebound = normal_impact(cm, R_LIN, RHO_LIN, V_LIN, dt, 2100,
                                          wall=target == "wall")
    t1, t2 = _crossings(times, ov)
    name = f"linear {target} gamma_n={gamma_n:g}/s"
    assert abs(rebound - e_ref) <= 0.01
    _record(name, "restitution", e_ref, rebound)
    assert _record(name, "contact time (s)", t_c, t2 - t1) <= 0.01


# ------------------------------------------------------------------ 2. Hertz normal impact
def _hertz_impact(radius, E, nu, rho, v, wall):
    m = sphere_mass(radius, rho)
    if wall:  # rigid wall
        e_star, r_star, m_star = E / (1.0 - nu**2), radius, m
    else:  # two identical spheres
        e_star, r_star, m_star = E / (2.0 * (1.0 - nu**2)), radius / 2.0, m / 2.0
    d_max, f_max, t_c = hertz_closed_forms(m_star, r_star, e_star, v)
    dt = t_c / 2000.0
    cm = jamgym.ContactModel(model="hertz", youngs_modulus=E, poisson_ratio=nu,
                             restitution=1.0, friction=0.0)
    times, ov, f_peak, rebound = normal_impact(cm, radius, rho, v, dt, 2100, wall=wall,
                                               with_force=True)
    t1, t2 = _crossings(times, ov)
    return (d_max, f_max, t_c), (float(ov.max()), f_peak, t2 - t1, rebound)


def test_hertz_chung_ooi_test1_glass_spheres():
    """Two glass spheres, R = 10 mm, E = 48 GPa, nu = 0.2, closing speed 20 m/s."""
    (d_ref, f_ref, t_ref), (d, f, t, e) = _hertz_impact(0.01, 48e9, 0.2, 2800.0, 20.0, False)
    # the closed forms reproduce the published numbers
    assert abs(d_ref / 274.1e-6 - 1) <= 0.01
    assert abs(f_ref / 10.70e3 - 1) <= 0.01
    assert abs(t_ref / 40.3e-6 - 1) <= 0.01
    name = "Hertz C&O test 1 (glass pair, 20 m/s)"
    assert _record(name, "max overlap (m) vs paper", 274.1e-6, d) <= 0.01
    assert _record(name, "peak force (N) vs paper", 10.70e3, f) <= 0.01
    assert _record(name, "contact time (s) vs paper", 40.3e-6, t) <= 0.01
    assert _record(name, "max overlap (m) vs closed form", d_ref, d) <= 0.01
    assert _record(name, "peak force (N) vs closed form", f_ref, f) <= 0.01
    assert _record(name, "contact time (s) vs closed form", t_ref, t) <= 0.01
    assert _record(name, "restitution (elastic)", 1.0, e) <= 1e-3


@pytest.mark.parametrize("material, E, nu, rho", [
    ("Al alloy", 70e9, 0.33, 2699.0),
    ("Mg alloy", 40e9, 0.35, 1800.0),
])
def test_hertz_chung_ooi_test2_sphere_on_wall(material, E, nu, rho):
    """Sphere R = 0.1 m at 0.2 m/s onto a rigid wall."""
    (d_ref, f_ref, t_ref), (d, f, t, e) = _hertz_impact(0.1, E, nu, rho, 0.2, True)
    name = f"Hertz C&O test 2 ({material} on wall)"
    assert _record(name, "max overlap (m)", d_ref, d) <= 0.01
    assert _record(name, "peak force (N)", f_ref, f) <= 0.01
    assert _record(name, "contact time (s)", t_ref, t) <= 0.01
    assert _record(name, "restitution (elastic)", 1.0, e) <= 1e-3


# ------------------------------------------------------------------ 3. oblique impact
R_OB, E_OB, NU_OB, RHO_OB, MU_OB, EN_OB, V_OB = 2.55e-3, 380e9, 0.23, 4000.0, 0.092, 0.98, 3.9


def _oblique(theta_deg, model="hertz", dim=3, pair=False, stiffness=None, youngs=E_OB):
    """Impact at speed V_OB, angle theta from the normal; returns (e_n, v_t'/v_t, spin)."""
    th = math.radians(theta_deg)
    vn, vt = V_OB * math.cos(th), V_OB * math.sin(th)
    m = sphere_mass(R_OB, RHO_OB)
    m_star = m / 2 if pair else m
    if model == "hertz":
        cm = jamgym.ContactModel(model="hertz", youngs_modulus=youngs, poisson_ratio=NU_OB,
                                 restitution=EN_OB, friction=MU_OB)
        e_star = youngs / (1 - NU_OB**2) / (2 if pair else 1)
        t_c = hertz_closed_forms(m_star, R_OB / (2 if pair else 1), e_star, vn)[2]
    else:
        cm = jamgym.ContactModel(model="linear", stiffness=stiffness, restitution=EN_OB,
                                 friction=MU_OB)
        t_c = math.pi * math.sqrt(m_star / stiffness)
    dt = t_c / 1000.0
    world = jamgym.World(dim=dim, dt=dt, contact=cm, integrator="verlet")
    z0 = R_OB + 3.5 * vn * dt  # normal along the last axis
    if pair:  # sphere 1 (above) moves down-right, sphere 0 (below) up-left: closing vn
        x0 = np.zeros((2, dim))
        x0[1, -1] = 2 * R_OB + 3.5 * vn * dt
        v0 = np.zeros((2, dim))
        v0[0, 0], v0[0, -1] = -vt / 2, vn / 2
        v0[1, 0], v0[1, -1] = vt / 2, -vn / 2
        world.add_particles(x0, R_OB, RHO_OB, velocities=v0)
    else:
        p = np.zeros(dim)
        p[-1] = z0
        v = np.zeros(dim)
        v[0], v[-1] = vt, -vn
        world.add_particles([p], R_OB, RHO_OB, velocities=[v])
        nrm = np.zeros(dim)
        nrm[-1] = 1.0
        world.add_wall(np.zeros(dim), nrm)
    for _ in range(100):  # until separated and receding
        world.step(int(0.5 * t_c / dt))
        vel = world.velocities
        if pair:
            gap = world.positions[1, -1] - world.positions[0, -1] - 2 * R_OB
            if gap > 0 and vel[1, -1] - vel[0, -1] > 0:
                break
        elif world.positions[0, -1] > R_OB and vel[0, -1] > 0:
            break
    else:
        raise AssertionError("the sphere did not rebound")
    om = world.angular_velocities
    # spin about the axis normal to the plane of incidence (+y in 3D, -z in 2D)
    spin = (om[:, 1] if dim == 3 else -om).copy()
    if pair:
        e_n = (vel[1, -1] - vel[0, -1]) / vn
        t_ratio = (vel[1, 0] - vel[0, 0]) / vt
        assert abs(spin[0] - spin[1]) <= 1e-9 * abs(spin[0])  # symmetric spins
        return e_n, t_ratio, spin[1]
    return vel[0, -1] / vn, vel[0, 0] / vt, spin[0]


@pytest.mark.parametrize("theta_deg", [40, 45, 50, 60, 70, 80])
def test_oblique_impact_chung_ooi_test4_gross_sliding(theta_deg):
    """Alumina sphere on a rigid wall, 3.9 m/s: gross sliding for theta >= 40 degrees."""
    th = math.radians(theta_deg)
    e_n, t_ratio, spin = _oblique(theta_deg)
    name = f"oblique Hertz C&O test 4 theta={theta_deg}"
    assert abs(e_n - EN_OB) <= 0.01
    _record(name, "normal restitution", EN_OB, e_n)
    # rigid-body impulse theory with the measured normal restitution
    assert math.tan(th) > 3.5 * MU_OB * (1 + e_n)  # gross sliding throughout
    t_ref = 1.0 - MU_OB * (1.0 + e_n) / math.tan(th)
    w_ref = 2.5 * MU_OB * (1.0 + e_n) * V_OB * math.cos(th) / R_OB
    assert _record(name, "v_t'/v_t", t_ref, t_ratio) <= 0.02
    assert _record(name, "rebound spin (rad/s)", w_ref, spin) <= 0.02


@pytest.mark.parametrize("case", ["linear 3D wall", "Hertz 2D wall", "Hertz 3D pair"])
@pytest.mark.parametrize("theta_deg", [45, 70])
def test_oblique_impact_variants(case, theta_deg):
    """Same theory for the linear model, in 2D, and for two equal spheres.

    For a pair with closing speed v (components v_n, v_t relative), each sphere takes the
    impulse mu J_n, J_n = m* (1 + e_n) v_n with m* = m/2: the relative tangential velocity
    ratio is the same 1 - mu (1 + e_n) / tan(theta), each spin is 1.25 mu (1 + e_n) v_n / R.

    Impulse theory assumes the normal does not turn during the contact. Against a wall it
    does not; for a pair the line of centres turns by about v_t t_c / 2R during the contact
    (6e-3 rad at 70 degrees for alumina), which alone (friction or not) moves e_n measured
    along the initial normal to 0.963 at 70 degrees and 0.977 at 45 degrees. The pair case
    therefore uses a 10^4 times stiffer material (40 times shorter contact), where the
    rigid-body limit holds.
    """
    th = math.radians(theta_deg)
    if case == "linear 3D wall":
        # stiff enough that the lever arm R - delta stays within 0.6 % of R
        res = _oblique(theta_deg, model="linear", stiffness=1e7)
        spin_factor = 2.5
    elif case == "Hertz 2D wall":
        res = _oblique(theta_deg, dim=2)
        spin_factor = 2.5
    else:
        res = _oblique(theta_deg, pair=True, youngs=1e4 * E_OB)
        spin_factor = 1.25
    e_n, t_ratio, spin = res
    name = f"oblique {case} theta={theta_deg}"
    assert abs(e_n - EN_OB) <= 0.01
    _record(name, "normal restitution", EN_OB, e_n)
    t_ref = 1.0 - MU_OB * (1.0 + e_n) / math.tan(th)
    w_ref = spin_factor * MU_OB * (1.0 + e_n) * V_OB * math.cos(th) / R_OB
    assert _record(name, "v_t'/v_t", t_ref, t_ratio) <= 0.02
    assert _record(name, "rebound spin (rad/s)", w_ref, spin) <= 0.02


# ------------------------------------------------------------------ 4. incline
@pytest.mark.parametrize("model, dim, theta_deg, mu", [
    ("linear", 3, 20, 0.5),   # rolls: tan 20 = 0.36 < 1.75
    ("linear", 3, 45, 0.5),   # rolls: 1.00 < 1.75
    ("linear", 3, 65, 0.5),   # slides: 2.14 > 1.75
    ("linear", 3, 30, 0.2),   # rolls: 0.58 < 0.70
    ("linear", 3, 40, 0.2),   # slides: 0.84 > 0.70
    ("hertz", 3, 30, 0.2),
    ("hertz", 3, 40, 0.2),
    ("hertz", 3, 45, 0.5),
    ("linear", 2, 30, 0.2),
    ("linear", 2, 40, 0.2),
    ("hertz", 2, 30, 0.2),
])
def test_sphere_on_incline(model, dim, theta_deg, mu):
    R, rho = 0.01, 2500.0
    th = math.radians(theta_deg)
    m = sphere_mass(R, rho)
    if model == "linear":
        k = 1e5
        # tangential damping only damps the start-up slip oscillation (zero in pure rolling)
        cm = jamgym.ContactModel(model="linear", stiffness=k, restitution=0.3, friction=mu,
                                 tangential_damping_rate=200.0)
        delta0 = m * G * math.cos(th) / k
    else:
        E, nu = 1e8, 0.3
        cm = jamgym.ContactModel(model="hertz", youngs_modulus=E, poisson_ratio=nu,
                                 restitution=0.3, friction=mu)
        delta0 = (3 * m * G * math.cos(th) / (4 * E / (1 - nu**2) * math.sqrt(R))) ** (2 / 3)
    if dim == 3:
        n = np.array([math.sin(th), 0.0, math.cos(th)])
        s = np.array([math.cos(th), 0.0, -math.sin(th)])  # down the slope
        gravity = [0.0, 0.0, -G]
    else:
        n = np.array([math.sin(th), math.cos(th)])
        s = np.array([math.cos(th), -math.sin(th)])
        gravity = [0.0, -G]
    dt = 2e-5  # contact period 2 pi sqrt(m/k_n) ~ 2e-3 s: ~100 steps per oscillation
    world = jamgym.World(dim=dim, dt=dt, gravity=gravity, contact=cm, integrator="verlet")
    # start at rest with the static normal overlap, so no normal bounce
    world.add_particles([n * (R - delta0)], R, rho)
    world.add_wall(np.zeros(dim), n)
    T, n_samp = 0.4, 200
    every = int(round(T / dt / n_samp))
    t = np.empty(n_samp)
    v = np.empty(n_samp)
    for q in range(n_samp):
        world.step(every)
        t[q] = world.time
        v[q] = world.velocities[0] @ s
    assert len(world.wall_contacts().pairs) == 1  # still on the slope
    sel = t > 0.25 * T  # skip the start-up transient of the tangential spring
    a = np.polyfit(t[sel], v[sel], 1)[0]
    rolls = math.tan(th) < 3.5 * mu
    a_ref = 5.0 / 7.0 * G * math.sin(th) if rolls else G * (math.sin(th) - mu * math.cos(th))
    name = (f"incline {model} {dim}D theta={theta_deg} mu={mu} "
            f"({'rolling' if rolls else 'sliding'})")
    assert _record(name, "acceleration (m/s^2)", a_ref, a) <= 0.005
    om = world.angular_velocities
    spin = om[0, 1] if dim == 3 else -om[0]
    slip = v[-1] - spin * R
    if rolls:
        assert abs(slip) <= 1e-3 * v[-1]
    else:
        assert slip > 0.1 * v[-1]


# ------------------------------------------------------------------ 5. conservation
def _lattice(n, length, dim, rng, rmax):
    """n jittered lattice sites in [0, length]^dim that keep spheres of radius rmax apart."""
    side = int(math.ceil(n ** (1.0 / dim) - 1e-9))
    h = length / side
    assert h > 2.2 * rmax
    g = (np.arange(side) + 0.5) * h
    pts = np.array(np.meshgrid(*([g] * dim), indexing="ij")).reshape(dim, -1).T[:n]
    return pts + rng.uniform(-1, 1, pts.shape) * (0.5 * h - 1.05 * rmax)


@pytest.mark.parametrize("model", ["linear", "hertz"])
def test_energy_conservation_elastic_gas_in_box(model):
    rng = np.random.default_rng(1)
    n, L, R, rho = 200, 0.1, 0.005, 2500.0
    m_star = sphere_mass(R, rho) / 2
    if model == "linear":
        k = 2e3
        cm = jamgym.ContactModel(model="linear", stiffness=k, restitution=1.0, friction=0.0)
        t_c = math.pi * math.sqrt(m_star / k)
    else:
        E, nu = 1e7, 0.3
        cm = jamgym.ContactModel(model="hertz", youngs_modulus=E, poisson_ratio=nu,
                                 restitution=1.0, friction=0.0)
        v_typ = 2.0 * math.sqrt(3.0)  # typical closing speed (2 sigma of |v_rel|)
        t_c = hertz_closed_forms(m_star, R / 2, E / (2 * (1 - nu**2)), v_typ)[2]
    dt = t_c / 100.0  # 100 steps per (pair) contact; wall contacts last sqrt(2) longer
    world = jamgym.World(dim=3, dt=dt, contact=cm, integrator="verlet")
    world.add_particles(_lattice(n, L, 3, rng, R), R, rho, velocities=rng.normal(size=(n, 3)))
    for axis in range(3):
        for side in (0, 1):
            p = np.zeros(3)
            nrm = np.zeros(3)
            p[axis] = side * L
            nrm[axis] = 1.0 if side == 0 else -1.0
            world.add_wall(p, nrm)
    e0 = world.kinetic_energy() + world.potential_energy()
    worst = 0.0
    touching = 0
    for _ in range(20):  # 10^4 steps (100 contact times) in all
        world.step(500)
        e = world.kinetic_energy() + world.potential_energy()
        worst = max(worst, abs(e / e0 - 1))
        touching += len(world.contacts().pairs) + len(world.wall_contacts().pairs)
    assert world.steps == 10_000
    assert touching > 20 * 10  # a busy gas: ~10+ contacts at any sampled time
    _record(f"energy, elastic frictionless gas ({model}, 200 spheres, 6 walls, 1e4 steps)",
            "max relative drift of E", 0.0, worst)
    assert worst <= 1e-4


def test_linear_momentum_periodic_box():
    rng = np.random.default_rng(3)
    n, L, rho = 200, 0.1, 2500.0
    R = rng.uniform(0.004, 0.006, n)
    v0 = rng.normal(size=(n, 3)) + np.array([0.3, -0.2, 0.1])
    w0 = rng.normal(size=(n, 3)) * 100.0
    cm = jamgym.ContactModel(model="linear", stiffness=2e3, restitution=0.7, friction=0.5)
    world = jamgym.World(dim=3, dt=1e-5, contact=cm, integrator="verlet",
                         periodic=[(0.0, L)] * 3)
    world.add_particles(_lattice(n, L, 3, rng, 0.006), R, rho, velocities=v0,
                        angular_velocities=w0)
    m = sphere_mass(1.0, rho) * R**3
    p_ref = (m[:, None] * v0).sum(axis=0)  # analytic: the initial momentum
    scale = float((m[:, None] * np.abs(v0)).sum())
    world.step(10_000)
    ke_ratio = world.kinetic_energy() / (0.5 * (m * (v0**2).sum(1)).sum()
                                         + 0.5 * (SPHERE_I * m * R**2 * (w0**2).sum(1)).sum())
    assert ke_ratio < 0.99  # there were dissipative collisions
    err = float(np.abs(world.momentum() - p_ref).max()) / scale
    _record("linear momentum, periodic box (friction, damping, 1e4 steps)",
            "max drift of P / sum m abs(v)", 0.0, err)
    assert err <= 1e-12


@pytest.mark.parametrize("model, dim", [("linear", 3), ("hertz", 3), ("linear", 2)])
def test_angular_momentum_free_space_with_friction(model, dim):
    """Sum of m x × v + I omega about the origin is conserved (checks the torque arms)."""
    rng = np.random.default_rng(4)
    n, L = 200, 0.1 if dim == 3 else 0.2
    R = rng.uniform(0.004, 0.006, n)
    rho = rng.uniform(2000.0, 3000.0, n)
    offset = np.array([0.02, -0.03, 0.01])[:dim]
    x0 = _lattice(n, L, dim, rng, 0.006) - L / 2 + offset
    v0 = -20.0 * (x0 - offset) + rng.normal(size=(n, dim)) * 0.3  # converging cloud
    w0 = rng.normal(size=(n, 3) if dim == 3 else n) * 100.0
    if model == "linear":
        cm = jamgym.ContactModel(model="linear", stiffness=2e3, restitution=0.7, friction=0.5)
    else:
        cm = jamgym.ContactModel(model="hertz", youngs_modulus=1e7, restitution=0.7,
                                 friction=0.5)
    world = jamgym.World(dim=dim, dt=1e-5, contact=cm, integrator="verlet")
    world.add_particles(x0, R, rho, velocities=v0, angular_velocities=w0)
    m = sphere_mass(1.0, 1.0) * rho * R**3
    inertia = SPHERE_I * m * R**2

    def ang_mom(x, v, w):
        x3 = np.zeros((n, 3))
        v3 = np.zeros((n, 3))
        x3[:, :dim] = x
        v3[:, :dim] = v
        w3 = w if dim == 3 else np.column_stack([np.zeros(n), np.zeros(n), w])
        orbital = m[:, None] * np.cross(x3, v3)
        spin = inertia[:, None] * w3
        return (orbital + spin).sum(axis=0), float(np.abs(orbital).sum() + np.abs(spin).sum())

    l_ref, scale = ang_mom(x0, v0, w0)  # analytic: the initial angular momentum
    touching = 0
    for _ in range(10):
        world.step(1000)
        touching += len(world.contacts().pairs)
    assert touching > 10  # the cloud collided
    l1, _ = ang_mom(world.positions, world.velocities, world.angular_velocities)
    err = float(np.abs(l1 - l_ref).max()) / scale
    _record(f"angular momentum, free cluster ({model} {dim}D, mu=0.5, 1e4 steps)",
            "max drift of L / sum abs(L_i)", 0.0, err)
    assert err <= 1e-12


# ------------------------------------------------------------------ extra analytic checks
def _resting_sphere(model, mu, dim=3, rolling_friction=0.0, restitution=0.3, dt=2e-5,
                    velocity=None, omega=None, wall_velocity=None, R=0.01, rho=2500.0):
    """A sphere resting (static overlap) on the floor wall, gravity -G along the last axis.

    Returns (world, k_n, k_t): the normal and tangential contact stiffness at rest.
    """
    m = sphere_mass(R, rho)
    if model == "linear":
        k = 1e5
        cm = jamgym.ContactModel(model="linear", stiffness=k, restitution=restitution,
                                 friction=mu, rolling_friction=rolling_friction,
                                 tangential_damping_rate=200.0 if restitution < 1 else 0.0)
        delta0 = m * G / k
        k_n, k_t = k, 2.0 / 7.0 * k  # documented default k_t = 2/7 k_n
    else:
        E, nu = 1e8, 0.3
        cm = jamgym.ContactModel(model="hertz", youngs_modulus=E, poisson_ratio=nu,
                                 restitution=restitution, friction=mu,
                                 rolling_friction=rolling_friction)
        e_star = E / (1 - nu**2)  # rigid wall
        g_star = E / (2 * (1 + nu)) / (2 - nu)  # Mindlin, rigid wall: 1/G* = (2 - nu)/G
        delta0 = (3 * m * G / (4 * e_star * math.sqrt(R))) ** (2 / 3)
        k_n = 2 * e_star * math.sqrt(R * delta0)  # dF/d(delta) of Hertz
        k_t = 8 * g_star * math.sqrt(R * delta0)  # Mindlin
    gravity = np.zeros(dim)
    gravity[-1] = -G
    world = jamgym.World(dim=dim, dt=dt, gravity=gravity, contact=cm, integrator="verlet")
    p = np.zeros(dim)
    p[-1] = R - delta0
    kw = {}
    if velocity is not None:
        kw["velocities"] = [velocity]
    if omega is not None:
        kw["angular_velocities"] = [omega]
    world.add_particles([p], R, rho, **kw)
    nrm = np.zeros(dim)
    nrm[-1] = 1.0
    world.add_wall(np.zeros(dim), nrm, velocity=wall_velocity)
    return world, k_n, k_t


@pytest.mark.parametrize("model, mu_r", [("linear", 0.05), ("linear", 0.1), ("hertz", 0.05)])
def test_rolling_resistance_deceleration(model, mu_r):
    """Rolling with a saturated rolling-resistance torque mu_r R F_n decelerates at
    a = -mu_r m g R^2 / (I + m R^2) = -5/7 mu_r g."""
    R, v0 = 0.01, 1.0
    world, _, _ = _resting_sphere(model, 0.5, rolling_friction=mu_r,
                                  velocity=[v0, 0.0, 0.0], omega=[0.0, v0 / R, 0.0])
    t = np.empty(100)
    v = np.empty(100)
    for q in range(100):
        world.step(100)
        t[q] = world.time
        v[q] = world.velocities[0, 0]
    assert v[-1] > 0.5 * v0  # still rolling forward
    sel = t > 0.05
    a = np.polyfit(t[sel], v[sel], 1)[0]
    a_ref = -5.0 / 7.0 * mu_r * G
    assert _record(f"rolling resistance {model} mu_r={mu_r}", "deceleration (m/s^2)",
                   a_ref, a) <= 0.005


@pytest.mark.parametrize("dim", [3, 2])
def test_sphere_dropped_on_conveyor(dim):
    """A sphere at rest on a belt (wall moving tangentially at U) ends rolling at 2/7 U
    (angular momentum about the contact line is conserved), after sliding for
    t = 2 U / (7 mu g)."""
    U, mu = 0.5, 0.3
    wv = np.zeros(dim)
    wv[0] = U
    world, _, _ = _resting_sphere("linear", mu, dim=dim, wall_velocity=wv)
    t_slide = 2 * U / (7 * mu * G)
    world.run(3 * t_slide)
    v = world.velocities[0]
    assert _record(f"sphere on conveyor ({dim}D)", "final speed (m/s)", 2 / 7 * U,
                   v[0]) <= 0.005
    assert abs(v[-1]) < 1e-6


@pytest.mark.parametrize("model", ["linear", "hertz"])
def test_tangential_stiffness_oscillation(model):
    """Small tangential vibration of a resting sphere (no sliding, free to rotate): the
    contact-point displacement u = x - R theta obeys u'' = -k_t (1/m + R^2/I) u, so
    omega = sqrt(3.5 k_t / m); checks k_t = 2/7 k_n (linear) and Mindlin 8 G* sqrt(R delta)
    with G* = G / (2 - nu) for a rigid wall (Hertz)."""
    R, rho = 0.01, 2500.0
    m = sphere_mass(R, rho)
    dt = 1e-6  # ~2000 steps per tangential period
    world, _, k_t = _resting_sphere(model, 10.0, restitution=1.0, dt=dt,
                                    velocity=[1e-4, 0.0, 0.0])
    n_steps = 20000
    t = np.empty(n_steps)
    u_dot = np.empty(n_steps)
    for s in range(n_steps):
        world.step(1)
        t[s] = world.time
        u_dot[s] = world.velocities[0, 0] - world.angular_velocities[0, 1] * R
    zc = np.flatnonzero(np.diff(np.sign(u_dot)) != 0)
    assert zc.size >= 8
    omega = math.pi / np.mean(np.diff(t[zc]))
    omega_ref = math.sqrt(3.5 * k_t / m)
    assert _record(f"tangential vibration ({model})", "angular frequency (rad/s)", omega_ref,
                   omega) <= 0.005


@pytest.mark.parametrize("theta_deg, mu", [(30, 0.3), (50, 0.3)])
def test_disc_on_incline(theta_deg, mu):
    """2D discs (thickness given: I = m r^2 / 2) roll with a = 2/3 g sin(theta) when
    tan(theta) < 3 mu, slide with a = g (sin(theta) - mu cos(theta)) otherwise."""
    R, rho, thick, k = 0.01, 2500.0, 0.005, 1e5
    th = math.radians(theta_deg)
    m = rho * math.pi * R**2 * thick
    cm = jamgym.ContactModel(model="linear", stiffness=k, restitution=0.3, friction=mu,
                             tangential_damping_rate=200.0)
    n = np.array([math.sin(th), math.cos(th)])
    s = np.array([math.cos(th), -math.sin(th)])
    world = jamgym.World(dim=2, dt=2e-5, gravity=[0.0, -G], contact=cm, integrator="verlet",
                         thickness=thick)
    world.add_particles([n * (R - m * G * math.cos(th) / k)], R, rho)
    world.add_wall([0.0, 0.0], n)
    t = np.empty(200)
    v = np.empty(200)
    for q in range(200):
        world.step(100)
        t[q] = world.time
        v[q] = world.velocities[0] @ s
    sel = t > 0.1
    a = np.polyfit(t[sel], v[sel], 1)[0]
    rolls = math.tan(th) < 3.0 * mu
    a_ref = 2.0 / 3.0 * G * math.sin(th) if rolls else G * (math.sin(th) - mu * math.cos(th))
    name = f"disc on incline 2D theta={theta_deg} mu={mu} ({'rolling' if rolls else 'sliding'})"
    assert _record(name, "acceleration (m/s^2)", a_ref, a) <= 0.005


@pytest.mark.parametrize("model", ["linear", "hertz"])
def test_no_resistance_to_spin_about_the_line_of_centres(model):
    # Cundall-Strack contacts resist sliding and (optionally) rolling, not twisting: a
    # sphere squeezed between two others keeps spinning about the line through their
    # centres, without torque. (This is why frictional_jamming_point damps rotations: a
    # two-contact particle's spin about its chord never decays otherwise.) A spin about a
    # perpendicular axis shears both contacts, and their springs turn it round.
    contact = jamgym.ContactModel(model=model, stiffness=1e4, youngs_modulus=1e7,
                                  restitution=0.5, friction=0.5)
    x = np.array([[0.0, 0.0, 0.0], [0.0198, 0.0, 0.0], [0.0396, 0.0, 0.0]])
    spins = {}
    for axis in (0, 1):
        w = jamgym.World(dim=3, dt=1e-6, contact=contact)
        w.add_particles(x, 0.01, density=2500.0, fixed=[True, False, True])
        omega = np.zeros(3)
        omega[axis] = 10.0
        w.set_angular_velocities([1], omega[None, :])
        w.step(2000)
        spins[axis] = w.angular_velocities[1].copy()
        if axis == 0:
            assert np.abs(w.torques[1]).max() < 1e-15
            assert len(w.contacts().pairs) == 2
    assert spins[0] == pytest.approx([10.0, 0.0, 0.0], abs=1e-12)
    assert abs(spins[1][1] - 10.0) > 1.0
