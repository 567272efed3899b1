"""Displacement-controlled bending bench (``jamgym.bench``) against beam theory.

Independent truth: a clamped Euler-Bernoulli cantilever has the tip stiffness
``3 E I / L^3``, a simply supported beam loaded at midspan ``48 E I / S^3``; in a
quasi-static test the supports' reactions balance the indenter's force; an elastic
specimen's loop closes (no set, no dissipated energy); a
quasi-static test does not depend on the rate. The loop analysis is checked on a synthetic
visco-elastic ellipse, whose area and zero crossings are known in closed form.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from jamgym import Segment, SegmentConfig
from jamgym.bench import (
    BendingLoop,
    cantilever_test,
    oriented,
    rate_dependence,
    support_span,
    three_point_test,
)

BARE = SegmentConfig(sleeve=False, gravity=(0.0, 0.0))
BARE3D = SegmentConfig(dim=3, sleeve=False, gravity=(0.0, 0.0, 0.0))
AMPS = (5e-3, 10e-3)


def _beam(cfg: SegmentConfig) -> float:
    return 3.0 * cfg.EI / cfg.length**3


@pytest.fixture(scope="module")
def bare_loop() -> BendingLoop:
    return cantilever_test(BARE, 0.0, orientation="horizontal", amplitudes=AMPS, rate=2e-3)


def test_bare_core_cantilever_matches_euler_bernoulli(bare_loop):
    k = _beam(BARE)
    assert bare_loop.initial_stiffness == pytest.approx(k, rel=0.01)
    # 5 mm is 3 % of L: the elastica's stiffening is below 0.1 % there
    assert bare_loop.secant_stiffness(5e-3) == pytest.approx(k, rel=0.01)
    # the indenter is stiff against the specimen: the tip follows it within 1 %
    assert bare_loop.indenter_stiffness > 100 * k


def test_bare_core_loop_closes(bare_loop):
    for a in AMPS:
        w_max = 0.5 * bare_loop.secant_stiffness(a) * a * a
        assert abs(bare_loop.residual_deflection(a)) < 1e-3 * a
        assert abs(bare_loop.dissipated_energy(a)) < 1e-4 * w_max
    # an elastic specimen never yields
    assert math.isnan(bare_loop.yield_deflection)


def test_bare_core_is_rate_independent(bare_loop):
    slow = cantilever_test(BARE, 0.0, orientation="horizontal", amplitudes=AMPS, rate=1e-3)
    for a in AMPS:
        assert slow.secant_stiffness(a) == pytest.approx(bare_loop.secant_stiffness(a),
                                                          rel=0.02)


def test_background_damping_biases_the_loop(bare_loop):
    """The reason the loading runs without background damping: a drag ``m c v`` on every
    particle shows as a dissipated energy that an elastic core does not have."""
    damped = cantilever_test(BARE, 0.0, orientation="horizontal", amplitudes=(5e-3,),
                             rate=2e-3, load_damping_rate=20.0)
    w_max = 0.5 * _beam(BARE) * 5e-3**2
    assert damped.dissipated_energy(5e-3) > 0.05 * w_max
    assert abs(bare_loop.dissipated_energy(5e-3)) < 1e-4 * w_max


@pytest.mark.slow
def test_bare_3d_core_cantilever_matches_euler_bernoulli():
    loop = cantilever_test(BARE3D, 0.0, orientation="horizontal", amplitudes=(5e-3,),
                           rate=2e-3)
    k = _beam(BARE3D)
    assert loop.initial_stiffness == pytest.approx(k, rel=0.01)
    assert loop.secant_stiffness(5e-3) == pytest.approx(k, rel=0.01)
    assert abs(loop.residual_deflection(5e-3)) < 1e-3 * 5e-3


@pytest.fixture(scope="module")
def bare_three_point() -> BendingLoop:
    return three_point_test(BARE, 0.0, amplitudes=AMPS, rate=2e-3)


def _simply_supported(cfg: SegmentConfig, span: float) -> float:
    return 48.0 * cfg.EI / span**3


def test_bare_core_three_point_matches_euler_bernoulli(bare_three_point):
    loop = bare_three_point
    assert loop.test == "three-point" and loop.span == pytest.approx(BARE.length)
    k = _simply_supported(BARE, loop.span)
    assert loop.initial_stiffness == pytest.approx(k, rel=0.01)
    assert loop.secant_stiffness(5e-3) == pytest.approx(k, rel=0.01)
    # the end nodes carry the load as supports: half the cantilever's arm, 16x as stiff
    assert loop.initial_stiffness / _beam(BARE) == pytest.approx(16.0, rel=0.01)


def test_bare_core_three_point_loop_closes_and_balances(bare_three_point):
    loop = bare_three_point
    for a in AMPS:
        w_max = 0.5 * loop.secant_stiffness(a) * a * a
        assert abs(loop.residual_deflection(a)) < 1e-3 * a
        assert abs(loop.dissipated_energy(a)) < 1e-4 * w_max
    assert math.isnan(loop.yield_deflection)
    # quasi-static, weightless: the supports' reactions balance the indenter's force
    assert np.max(np.abs(loop.force + loop.reaction)) < 0.01 * np.max(np.abs(loop.force))
    assert loop.reaction.min() < -0.5 * np.max(loop.force)


def test_bare_core_three_point_on_a_shorter_span_is_rate_independent(bare_three_point):
    """Supports at nodes 10 and 30 of 41 (span L / 2, the ends overhang freely):
    48 E I / S^3, eight times the full span's (with 10 rod segments a half span, as the
    full span of 21 nodes; 5 give -2 %, the discrete rod's O(dx^2) error); and half the
    rate gives the same secant."""
    fine = BARE.with_(n_core=41)
    span = support_span(fine, 0.5 * fine.length)
    assert span == pytest.approx(0.5 * fine.length)
    loop = three_point_test(fine, 0.0, span=span, amplitudes=(2e-3,), rate=1e-3)
    k = _simply_supported(fine, span)
    assert loop.initial_stiffness == pytest.approx(k, rel=0.01)
    assert loop.secant_stiffness(2e-3) == pytest.approx(k, rel=0.01)
    change, fast, slow = rate_dependence(BARE, 0.0, test="three-point", amplitudes=(5e-3,),
                                         rate=2e-3)
    assert fast.test == slow.test == "three-point" and slow.rate == 1e-3
    assert change < 0.02


def test_released_segment_is_free_and_keeps_its_momentum():
    """Momentum balance: a weightless segment whose base is released has no support, so
    the vacuum's internal forces leave its momentum at zero (clamped, the base takes
    0.02 kg m/s in 20 ms); the base cap stays on the core (bonded as the tip cap)."""
    seg = Segment(SegmentConfig(gravity=(0.0, 0.0)), seed=0)
    seg.release_base()
    assert not seg.world.fixed.any() and seg.base_released
    seg.set_vacuum(1.0)
    x0 = seg.world.positions
    seg.run(0.02)
    w = seg.world
    scale = float(np.sum(w.masses[:, None] * np.abs(w.velocities)))
    assert scale > 1e-3  # the sleeve compacts
    assert np.all(np.abs(w.momentum()) < 1e-12 * scale * 1e3)
    cap, c0 = seg.parts.base_cap, seg.parts.core[0]
    r0 = np.linalg.norm(x0[cap] - x0[c0], axis=1)
    r = np.linalg.norm(w.positions[cap] - w.positions[c0], axis=1)
    assert np.max(np.abs(r - r0)) < 0.1 * seg.config.bead_radius
    with pytest.raises(RuntimeError, match="already"):
        seg.release_base()


@pytest.mark.slow
def test_bare_3d_core_three_point_matches_euler_bernoulli():
    loop = three_point_test(BARE3D, 0.0, amplitudes=(5e-3,), rate=2e-3)
    k = _simply_supported(BARE3D, loop.span)
    assert loop.initial_stiffness == pytest.approx(k, rel=0.01)
    assert loop.secant_stiffness(5e-3) == pytest.approx(k, rel=0.01)
    assert abs(loop.residual_deflection(5e-3)) < 1e-3 * 5e-3
    assert np.max(np.abs(loop.force + loop.reaction)) < 0.01 * np.max(np.abs(loop.force))


def _ellipse(k: float, eta: float, a: float, n: int = 4001) -> BendingLoop:
    """A synthetic loop: an elastic probe cycle (amplitude 20 um, F = k d), then
    d = a sin(s), F = k d on the virgin quarter and F = k d + eta a cos(s) from the peak on:
    the linear visco-elastic ellipse, over one cycle ``0 -> +a -> 0 -> -a -> 0``."""
    p = np.linspace(0.0, 2.0 * math.pi, 401)[:-1]
    s = np.linspace(0.0, 2.0 * math.pi, n)
    dp = 2e-5 * np.sin(p)
    d = a * np.sin(s)
    f = k * d + eta * a * np.cos(s) * (s >= 0.5 * math.pi)
    cycle = np.r_[np.full(len(p), -1), np.zeros(n)].astype(np.int64)
    dd = np.r_[dp, d]
    return BendingLoop(test="cantilever", orientation="horizontal", vacuum=0.0, seed=0,
                       rate=1.0, amplitudes=(a,), indenter_stiffness=1e9,
                       time=np.r_[p, 2.0 * math.pi + s], indenter=dd, deflection=dd,
                       force=np.r_[k * dp, f], cycle=cycle)


def test_loop_analysis_on_a_synthetic_ellipse():
    k, eta, a = 100.0, 20.0, 5e-3
    loop = _ellipse(k, eta, a)
    # the probe's chord, and the virgin quarter F = k d: no yield
    assert loop.initial_stiffness == pytest.approx(k, rel=1e-6)
    assert math.isnan(loop.yield_deflection)
    # at the peak (s = pi/2) the ellipse's force is k a
    assert loop.secant_stiffness(a) == pytest.approx(k, rel=1e-4)
    # virgin quarter (F = k d, 0 -> a) then the ellipse from s = pi/2 to 2 pi: the closed
    # path's area is k a^2 / 2 + a^2 int (k sin s + eta cos s) cos s ds = 3 pi eta a^2 / 4
    assert loop.dissipated_energy(a) == pytest.approx(0.75 * math.pi * eta * a * a,
                                                      rel=1e-4)
    # unloading from +a, F = 0 where tan(s) = -eta / k: d = a sin(pi - atan(eta / k))
    assert loop.residual_deflection(a) == pytest.approx(a * math.sin(math.atan(eta / k)),
                                                        rel=1e-3)


def test_oriented_puts_gravity_across_the_axis():
    h = oriented(SegmentConfig(), "horizontal")
    assert h.axis == (1.0, 0.0)
    assert h.gravity == pytest.approx((0.0, -9.81))
    h3 = oriented(SegmentConfig(dim=3), "horizontal")
    assert np.dot(h3.axis, h3.gravity) == 0.0
    assert oriented(SegmentConfig(), "hanging") == SegmentConfig()


@pytest.mark.parametrize("kw, field", [
    ({"amplitudes": (0.1,)}, "amplitudes"),   # beyond 0.5 L = 75 mm
    ({"amplitudes": (-1e-3,)}, "amplitudes"),
    ({"rate": 0.5}, "rate"),                   # too fast for quasi-static
    ({"orientation": "sideways"}, "orientation"),
    ({"profile": "step"}, "profile"),
    ({"substeps": 0}, "substeps"),
])
def test_bad_input_names_the_argument(kw, field):
    with pytest.raises(ValueError, match=field):
        cantilever_test(BARE, 0.0, **kw)


@pytest.mark.parametrize("cfg, kw, field", [
    (BARE, {"span": 0.2}, "span"),                 # longer than the 150 mm segment
    (BARE, {"span": 0.001}, "span"),               # shorter than two core spacings
    (BARE, {"amplitudes": (0.04,)}, "amplitudes"),  # beyond a quarter of the span
    (BARE, {"orientation": "sideways"}, "orientation"),
    (BARE.with_(n_core=20), {}, "n_core"),         # no midspan node
])
def test_three_point_bad_input_names_the_argument(cfg, kw, field):
    with pytest.raises(ValueError, match=field):
        three_point_test(cfg, 0.0, **kw)
