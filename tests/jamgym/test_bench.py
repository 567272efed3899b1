"""Displacement-controlled bending bench (``jamgym.bench``) against beam theory.

Independent truth: a clamped Euler-Bernoulli cantilever has the tip stiffness
``3 E I / L^3``; an elastic specimen's loop closes (no set, no dissipated energy); a
quasi-static test does not depend on the rate. The loop analysis is checked on a synthetic
visco-elastic ellipse, whose area and zero crossings are known in closed form.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from jamgym import SegmentConfig
from jamgym.bench import BendingLoop, cantilever_test, oriented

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
