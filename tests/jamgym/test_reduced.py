"""The planar reduced-order segment against analytic truth.

Beam theory (static tip deflection, first natural frequency), a hand-computed
moment-curvature loop of the elastoplastic hinge, the closed-form residual shape after
shape locking, stability at control-rate steps, energy conservation, exact state restore
and input validation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from jamgym import ReducedConfig, ReducedSegment, SegmentConfig, SimulationError
from jamgym.kernels.reduced import confinement, confinement_energy, return_map

CORE = SegmentConfig(sleeve=False)  # the default core: L = 0.15 m, r = 5 mm, E = 1 MPa
NO_G = (0.0, 0.0)


def bare(**kw) -> ReducedConfig:
    """The bare default core (no sleeve), no gravity, no damping."""
    kw = {"gravity": NO_G, "damping_rate": 0.0, "bending_retardation": 0.0,
          "axial_retardation": 0.0, **kw}
    return ReducedConfig.from_segment(CORE, **kw)


def jammed(**kw) -> ReducedConfig:
    """The placeholder sleeve law, no gravity, no shortening (geometry of the DEM default)."""
    kw = {"gravity": NO_G, "shortening_jammed": 0.0, "shortening_time": 0.0, **kw}
    return ReducedConfig(**kw)


def quasi_static(seg: ReducedSegment, force: float, steps: int = 20) -> None:
    """Ramp the tip force along the normal to ``force`` (N) in ``steps`` implicit-Euler steps
    (with dt >> the first period each step is a static solve), then settle."""
    f0 = seg._tip_force @ seg.normal
    for k in range(1, steps + 1):
        seg.set_tip_force((f0 + (force - f0) * k / steps) * seg.normal)
        seg.step(1)
    seg.step(10)


def test_from_segment_matches_the_dem_core():
    cfg = ReducedConfig.from_segment(CORE)
    assert cfg.length == CORE.length and cfg.n_nodes == CORE.n_core
    assert cfg.core_EI == CORE.EI and cfg.core_EA == CORE.EA
    assert cfg.mass == pytest.approx(CORE.core_density * CORE.area * CORE.length, rel=1e-12)
    assert cfg.sleeve_EI(1.0) == 0.0 and cfg.yield_moment(1.0) == 0.0
    seg = ReducedSegment(cfg)
    assert seg.dim == 2 and seg.mass == cfg.mass
    np.testing.assert_allclose(seg.normal, [1.0, 0.0])  # left normal of the axis (0, -1)
    np.testing.assert_allclose(seg.tip_position(), [0.0, -CORE.length], atol=1e-15)
    np.testing.assert_allclose(seg.tendon_anchor, [CORE.outer_radius, 0.0])


def test_static_tip_deflection_matches_euler_bernoulli():
    """(1) Sleeve stiffness 0: the tip deflection under F = 1e-4 N is F L^3 / (3 EI) within
    1 % (measured +0.12 %: the chain's trapezoidal sum of (L - s)^2, +dx^2 / (2 L^2) =
    +0.125 %, and the geometric nonlinearity)."""
    cfg = bare(dt=1.0)  # a one-second implicit-Euler step is a static solve here
    seg = ReducedSegment(cfg)
    F = 1e-4
    seg.set_tip_force(F * seg.normal)
    seg.step(40)
    exact = F * cfg.length**3 / (3.0 * cfg.core_EI)
    err = seg.tip_deflection() / exact - 1.0
    assert abs(err) < 0.01, err
    assert abs(err - 1.0 / (2 * (cfg.n_nodes - 1) ** 2)) < 5e-4, err  # the discrete chain
    # every hinge carries the moment of the tip force about it
    x = seg.core_positions()
    arm = (x[-1] - x[:-1]) @ seg.frame[0]
    np.testing.assert_allclose(cfg.core_EI * seg.curvature(), F * arm, rtol=1e-5)


@pytest.mark.parametrize("kn", [0.0, 1e-6, 0.3, 2.0, 40.0, 1e4])
@pytest.mark.parametrize("mc", [3e-3, math.inf])
def test_confinement_law_and_its_energy(kn, mc):
    """The confinement moment is ``mc tanh(eib kn / mc)`` (``mc`` infinite: ``eib kn``),
    its secant and tangent are ``M / kn`` and ``dM/dkn``, and the energy's derivative is
    the moment (central differences; the energy's series and log forms meet at x = 0.01)."""
    eib = 0.01
    m, sec, tan = confinement(kn, eib, mc)
    want = eib * kn if mc == math.inf else mc * math.tanh(eib * kn / mc)
    assert m == pytest.approx(want, rel=1e-14, abs=1e-300)
    assert sec == pytest.approx(m / kn if kn > 0 else eib, rel=1e-7)
    h = 1e-6 * max(kn, 1e-3)
    num = (confinement(kn + h, eib, mc)[0] - confinement(max(kn - h, 0.0), eib, mc)[0]) \
        / (kn + h - max(kn - h, 0.0))
    assert tan == pytest.approx(num, rel=1e-6, abs=1e-12)
    if kn > 0:
        de = (confinement_energy(kn + h, eib, mc) - confinement_energy(kn - h, eib, mc)) / (2 * h)
        assert de == pytest.approx(m, rel=1e-6)
    assert confinement(kn, 0.0, mc) == (0.0, 0.0, 0.0)
    if mc < math.inf:
        assert m <= mc
        x = 0.01 * mc / eib  # where the energy switches from its series to log cosh
        lo = confinement_energy(x * (1 - 1e-12), eib, mc)
        hi = confinement_energy(x * (1 + 1e-12), eib, mc)
        assert hi == pytest.approx(lo, rel=1e-9)


@pytest.mark.parametrize("mc", [2e-3, math.inf])
def test_confinement_balances_the_tip_load_at_equilibrium(mc):
    """Core plus confinement (``EI_B`` 20 times the core's), no sleeve, no gravity: a tip
    force across the axis ramped quasi-statically to 1.5 ``M_c / L`` bends the chain far
    into saturation at the base (past 0.95 ``M_c``; the core carries the rest). At
    equilibrium every hinge's moment by
    the law, ``(EI_c + M_c tanh(EI_B kappa / M_c) / kappa) kappa``, times ``1 +
    tan^2(phi/2)`` (the discrete curvature ``2 tan(phi/2) / lbar``'s derivative), equals
    the moment of the tip force about the hinge, ``(x_tip - x_i) x F`` (exact statics, any
    deflection), to 1e-6; ``M_c`` infinite: the linear ``EI_c + EI_B``."""
    eib = 20 * CORE.EI
    cfg = bare(dt=1.0, confinement_EI=eib, confinement_moment=mc)
    seg = ReducedSegment(cfg)
    F = 1.5 * (2e-3 if mc == math.inf else mc) / cfg.length
    quasi_static(seg, F, steps=40)
    seg.step(20)
    x = seg.core_positions()
    kap = seg.curvature()
    t = kap * seg._lbar / 2.0  # tan(phi/2): kappa = 2 tan(phi/2) / lbar
    law = np.array([(cfg.core_EI + confinement(abs(k), eib, mc)[1]) * k for k in kap])
    fvec = F * seg.normal
    r = x[-1] - x[:-1]
    lever = r[:, 0] * fvec[1] - r[:, 1] * fvec[0]
    np.testing.assert_allclose(law * (1.0 + t * t), lever, rtol=1e-6, atol=1e-9 * abs(lever).max())
    if mc < math.inf:  # the confinement saturated at the base, not near the tip
        assert confinement(abs(kap[0]), eib, mc)[0] > 0.95 * mc
        assert confinement(abs(kap[-1]), eib, mc)[0] < 0.1 * mc


@pytest.mark.parametrize("added", [0.0, 1.0])
def test_first_natural_frequency_matches_euler_bernoulli(added):
    """(2) Free vibration of the bare cantilever (implicit midpoint, no damping, dt = 1 ms):
    f1 within 3 % of 1.875^2 / (2 pi) sqrt(EI / (m L^3)) with m the lumped core mass
    (measured: 1.8956 Hz against 1.9008 Hz, -0.27 %); with an added (inertial) mass of
    ``added`` times the mass, m + added (the static shape is the same: it has no weight)."""
    cfg = bare(dt=1e-3, integrator="midpoint")
    cfg = cfg.with_(added_mass=added * cfg.mass)
    seg = ReducedSegment(cfg)
    # start from the static shape under a small tip force (97 % first mode)
    stat = ReducedSegment(bare(dt=1.0, added_mass=added * cfg.mass))
    stat.set_tip_force(1e-4 * stat.normal)
    stat.step(40)
    st = seg.get_state()
    st["x"] = stat.core_positions()
    seg.set_state(st)
    n = int(6000 * math.sqrt(1.0 + added)) + 1
    tip = np.empty(n)
    for k in range(n):
        seg.step(1)
        tip[k] = seg.tip_deflection()
    t = (np.arange(n) + 1) * cfg.dt
    s = np.sign(tip)
    idx = np.flatnonzero(s[1:] != s[:-1])
    tz = t[idx] - tip[idx] * cfg.dt / (tip[idx + 1] - tip[idx])  # linear interpolation
    f = 0.5 * (len(tz) - 1) / (tz[-1] - tz[0])
    m = cfg.mass + cfg.added_mass
    f_eb = 1.8751**2 / (2 * math.pi) * math.sqrt(cfg.core_EI / (m * cfg.length**3))
    assert len(tz) >= 20
    assert abs(f / f_eb - 1.0) < 0.03, f"f1 = {f:.5g} Hz, Euler-Bernoulli {f_eb:.5g} Hz"


def test_return_mapping_reproduces_the_hand_computed_loop():
    """(3) One hinge, EI_s = 2, H = 0.5 (hardening ratio 0.2), M_y = 0.1: elastic to
    kappa_y = 0.05, slope r EI_s = 0.4 beyond, unloading with slope EI_s, zero moment at the
    residual curvature kappa_p = (EI_s kappa_max - M_y) / (EI_s + H) = 0.12, reverse yield at
    sigma = H kappa_p - M_y = -0.04 (Bauschinger)."""
    eis, r, my = 2.0, 0.2, 0.1
    hard = r * eis / (1 - r)
    assert hard == pytest.approx(0.5)
    path = np.concatenate([np.linspace(0, 0.2, 401), np.linspace(0.2, -0.2, 801)[1:]])
    kp = q = 0.0
    sig = np.empty(len(path))
    tang = np.empty(len(path))
    kps = np.empty(len(path))
    for i, k in enumerate(path):
        sig[i], tang[i], kp, q = return_map(k, kp, q, eis, hard, my)
        kps[i] = kp

    def hand(k_):  # the closed-form loop
        if k_ <= 0.05 and k_ >= 0:
            return eis * k_
        if k_ >= 0:
            return my + r * eis * (k_ - 0.05)
        raise AssertionError

    up = path[:401]
    np.testing.assert_allclose(sig[:401], [hand(k) for k in up], atol=1e-12)
    np.testing.assert_allclose(sig[400], 0.16, atol=1e-12)
    np.testing.assert_allclose(kps[400], 0.12, atol=1e-12)
    down = path[401:]
    i0 = 401 + int(np.argmin(np.abs(down - 0.12)))
    assert path[i0] == pytest.approx(0.12) and abs(sig[i0]) < 1e-12  # residual curvature
    el = (down >= 0.10 + 1e-9)
    np.testing.assert_allclose(sig[401:][el], eis * (down[el] - 0.12), atol=1e-12)
    np.testing.assert_allclose(tang[401:][el], eis)
    # reverse yield at kappa = 0.10 (sigma = -0.04), then slope r EI_s down to -0.2
    pl = down <= 0.10 - 1e-9
    np.testing.assert_allclose(sig[401:][pl], -0.04 + r * eis * (down[pl] - 0.10), atol=1e-12)
    np.testing.assert_allclose(tang[401:][pl], r * eis)
    # one big step lands on the same state (radial path, linear hardening)
    s1, _, kp1, q1 = return_map(0.2, 0.0, 0.0, eis, hard, my)
    assert (s1, kp1, q1) == pytest.approx((0.16, 0.12, 0.12), abs=1e-15)


def _hinge_closed_form(cfg: ReducedConfig, M: np.ndarray):
    """Monotonic loading of a core + sleeve hinge to the moment M: curvature and plastic
    curvature (closed form)."""
    eic, eis = cfg.core_EI, cfg.sleeve_EI(1.0)
    hard, my = cfg.hardening_modulus(1.0), cfg.yield_moment(1.0)
    k_el = M / (eic + eis)
    k_pl = (M - my + hard * my / (eis + hard)) / (eic + hard * eis / (eis + hard))
    yielded = eis * k_el > my
    kap = np.where(yielded, k_pl, k_el)
    kp = np.where(yielded, (eis * kap - my) / (eis + hard), 0.0)
    return kap, kp


def _chain_tip(cfg: ReducedConfig, kappa: np.ndarray) -> float:
    """Tip deflection of the discrete chain with hinge curvatures ``kappa``."""
    lbar = np.full(cfg.n_nodes - 1, cfg.dx)
    lbar[0] *= 0.5
    ang = np.cumsum(2.0 * np.arctan(0.5 * kappa * lbar))
    return float(cfg.dx * np.sin(ang).sum())


def test_shape_locking_matches_the_plastic_curvature_prediction():
    """(4) Jammed: a tip force beyond yield, removed: the residual tip deflection is the
    closed-form one (hinge by hinge, residual kappa = EI_s kappa_p / (EI_c + EI_s)) within
    5 % (measured: -0.19 %; the loaded deflection -0.20 % of its closed form, 9 hinges
    yielded); it stays while jammed; vented, the segment returns to straight."""
    cfg = jammed(dt=0.5)  # each implicit-Euler step a static solve (first period 0.24 s)
    seg = ReducedSegment(cfg)
    seg.set_vacuum(1.0)
    F = 0.06  # N: base moment 9e-3 N m, yield of the hinge at 5.1e-3 N m
    quasi_static(seg, F)
    s = np.arange(cfg.n_nodes - 1) * cfg.dx
    kap, kp = _hinge_closed_form(cfg, F * (cfg.length - s))
    assert (kp > 0).sum() >= 5  # several hinges yielded
    loaded = seg.tip_deflection()
    assert loaded == pytest.approx(_chain_tip(cfg, kap), rel=0.03)
    np.testing.assert_allclose(seg.plastic_curvature()[:3], kp[:3], rtol=0.05)
    quasi_static(seg, 0.0)
    eic, eis = cfg.core_EI, cfg.sleeve_EI(1.0)
    predicted = _chain_tip(cfg, eis * kp / (eic + eis))
    residual = seg.tip_deflection()
    assert residual > 0.1 * loaded
    assert residual == pytest.approx(predicted, rel=0.05), (residual, predicted)
    # locked: it stays there (dynamic steps, 1 s)
    dyn = ReducedSegment(jammed(dt=1e-2))
    dyn.set_state({**seg.get_state(), "config": dyn.config, "steps": 0})
    dyn.run(1.0)
    assert dyn.tip_deflection() == pytest.approx(residual, rel=1e-3)
    # vented: the sleeve forgets, the elastic core straightens the segment
    seg.set_vacuum(0.0)
    seg.step(20)
    assert abs(seg.tip_deflection()) < 1e-3 * residual
    assert np.abs(seg.sleeve_moment()).max() < 1e-9


@pytest.mark.parametrize("dt", [1e-3, 1e-2, 5e-2])
def test_stable_at_control_rate_steps_at_full_vacuum(dt):
    """(5) Full vacuum, gravity, payload, placeholder damping: free vibration after a tip
    force is released decays and stays finite at dt = 1e-3 and 1e-2 s (the explicit bound
    of the jammed hinges, 2 sqrt(m / (16 EI / dx^3)), is 1.7e-4 s; 5e-2 s also runs)."""
    cfg = ReducedConfig(dt=dt)
    eib = cfg.core_EI + cfg.sleeve_EI(1.0)
    explicit = 2 * math.sqrt(cfg.mass / (cfg.n_nodes - 1) / (16 * eib / cfg.dx**3))
    assert dt > 5 * explicit
    seg = ReducedSegment(cfg)
    seg.set_vacuum(1.0)
    seg.set_payload(0.02)
    seg.run(0.5)
    rest = seg.tip_deflection()
    seg.set_tip_force(0.03 * seg.normal)  # applied at once: it may overshoot past yield
    seg.run(0.5)
    amp0 = abs(seg.tip_deflection() - rest)
    assert amp0 > 5e-4
    seg.set_tip_force((0.0, 0.0))
    n = int(round(4.0 / dt))
    tips = np.empty(n)
    for k in range(n):
        seg.step(1)
        tips[k] = seg.tip_deflection()
    assert np.isfinite(seg.core_positions()).all()
    assert np.abs(tips - rest).max() <= 1.05 * amp0
    w = int(round(0.3 / dt))  # windows longer than a period of the jammed first mode
    first, last = np.ptp(tips[:w]), np.ptp(tips[-w:])
    # measured: 1.5 % at dt = 1e-3 s (the placeholder damping), 1e-5 at 1e-2 s (implicit
    # Euler adds numerical damping, a ratio of about omega dt / 2)
    assert last < 0.05 * first, (first, last)


@pytest.mark.parametrize("added_mass", [0.0, 0.1])
def test_energy_is_conserved_without_damping(added_mass):
    """(6) Implicit midpoint, no damping, jammed and below yield, gravity on: the tip force
    is applied to the straight segment at rest and the segment swings about the loaded
    shape for 50 first periods (12 s, dt = 1e-3 s); the total energy (kinetic, axial,
    bending, gravity, load) stays within 1e-5 of the swing's largest kinetic energy
    (measured: 6e-7 at dt = 1e-3 s; 5e-5 at dt = 1e-2 s)."""
    cfg = ReducedConfig(dt=1e-3, integrator="midpoint", damping_rate=0.0,
                        bending_retardation=0.0, axial_retardation=0.0, shortening_jammed=0.0,
                        added_mass=added_mass)
    seg = ReducedSegment(cfg)
    seg.set_vacuum(1.0)
    seg.set_tip_force(0.012 * seg.normal)  # swings to twice the static moment: below yield
    e0 = seg.energy()["total"]
    scale = 0.0
    drift = 0.0
    for _ in range(120):
        seg.step(100)
        e = seg.energy()
        scale = max(scale, e["kinetic"])
        drift = max(drift, abs(e["total"] - e0))
    assert np.abs(seg.plastic_curvature()).max() == 0.0  # stayed elastic
    assert scale > 1e-5
    assert drift < 1e-5 * scale, f"drift {drift:.3g} J of a swing energy {scale:.3g} J " \
        f"({drift / scale:.2e})"


def test_shortening_follows_the_vacuum_with_its_lag():
    cfg = ReducedConfig(gravity=NO_G, shortening_jammed=0.02, shortening_time=0.05, dt=1e-3)
    seg = ReducedSegment(cfg)
    seg.set_vacuum(1.0)
    seg.run(0.05)
    assert seg.shortening == pytest.approx(0.02 * (1 - math.exp(-1.0)), rel=1e-9)
    seg.run(1.0)
    assert seg.tip_position() @ seg.frame[0] == pytest.approx(cfg.length * (1 - 0.02),
                                                              rel=1e-6)



@pytest.mark.parametrize("compaction", [0.0, 0.4])
def test_compaction_keeps_its_fraction_of_the_peak_shortening(compaction):
    """Jam to full vacuum (strain s), half vacuum, then vent: the strain relaxes to
    ``compaction * s`` (the largest so far), not to the half-vacuum value, and a vented
    tip sits at ``L (1 - compaction s)``; the memory survives get_state/set_state."""
    s = 0.02
    cfg = ReducedConfig(gravity=NO_G, shortening_jammed=s, shortening_exponent=1.0,
                        shortening_time=0.02, compaction=compaction, dt=1e-3)
    seg = ReducedSegment(cfg)
    seg.set_vacuum(1.0)
    seg.run(0.5)
    assert seg.shortening == pytest.approx(s, rel=1e-9)
    seg.set_vacuum(0.5)
    seg.run(0.5)
    assert seg.shortening == pytest.approx(max(0.5 * s, compaction * s), rel=1e-9)
    twin = ReducedSegment(cfg)
    twin.set_state(seg.get_state())
    for g in (seg, twin):
        g.set_vacuum(0.0)
        g.run(1.0)
    assert seg.shortening == pytest.approx(compaction * s, abs=1e-12)
    assert twin.shortening == seg.shortening
    assert seg.tip_position() @ seg.frame[0] == pytest.approx(
        cfg.length * (1 - compaction * s), rel=1e-5)

def test_tendon_bends_toward_its_anchor():
    seg = ReducedSegment(ReducedConfig(gravity=NO_G, dt=0.5))
    seg.set_tendon_tension(0.05)
    seg.step(20)
    assert seg.tip_deflection() > 1e-3  # toward the anchor's side
    np.testing.assert_array_equal(seg.tendon_tensions, [0.05])
    e = seg.energy()
    assert e["load"] == pytest.approx(0.05 * np.linalg.norm(seg.tendon_anchor
                                                            - seg.tip_position()))


def test_state_restore_continues_bit_for_bit():
    """(7) get_state / set_state: the same trajectory to the last bit, also in another
    segment of the same config; a refused state changes nothing."""
    cfg = ReducedConfig(dt=2e-3)
    a = ReducedSegment(cfg)
    a.set_vacuum(0.7)
    a.set_tip_force((0.03, 0.0))
    a.step(150)
    st = a.get_state()
    a.set_tendon_tension(0.02)
    a.step(100)
    ref = (a.core_positions(), a.core_velocities(), a.plastic_curvature(), a.time)
    for seg in (a, ReducedSegment(cfg)):
        seg.set_state(st)
        seg.set_tendon_tension(0.02)
        seg.step(100)
        np.testing.assert_array_equal(seg.core_positions(), ref[0])
        np.testing.assert_array_equal(seg.core_velocities(), ref[1])
        np.testing.assert_array_equal(seg.plastic_curvature(), ref[2])
        assert seg.time == ref[3]
    other = ReducedSegment(cfg.with_(n_nodes=11))
    before = other.get_state()
    with pytest.raises(ValueError, match="n_nodes=21"):
        other.set_state(st)
    with pytest.raises(ValueError, match=r"state\['x'\]"):
        a.set_state({**st, "x": st["x"][:5]})
    np.testing.assert_array_equal(other.core_positions(), before["x"])


@pytest.mark.parametrize("field, value, match", [
    ("n_nodes", 2, r"ReducedConfig\.n_nodes=2 is outside the valid range \[3,"),
    ("hardening_ratio", 1.0, r"ReducedConfig\.hardening_ratio=1\.0 .*\[0, 1\)"),
    ("dt", -1e-3, r"ReducedConfig\.dt=-0\.001 .*\(0, 1\]"),
    ("sleeve_EI_jammed", float("nan"), r"ReducedConfig\.sleeve_EI_jammed"),
    ("integrator", "rk4", r"ReducedConfig\.integrator='rk4'"),
    ("axis", (0.0, 0.0), r"ReducedConfig\.axis"),
])
def test_bad_config_names_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        ReducedConfig(**{field: value})
    with pytest.raises(TypeError, match="ReducedConfig.mass"):
        ReducedConfig(mass="heavy")


def test_divergence_raises_simulation_error_not_nan():
    seg = ReducedSegment(ReducedConfig(dt=1e-2))
    seg.set_tip_force((1e4, 0.0))
    with pytest.raises(SimulationError, match="reduce dt"):
        seg.run(1.0)
    assert np.isfinite(seg.core_positions()).all()
    with pytest.raises(ValueError, match="vacuum"):
        seg.set_vacuum(1.5)


def test_with_keeps_validation_and_default_gravity_follows_the_axis():
    cfg = ReducedConfig()
    assert cfg.gravity == (0.0, -9.81)
    assert cfg.with_(axis=(1.0, 0.0)).gravity == (9.81, 0.0)
    assert cfg.with_(gravity=NO_G).with_(axis=(1.0, 0.0)).gravity == NO_G
    with pytest.raises(ValueError, match="ReducedConfig.n_nodes"):
        cfg.with_(n_nodes=1)


def test_from_segment_refuses_what_it_cannot_model():
    with pytest.raises(ValueError, match="mass='estimate' is planar only"):
        ReducedConfig.from_segment(SegmentConfig(dim=3), mass="estimate")
    with pytest.raises(TypeError, match="SegmentConfig"):
        ReducedConfig.from_segment(ReducedConfig())


def test_damping_ratio_of_the_first_mode():
    """Rayleigh damping of the bare cantilever: mass-proportional rate alpha and Kelvin-Voigt
    retardation tau give the first mode the damping ratio alpha / (2 w) + tau w / 2
    (implicit midpoint: no numerical damping); measured from the logarithmic decrement
    (0.04062 against 0.04061)."""
    alpha, tau = 0.4, 4e-3
    cfg = bare(dt=1e-3, integrator="midpoint", damping_rate=alpha, bending_retardation=tau)
    seg = ReducedSegment(cfg)
    stat = ReducedSegment(bare(dt=1.0))
    stat.set_tip_force(1e-4 * stat.normal)
    stat.step(40)
    seg.set_state({**seg.get_state(), "x": stat.core_positions()})
    n = 5000
    tip = np.empty(n)
    for k in range(n):
        seg.step(1)
        tip[k] = seg.tip_deflection()
    inner = tip[1:-1]
    peaks = np.flatnonzero((inner > tip[:-2]) & (inner >= tip[2:]) & (inner > 0)) + 1
    peaks = peaks[1:]  # the first swing still carries the higher modes
    period = np.diff(peaks).mean() * cfg.dt
    w = 2 * math.pi / period
    dec = np.log(tip[peaks[:-1]] / tip[peaks[1:]]).mean()
    zeta = dec / math.sqrt(4 * math.pi**2 + dec**2)
    expected = alpha / (2 * w) + tau * w / 2
    assert zeta == pytest.approx(expected, rel=0.03), (zeta, expected)


@pytest.mark.parametrize("added_mass, vacuum", [(0.0, 0.0), (0.05, 0.0), (0.0, 0.5)])
def test_hanging_chain_stretches_under_its_weight(added_mass, vacuum):
    """Axial springs EA(v) / dx: each edge stretches by the weight below it over k (an
    added mass has no weight); the sleeve adds ``sleeve_EA_jammed g_EI(v)`` to EA."""
    cfg = bare(dt=1.0, gravity=(0.0, -9.81), added_mass=added_mass, sleeve_EA_jammed=500.0,
               stiffness_exponent=2.0)
    seg = ReducedSegment(cfg)
    seg.set_vacuum(vacuum)
    seg.set_payload(0.01)
    seg.step(30)
    ea = cfg.core_EA + 500.0 * vacuum**2
    assert cfg.axial_stiffness(vacuum) == pytest.approx(ea, rel=1e-15)
    m = np.full(cfg.n_nodes, cfg.mass / (cfg.n_nodes - 1))
    m[0] *= 0.5
    m[-1] *= 0.5
    m[-1] += 0.01
    below = np.cumsum(m[::-1])[::-1][1:]  # mass below each edge
    stretch = (9.81 * below / (ea / cfg.dx)).sum()
    assert -seg.tip_position()[1] - cfg.length == pytest.approx(stretch, rel=1e-6)
    assert abs(seg.tip_deflection()) < 1e-15


@pytest.mark.parametrize("dt, seed", [(1e-2, 1), (1e-2, 2), (2e-2, 3)])
def test_random_piecewise_constant_loads_run_at_control_rate(dt, seed):
    """Seeded random vacuum (half the time vented), tendon tension up to 1.5 N (the env's
    maximum; vented, the placeholder sleeve lets it curl the segment up to its anchor),
    payload and lateral tip load, each held 0.1-0.4 s, for about 30 s: no error, finite and
    within reach (measured over 8 seeds x 35 s: no failure at dt = 1e-3, 1e-2, 2e-2 and
    5e-2 s, one step in 1,800 split into sub-steps at 2e-2 s)."""
    rng = np.random.default_rng(seed)
    cfg = ReducedConfig(dt=dt)
    seg = ReducedSegment(cfg)
    for _ in range(120):
        seg.set_vacuum(float(rng.random() < 0.5) * rng.random() ** 0.3)
        seg.set_tendon_tension(1.5 * rng.random())
        seg.set_payload(0.05 * rng.random())
        seg.set_tip_force((0.15 * (rng.random() - 0.5), 0.0))
        seg.run(0.02 * rng.integers(5, 20))
        x = seg.core_positions()
        assert np.isfinite(x).all()
        assert np.linalg.norm(x, axis=1).max() < 1.1 * cfg.length


@pytest.mark.parametrize("vacuum", [0.5, 1.0])
def test_static_stiffness_below_yield_is_core_plus_sleeve(vacuum):
    """Below yield the sleeve adds EI_s(v) to the core for good (the hardening memory that
    fades below full vacuum is not used): tip deflection F L^3 / (3 (EI_c + EI_s(v))),
    with the chain's +dx^2 / (2 L^2), within 0.1 % (measured: +0.1250 % before the chain's
    correction at v = 0.5 and 1, i.e. exact to 1e-6 after it)."""
    cfg = jammed(dt=0.5)
    seg = ReducedSegment(cfg)
    seg.set_vacuum(vacuum)
    F = 1e-3  # N: base moment 1.5e-4 N m, yield at >= 2.5e-3 N m
    seg.set_tip_force(F * seg.normal)
    seg.step(60)  # 30 s: the fading rate acts for long
    ei = cfg.core_EI + cfg.sleeve_EI(vacuum)
    exact = F * cfg.length**3 / (3 * ei) * (1 + 1 / (2 * (cfg.n_nodes - 1) ** 2))
    assert seg.tip_deflection() == pytest.approx(exact, rel=1e-3)
    assert np.abs(seg.plastic_curvature()).max() == 0.0


def test_jamming_a_bent_vented_segment_locks_its_shape():
    """Bent by a tip force while vented (the sleeve flows: the core alone holds the load),
    jammed, then released: the core recoils against the now stiff sleeve only to
    kappa' = EI_s(1) kappa / (EI_c + EI_s(1)) = 0.976 kappa at every hinge (closed form,
    within 1 %; measured: the vented bent tip -0.10 % of F L^3 / (3 EI_c), the locked one
    -0.07 % of its closed form, 97.6 % of the bent deflection kept)."""
    cfg = jammed(dt=0.5)
    seg = ReducedSegment(cfg)
    F = 2e-3
    seg.set_tip_force(F * seg.normal)
    seg.step(40)
    bent = seg.tip_deflection()
    exact = F * cfg.length**3 / (3 * cfg.core_EI) * (1 + 1 / (2 * (cfg.n_nodes - 1) ** 2))
    assert bent == pytest.approx(exact, rel=0.01)  # the vented sleeve carries nothing
    seg.set_vacuum(1.0)
    seg.step(2)
    quasi_static(seg, 0.0)
    eic, eis = cfg.core_EI, cfg.sleeve_EI(1.0)
    s = np.arange(cfg.n_nodes - 1) * cfg.dx
    locked = _chain_tip(cfg, F * (cfg.length - s) / eic * eis / (eic + eis))
    assert seg.tip_deflection() == pytest.approx(locked, rel=0.01)
    assert seg.tip_deflection() > 0.95 * bent


def test_step_reduced_batches_bit_for_bit():
    """step_reduced: several segments (also of different sizes) in one parallel call follow
    their serial trajectories to the last bit; a diverging one stops with its error, the
    others go on."""
    from jamgym import step_reduced

    def make(k):
        seg = ReducedSegment(ReducedConfig(dt=5e-3, n_nodes=21 if k < 2 else 11))
        seg.set_vacuum(0.3 * k)
        seg.set_tendon_tension(0.2 * k)
        seg.set_tip_force((0.01 * k, 0.0) if k < 3 else (1e4, 0.0))
        return seg

    serial = [make(k) for k in range(4)]
    batch = [make(k) for k in range(4)]
    errs_serial = []
    for seg in serial:
        try:
            seg.step(200)
            errs_serial.append(None)
        except SimulationError as err:
            errs_serial.append(err)
    errs = step_reduced(batch, 200)
    assert [e is None for e in errs] == [e is None for e in errs_serial] \
        == [True, True, True, False]
    assert str(errs[3]) == str(errs_serial[3])
    for a, b in zip(serial, batch, strict=True):
        np.testing.assert_array_equal(a.core_positions(), b.core_positions())
        np.testing.assert_array_equal(a.core_velocities(), b.core_velocities())
        np.testing.assert_array_equal(a.plastic_curvature(), b.plastic_curvature())
        assert a.time == b.time
    with pytest.raises(ValueError, match="distinct"):
        step_reduced([batch[0], batch[0]], 1)


def test_step_reduced_reuses_its_batch_only_for_the_same_arrays():
    """Repeated calls on the same segments (their typed lists cached), with loads and a
    restored state changed between them, and a batch whose segments are new objects, all
    follow the serial trajectories bit for bit."""
    from jamgym import step_reduced

    cfg = ReducedConfig(dt=5e-3)
    serial = [ReducedSegment(cfg) for _ in range(2)]
    batch = [ReducedSegment(cfg) for _ in range(2)]
    start = serial[0].get_state()
    for rnd in range(3):
        for k, (a, b) in enumerate(zip(serial, batch, strict=True)):
            for seg in (a, b):
                seg.set_vacuum(0.2 * rnd + 0.1 * k)
                seg.set_tendon_tension(0.3 * rnd)
                if rnd == 2:
                    seg.set_state(start)
            a.step(40)
        assert step_reduced(batch, 40) == [None, None]
        for a, b in zip(serial, batch, strict=True):
            np.testing.assert_array_equal(a.core_positions(), b.core_positions())
    for _ in range(2):  # fresh segments (new arrays), possibly at reused ids
        batch = [ReducedSegment(cfg) for _ in range(2)]
        ref = ReducedSegment(cfg)
        ref.step(10)
        step_reduced(batch, 10)
        np.testing.assert_array_equal(batch[1].core_positions(), ref.core_positions())
