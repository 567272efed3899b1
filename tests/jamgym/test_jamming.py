"""Jamming behaviour measured quasi-statically (:mod:`jamgym.measure`).

* The tip-stiffness protocol recovers Euler-Bernoulli ``3 E I / L^3`` on the bare core.
* The default (hanging, pressure-jammed) segment stiffens with vacuum, by the margins
  that hold on every packing seed measured (docs/sleeve_seeds.md); the jammed/vented ratio
  is printed and recorded for comparison with the 2-8x reported for granular-jamming
  devices (not asserted).
* Shape locking: bend with the tendon, jam, release. The vented segment springs back; the
  jammed default segment holds still when the tendon is released (with the membrane's
  hoop stiffness, ``SegmentConfig.membrane_hoop``; without it the vented sleeve slumps
  into a balloon and the vacuum collapses the empty membrane onto the core).

Every measurement uses background viscous damping (``damping_rate = 20 /s``, the
:mod:`jamgym.measure` default) for quasi-static settling, and equilibrium windows
(drift of the window-averaged tip position and translational kinetic energy / elastic
energy) rather than single instants.
"""

from __future__ import annotations

import pytest

from jamgym import SegmentConfig
from jamgym.measure import shape_locking_sweep, tip_stiffness

pytestmark = pytest.mark.slow

LEVELS = (0.0, 0.25, 0.5, 0.75, 1.0)
TENSION = 1.0  # N: bends the vented hanging segment's tip ~20 mm
PUBLISHED_RATIO = (2.0, 8.0)  # jammed/vented stiffness of granular-jamming devices


def test_bare_core_tip_stiffness_is_3EI_over_L3():
    cfg = SegmentConfig(sleeve=False, axis=(1.0, 0.0), gravity=(0.0, 0.0))
    k_theory = 3.0 * cfg.EI / cfg.length**3
    # 2 mN: tip deflection 4.6 mm (3 % of L), so the elastica's stiffening is ~1e-4
    res = tip_stiffness(cfg, 0.0, load=2e-3)
    assert res.converged
    assert res.stiffness == pytest.approx(k_theory, rel=0.02)
    assert res.relative_err < 0.005
    # a pure function of its arguments (cacheable): the same call gives the same result
    assert tip_stiffness(cfg, 0.0, load=2e-3) == res


@pytest.fixture(scope="module")
def stiffness_sweep():
    cfg = SegmentConfig()
    return {v: tip_stiffness(cfg, v, seed=0) for v in LEVELS}


def test_tip_stiffness_rises_with_vacuum(stiffness_sweep, record_property):
    res = stiffness_sweep
    lines = ["vacuum   k (N/m)        +-       fit residual (um)   settle (s)"]
    for v, r in res.items():
        lines.append(f"{v:6.2f} {r.stiffness:10.4g} {r.stiffness_err:10.2g}   "
                     f"{max(abs(e) for e in r.fit_residuals) * 1e6:12.3g}   "
                     f"{', '.join(f'{w.settle_time:.2f}' for w in r.windows)}")
    ratio = res[1.0].stiffness / res[0.0].stiffness
    lo, hi = PUBLISHED_RATIO
    lines.append(f"jammed/vented ratio {ratio:.3g} (published for granular-jamming devices: "
                 f"{lo:g}-{hi:g}x; {'inside' if lo <= ratio <= hi else 'outside'} that range)")
    print("\n" + "\n".join(lines))
    record_property("stiffness_N_per_m", {v: r.stiffness for v, r in res.items()})
    record_property("jammed_vented_ratio", ratio)
    for v, r in res.items():
        assert r.converged, f"v={v}: equilibrium not reached: {r.windows}"
    # what holds on every packing measured (seeds 0-3 and 5, docs/sleeve_seeds.md), with
    # about half the smallest margin: k(1)/k(0) = 116-161, k(0.5)/k(0) = 82-123 and
    # k(1)/k(0.5) = 1.14-1.85. k(0.25) is bimodal (36-838 N/m: some packings jam at a
    # quarter vacuum, others do not), and between 0.25 and 1 three of the five packings
    # are not monotonic, so neither is asserted
    k = {v: r.stiffness for v, r in res.items()}
    assert k[1.0] > 60 * k[0.0] and k[0.5] > 40 * k[0.0] and k[1.0] > k[0.5], k


@pytest.fixture(scope="module")
def shape_lock():
    vented, jammed = shape_locking_sweep(SegmentConfig(), TENSION, (0.0, 1.0), seed=0)
    for r in (vented, jammed):
        print(f"\nshape locking v={r.vacuum:g}: rest {r.rest * 1e3:.2f} mm, bent "
              f"{r.bent * 1e3:.2f} mm, locked {r.locked * 1e3:.2f} mm, released "
              f"{r.released * 1e3:.2f} mm: bend {r.bend * 1e3:.2f} mm, kept "
              f"{r.kept * 1e3:.2f} mm ({r.kept_fraction:.1%})"
              + ("" if r.error is None else f"; stopped: {r.error}"))
    return vented, jammed


def test_tendon_bends_the_vented_segment(shape_lock):
    vented, jammed = shape_lock
    assert vented.converged, [(w.settle_time, w.drift, w.tol, w.ke_ratio) for w in vented.windows]
    assert 15e-3 <= vented.bend <= 30e-3
    # the bend is the tendon's: the hanging segment rests straight (0.5 mm, seed 0) ...
    assert abs(vented.rest) < 0.1 * vented.bend
    # ... and a vacuum ramp to 0 is no load: the vented equilibrium stays where the tendon
    # put it (measured 3 um; 1 % of the bend is 5x the settling criterion of 0.2 %)
    assert abs(vented.locked - vented.bent) < 0.01 * vented.bend


def test_vented_segment_springs_back(shape_lock):
    # packing seeds 0-3 and 5 keep 3.6-8.3 % of the bend (docs/sleeve_seeds.md)
    vented, _ = shape_lock
    assert vented.kept_fraction < 0.2


def test_jammed_segment_holds_its_shape_when_the_tendon_is_released(shape_lock):
    """Locked: releasing the 1 N tendon moves the jammed tip by under a fifth of what it
    moves the vented one. Over packing seeds 0-3 and 5 the ratio is 0.003-0.037 (seed 0:
    0.9 mm against 24.7 mm; docs/sleeve_seeds.md).

    What the jammed segment keeps of the tendon's bend (``kept_fraction``) is not
    asserted. The vacuum ramp itself moves the bent tip by -7 to +31 mm, depending on the
    packing: 0.66 of the bend is kept at seed 0, -0.33 and -0.28 at seeds 1 and 2, 1.24 at
    seed 3. So "keeps half its bend" held for one packing, not for the sleeve."""
    vented, jammed = shape_lock
    assert jammed.error is None, jammed.error
    assert jammed.converged
    assert abs(jammed.locked - jammed.released) < 0.2 * abs(vented.locked - vented.released)
