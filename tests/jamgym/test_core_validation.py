"""Validation of the bare core (``SegmentConfig(sleeve=False)``) against analytic rod theory.

The core is an axially Kelvin-Voigt-bonded chain (``k = E A / dx``) with planar
discrete-elastic-rod bending (``EI kappa^2 lbar / 2``, ``kappa = 2 tan(phi / 2) / lbar``), a
fixed base node and a base tangent clamped along the axis. Every reference below is a closed
form or a published table (cross-checked here by an independent shooting solution of the
elastica); nothing is compared against numbers produced by jamgym itself.

* Small tip load on a cantilever: ``delta = F L^3 / (3 E I)`` (Euler-Bernoulli).
* Large deflection under a dead vertical tip load (elastica), ``alpha = F L^2 / (E I)``:
  tip deflection and shortening from Bisshopp & Drucker (1945), Mattiasson (1981).
* Large deflection under self-weight, ``beta = q L^3 / (E I)``: tip deflection (same
  elastica, distributed load; tabulated e.g. by Mattiasson 1981 / Frisch-Fay 1962).
* Convergence of the elastica error as nodes are added (n_core = 11, 21, 41, alpha = 5).
* Fixed-free (Euler case 1) buckling under a dead axial load: ``P_cr = pi^2 E I / (4 L^2)``;
  the beam-column tip deflection ``H (tan kL - kL) / (P k)`` below it and the elastica's
  post-buckled tip deflection ``2 p L / K(p)`` above it.
* First cantilever bending frequency ``(1.8751^2 / 2 pi) sqrt(E I / (rho A L^4))``.
* Axial stretch ``F L / (E A)``.
* Bad ``SegmentConfig`` values raise errors naming the field, the value and the valid range.

Static states are found by dynamic relaxation: background viscous damping ``-m c v`` with
``c`` near the critical value ``2 omega_1`` of the first mode (the first *softened* mode in
the buckling tests), run until the largest core speed and the change of the tip position
over one ``1/omega_1`` are below ``1e-6`` of ``omega_1 L`` and ``L``.

Geometry: L = 0.15 m, r = 1 mm (slenderness L/r = 150, so the axial strain of the largest
elastica load is ~1e-4 and the inextensible references apply), the default E = 50 kPa and
rho = 1070 kg/m^3. ``contact_stiffness=1`` N/m: a bare core has no contacts (the test checks
that none forms), and the default bead-derived stiffness would only shrink the time step
(``Segment.stable_dt_bound`` includes the full-vacuum contact bound even without a sleeve).

Set ``JAMGYM_CORE_VALIDATION_TABLE=path`` to write a Markdown table of every measured value
against its reference (for docs/validation.md).

References:
  K. E. Bisshopp and D. C. Drucker, "Large deflection of cantilever beams", Quart. Appl.
  Math. 3 (1945) 272-275.
  K. Mattiasson, "Numerical results from large deflection beam and frame problems analysed
  by means of elliptic integrals", Int. J. Numer. Meth. Eng. 17 (1981) 145-153.
  S. P. Timoshenko and J. M. Gere, "Theory of Elastic Stability", 2nd ed. (1961), ch. 1-2
  (beam-column, Euler case 1 and its elastica).
  L. Meirovitch, "Elements of Vibration Analysis" (1986): cantilever beta_1 L = 1.8751.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from jamgym.segment import Segment, SegmentConfig

L = 0.15
R_CORE = 1e-3

_ROWS: list[tuple[str, str, float, float, str]] = []


def _record(test: str, quantity: str, reference: float, measured: float,
            kind: str = "rel") -> float:
    """Remember one value for the table; returns the error (``rel``: relative;
    ``absL``: absolute, for quantities already divided by L)."""
    _ROWS.append((test, quantity, float(reference), float(measured), kind))
    return _err(reference, measured, kind)


def _err(reference: float, measured: float, kind: str) -> float:
    if kind == "absL":
        return abs(measured - reference)
    return abs(measured / reference - 1.0)


@pytest.fixture(scope="module", autouse=True)
def _write_table():
    yield
    path = os.environ.get("JAMGYM_CORE_VALIDATION_TABLE")
    if not path:
        return
    with open(path, "w") as fh:
        fh.write("| test | quantity | reference | measured | error |\n")
        fh.write("|---|---|---|---|---|\n")
        for test, q, ref, meas, kind in _ROWS:
            e = _err(ref, meas, kind)
            es = f"{e:.2e} (abs)" if kind == "absL" else f"{100 * e:.3f} %"
            fh.write(f"| {test} | {q} | {ref:.6g} | {meas:.6g} | {es} |\n")


# ---------------------------------------------------------------------------- helpers
def core_config(n_core: int = 21, axis=(1.0, 0.0), **kw) -> SegmentConfig:
    """A bare, weightless (unless ``gravity`` is given) core of the validation geometry."""
    d = dict(sleeve=False, length=L, n_core=n_core, core_radius=R_CORE, axis=axis,
             gravity=(0.0, 0.0), contact_stiffness=1.0)
    d.update(kw)
    return SegmentConfig(**d)


def omega1(cfg: SegmentConfig) -> float:
    """First cantilever bending frequency (1.8751^2) sqrt(EI / (rho A L^4)), rad/s."""
    return 1.875104068711961**2 * math.sqrt(cfg.EI / (cfg.core_density * cfg.area
                                                        * cfg.length**4))


def relax(seg: Segment, omega: float, tol: float = 1e-6, max_periods: float = 400.0) -> float:
    """Dynamic relaxation to a static state; returns the simulated time in units 1/omega.

    Converged when, after a chunk of ``1/omega``, the largest core speed is below
    ``tol * omega * L`` and the tip moved less than ``tol * L`` during the chunk.
    """
    chunk = 1.0 / omega
    t = 0.0
    prev = seg.tip_position().copy()
    while t < max_periods / omega:
        seg.run(chunk)
        t += chunk
        speed = float(np.abs(seg.core_velocities()).max())
        tip = seg.tip_position().copy()
        if speed < tol * omega * L and float(np.abs(tip - prev).max()) < tol * L:
            assert len(seg.world.contacts().pairs) == 0, "core nodes touch by contact"
            return t * omega
        prev = tip
    raise AssertionError(f"dynamic relaxation did not converge within {max_periods} / omega_1")


def cantilever_tip_load(n_core: int, alpha: float) -> tuple[float, float]:
    """Horizontal cantilever, dead downward tip load ``F = alpha EI / L^2``:
    (v/L, u/L) with v the downward tip deflection and u the shortening."""
    cfg = core_config(n_core)
    w1 = omega1(cfg)
    seg = Segment(cfg.with_(damping_rate=2.0 * w1))
    seg.set_tip_force((0.0, -alpha * cfg.EI / L**2))
    relax(seg, w1)
    tip = seg.tip_position()
    return -tip[1] / L, (L - tip[0]) / L


# Bisshopp & Drucker (1945) / Mattiasson (1981): alpha -> (v/L, u/L)
ELASTICA_TIP = {1.0: (0.3017, 0.0564), 2.0: (0.4935, 0.1606), 5.0: (0.7138, 0.3876),
                10.0: (0.8106, 0.5550)}
# self-weight, beta = q L^3 / EI -> v/L (Mattiasson 1981; recomputed below)
ELASTICA_WEIGHT = {2.0: 0.2385, 10.0: 0.7002, 20.0: 0.8299}


def elastica_shooting(alpha: float, beta: float) -> tuple[float, float]:
    """Independent inextensible elastica, s in [0, 1]: ``theta'' = -(alpha + beta (1 - s))
    cos(theta)``, ``theta(0) = 0``, ``theta'(1) = 0``; returns (v/L, u/L)."""
    from scipy.integrate import solve_ivp
    from scipy.optimize import brentq

    def end(k0):
        def rhs(s, y):
            load = alpha + beta * (1.0 - s)
            return [y[1], -load * math.cos(y[0]), math.cos(y[0]), math.sin(y[0])]
        return solve_ivp(rhs, (0.0, 1.0), [0.0, k0, 0.0, 0.0], rtol=1e-11, atol=1e-12).y[:, -1]

    k0 = brentq(lambda k: end(k)[1], 0.0, alpha + 0.5 * beta + 1e-9, xtol=1e-13)
    _, _, x, v = end(k0)
    return v, 1.0 - x


# ---------------------------------------------------------------------------- tests
def test_elastica_references_agree_with_shooting():
    """The quoted tables agree with an independent shooting solution to their 4 digits."""
    pytest.importorskip("scipy")
    for alpha, (v_ref, u_ref) in ELASTICA_TIP.items():
        v, u = elastica_shooting(alpha, 0.0)
        assert abs(v - v_ref) < 6e-5 and abs(u - u_ref) < 6e-5, (alpha, v, u)
    for beta, v_ref in ELASTICA_WEIGHT.items():
        v, _ = elastica_shooting(0.0, beta)
        assert abs(v - v_ref) < 6e-5, (beta, v)


def test_small_tip_load_deflection():
    """delta = F L^3 / (3 EI) at delta = 1e-3 L (Euler-Bernoulli cantilever)."""
    cfg = core_config(21)
    w1 = omega1(cfg)
    seg = Segment(cfg.with_(damping_rate=2.0 * w1))
    F = 3.0 * cfg.EI * 1e-3 / L**2
    seg.set_tip_force((0.0, -F))
    relax(seg, w1, tol=1e-9)
    ref = F * L**3 / (3.0 * cfg.EI)
    meas = -float(seg.tip_position()[1])
    assert meas > 0
    assert _record("small tip load (n=21)", "tip deflection, m", ref, meas) < 0.02


@pytest.mark.parametrize("alpha", sorted(ELASTICA_TIP))
def test_elastica_tip_load(alpha):
    """Large deflection under a dead vertical tip load: v/L and u/L within 0.01."""
    v_ref, u_ref = ELASTICA_TIP[alpha]
    v, u = cantilever_tip_load(21, alpha)
    name = f"elastica tip load alpha={alpha:g} (n=21)"
    assert _record(name, "v/L", v_ref, v, "absL") < 0.01
    assert _record(name, "u/L", u_ref, u, "absL") < 0.01


@pytest.mark.parametrize("beta", sorted(ELASTICA_WEIGHT))
def test_elastica_self_weight(beta):
    """Large deflection under self-weight (q = rho A g, g chosen for beta): v/L within 0.01."""
    cfg0 = core_config(21)
    g = beta * cfg0.EI / (cfg0.core_density * cfg0.area * L**3)
    cfg = cfg0.with_(gravity=(0.0, -g))
    q = cfg.core_density * cfg.area * g
    assert q * L**3 / cfg.EI == pytest.approx(beta, rel=1e-12)
    w1 = omega1(cfg)
    seg = Segment(cfg.with_(damping_rate=2.0 * w1))
    relax(seg, w1)
    v = -float(seg.tip_position()[1]) / L
    name = f"elastica self-weight beta={beta:g} (n=21)"
    assert _record(name, "v/L", ELASTICA_WEIGHT[beta], v, "absL") < 0.01


def test_elastica_convergence_table():
    """alpha = 5: the elastica error shrinks as nodes are added (n_core = 11, 21, 41).

    Errors against the shooting solution (exact to ~1e-10; the 4-digit table value would put
    a +-5e-5 rounding floor under the finest grid)."""
    pytest.importorskip("scipy")
    v_ref, u_ref = elastica_shooting(5.0, 0.0)
    rows = []
    for n in (11, 21, 41):
        v, u = cantilever_tip_load(n, 5.0)
        rows.append((n, v - v_ref, u - u_ref))
        _record(f"elastica alpha=5 (n={n}) vs shooting", "v/L", v_ref, v, "absL")
        _record(f"elastica alpha=5 (n={n}) vs shooting", "u/L", u_ref, u, "absL")
    print(f"\nelastica alpha = 5 convergence (error = sim - exact; v/L = {v_ref:.6f}, "
          f"u/L = {u_ref:.6f})")
    print(f"{'n_core':>6} | {'v/L error':>11} | {'u/L error':>11}")
    for n, ev, eu in rows:
        print(f"{n:>6} | {ev:>+11.2e} | {eu:>+11.2e}")
    ev = [abs(r[1]) for r in rows]
    eu = [abs(r[2]) for r in rows]
    assert ev[0] > ev[1] > ev[2], rows
    assert eu[0] > eu[1] > eu[2], rows
    assert max(ev[-1], eu[-1]) < 1e-3, rows


def _buckling_run(ratio: float, n_core: int = 21):
    """Dead axial tip load ``ratio * P_cr`` along -axis plus a lateral imperfection force
    ``H = 1e-4 P``; returns (cfg, P, H, equilibrium lateral tip deflection)."""
    cfg = core_config(n_core)
    p_cr = math.pi**2 * cfg.EI / (4.0 * L**2)
    w1 = omega1(cfg)
    # critical damping of the first mode softened by the axial load, omega ~ w1 sqrt(0.03)
    w_soft = w1 * math.sqrt(0.03)
    seg = Segment(cfg.with_(damping_rate=2.0 * w_soft))
    P = ratio * p_cr
    H = 1e-4 * P
    seg.set_tip_force((-P, H))
    relax(seg, w_soft, max_periods=60.0)
    return cfg, P, H, float(seg.tip_deflection())


def test_fixed_free_buckling_bracket():
    """P_cr = pi^2 EI / (4 L^2) bracketed within 3 %: at 0.97 P_cr the rod stays straight
    (tip deflection = beam-column ``H (tan kL - kL) / (P k)``, ~33 x the P = 0 value); at
    1.03 P_cr it buckles to the elastica's ``2 p L / K(p)``, ``K(p) = (pi/2) sqrt(P/P_cr)``."""
    from scipy.optimize import brentq
    from scipy.special import ellipk

    cfg, P, H, d_lo = _buckling_run(0.97)
    kL = math.sqrt(P / cfg.EI) * L
    d_bc = H * L * (math.tan(kL) - kL) / (P * kL)
    assert 0 < d_lo < 0.01 * L, d_lo / L
    _record("buckling 0.97 P_cr: beam-column (n=21)", "lateral tip deflection, m", d_bc, d_lo)
    assert abs(d_lo / d_bc - 1) < 0.05  # 33 x as sensitive as P_cr itself
    # the critical load this deflection implies (solve the beam-column formula for kL)
    target = d_lo * P / (H * L)
    x = brentq(lambda z: (math.tan(z) - z) / z - target, 1.0, math.pi / 2 - 1e-9)
    p_cr = math.pi**2 * cfg.EI / (4.0 * L**2)
    p_implied = P * (math.pi / 2) ** 2 / x**2
    assert _record("buckling (n=21)", "P_cr implied by 0.97 P_cr deflection, N", p_cr,
                   p_implied) < 0.01

    cfg, P, H, d_hi = _buckling_run(1.03)
    assert d_hi > 0.1 * L, d_hi / L  # buckled: 100 x the deflection at 0.97 P_cr
    # post-buckled elastica (no imperfection): sqrt(P/EI) L = K(p), delta = 2 p L / K(p)
    k_target = math.sqrt(P / cfg.EI) * L
    p = math.sqrt(brentq(lambda m: ellipk(m) - k_target, 1e-12, 0.5))
    d_post = 2 * p * L / k_target
    assert _record("buckling 1.03 P_cr: post-buckled elastica (n=21)", "tip deflection / L",
                   d_post / L, d_hi / L, "absL") < 0.02


def test_first_bending_frequency():
    """f_1 = (1.8751^2 / 2 pi) sqrt(EI / (rho A L^4)) within 2 %: undamped, released from
    the first continuum mode shape at 1e-3 L, period from the tip's zero crossings."""
    cfg = core_config(21, core_damping_ratio=0.0, damping_rate=0.0)
    assert cfg.mass_scaling == 1.0
    seg = Segment(cfg)
    f_ref = omega1(cfg) / (2 * math.pi)
    # cantilever mode 1: cosh - cos - s (sinh - sin), beta L = 1.8751, s = 0.734096
    b = 1.875104068711961 / L
    s_mode = (math.cosh(b * L) + math.cos(b * L)) / (math.sinh(b * L) + math.sin(b * L))
    xs = np.linspace(0.0, L, cfg.n_core)
    phi = np.cosh(b * xs) - np.cos(b * xs) - s_mode * (np.sinh(b * xs) - np.sin(b * xs))
    pos = np.stack([xs, 1e-3 * L * phi / phi[-1]], axis=1)
    seg.world.set_positions(seg.parts.core, pos)
    n_per = 5.0
    every = 8
    n_samples = int(n_per / f_ref / (every * seg.dt)) + 1
    ts = np.empty(n_samples)
    ys = np.empty(n_samples)
    for k in range(n_samples):
        ts[k] = seg.time
        ys[k] = seg.tip_deflection()
        seg.step(every)
    sgn = np.signbit(ys)
    idx = np.flatnonzero(sgn[1:] != sgn[:-1])
    cross = ts[idx] + (ts[idx + 1] - ts[idx]) * ys[idx] / (ys[idx] - ys[idx + 1])
    assert len(cross) >= 2 * int(n_per) - 1, len(cross)
    period = 2.0 * (cross[-1] - cross[0]) / (len(cross) - 1)
    # a clean single-mode response: successive half periods agree
    halves = np.diff(cross)
    assert halves.std() < 0.01 * halves.mean()
    assert _record("first bending frequency (n=21)", "f_1, Hz", f_ref, 1.0 / period) < 0.02


def test_axial_stretch():
    """Elongation F L / (E A) within 1 % (tip force along +axis, strain 1e-3)."""
    cfg = core_config(21, axis=(0.0, -1.0))
    w_ax = 0.5 * math.pi * math.sqrt(cfg.core_youngs_modulus / cfg.core_density) / L
    seg = Segment(cfg.with_(damping_rate=2.0 * w_ax))
    F = 1e-3 * cfg.EA
    seg.set_tip_force(F * np.asarray(cfg.axis))
    relax(seg, w_ax, tol=1e-9)
    d = seg.core_positions()[-1] - seg.core_positions()[0]
    elong = float(d @ np.asarray(cfg.axis)) - L
    assert abs(float(seg.tip_deflection())) < 1e-9 * L
    assert _record("axial stretch (n=21)", "elongation, m", F * L / cfg.EA, elong) < 0.01


@pytest.mark.parametrize("field, value, needle", [
    ("length", -0.1, "(0, inf)"),
    ("n_core", 2, "[3, 100000]"),
    ("core_radius", -1.0, "(0, inf)"),
    ("jamming_model", "magic", "'pressure', 'stiffness'"),
])
def test_bad_config_values_name_field_value_and_range(field, value, needle):
    with pytest.raises(ValueError) as exc:
        SegmentConfig(sleeve=False, **{field: value})
    msg = str(exc.value)
    assert f"SegmentConfig.{field}={value!r}" in msg, msg
    assert needle in msg, msg


def test_dt_above_stable_bound_is_refused():
    """dt = 1 s is far above the stable bound of the bonds and bending. The bound depends on
    the built masses, so it is checked when the Segment is built (SegmentConfig itself only
    checks dt > 0)."""
    with pytest.raises(ValueError, match="SegmentConfig.dt=1 s exceeds the stable bound") as e:
        Segment(core_config(21, dt=1.0))
    assert "must be <=" in str(e.value)
    with pytest.raises(ValueError, match=r"SegmentConfig\.dt=-1.0 is outside the valid range"):
        SegmentConfig(dt=-1.0)
