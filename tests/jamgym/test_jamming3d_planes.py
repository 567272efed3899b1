"""The 3D segment's jamming in any bending plane (the protocol of ``test_jamming.py``).

* Tip stiffness in an oblique plane, 135 degrees from n1 (between the planes of two
  tendons), rises with vacuum as along n1 (``test_jamming3d.py``).
* Shape locking: bend with the tendons (2 N toward the plane), jam, release. The vented
  segment springs back; the jammed one keeps at least half of its bend, on a tendon's
  plane (0 degrees: one tendon pulls) and between two tendons (135 degrees: two share the
  pull).
"""

from __future__ import annotations

import math

import pytest

from jamgym import SegmentConfig
from jamgym.measure import shape_locking_sweep, tip_stiffness

pytestmark = pytest.mark.slow

TENSION = 2.0  # N: bends the vented hanging 3D segment's tip ~25-37 mm
# degrees from n1; between two tendons (135) only with JAMGYM_LONG_TESTS=1 (the oblique
# plane's stiffness above is tested by default)
PLANES = (0.0, pytest.param(135.0, marks=pytest.mark.long))


@pytest.mark.long  # make test-long (135 CPU s): test_jamming3d.py covers the plane of n1
def test_3d_jamming_stiffens_an_oblique_plane(record_property):
    cfg = SegmentConfig(dim=3, bend_direction=math.radians(135.0))
    res = {v: tip_stiffness(cfg, v, seed=1) for v in (0.0, 1.0)}
    print("\n3D, bending 135 deg from n1: " + ", ".join(
        f"v={v:g}: {r.stiffness:.4g} +- {r.stiffness_err:.2g} N/m" for v, r in res.items())
        + f"; ratio {res[1.0].stiffness / res[0.0].stiffness:.3g}")
    record_property("stiffness_N_per_m_135deg", {v: r.stiffness for v, r in res.items()})
    for v, r in res.items():
        assert r.converged, f"v={v}: equilibrium not reached: {r.windows}"
    assert res[1.0].stiffness > 8.0 * res[0.0].stiffness


@pytest.fixture(scope="module", params=PLANES, ids=["0deg", "135deg"])
def shape_lock(request):
    cfg = SegmentConfig(dim=3, bend_direction=math.radians(request.param))
    vented, jammed = shape_locking_sweep(cfg, TENSION, (0.0, 1.0), seed=0)
    for r in (vented, jammed):
        print(f"\n3D shape locking, plane {request.param:g} deg, v={r.vacuum:g}: rest "
              f"{r.rest * 1e3:.2f} mm, bent {r.bent * 1e3:.2f} mm, locked "
              f"{r.locked * 1e3:.2f} mm, released {r.released * 1e3:.2f} mm: kept "
              f"{r.kept * 1e3:.2f} mm ({r.kept_fraction:.1%})"
              + ("" if r.error is None else f"; stopped: {r.error}"))
    return vented, jammed


def test_3d_shape_locking_in_any_plane(shape_lock, record_property):
    vented, jammed = shape_lock
    record_property("kept_fraction", {"vented": vented.kept_fraction,
                                      "jammed": jammed.kept_fraction})
    assert vented.converged and jammed.converged
    assert jammed.error is None, jammed.error
    assert 15e-3 <= vented.bend <= 50e-3
    # the bend is the tendons': the hanging segment rests straight (0.15 / 0.11 mm) ...
    assert abs(vented.rest) < 0.1 * vented.bend
    # ... and a vacuum ramp to 0 is no load: the vented equilibrium stays where the tendons
    # put it (measured 5 / 4 um; 1 % of the bend is 5x the settling criterion of 0.2 %)
    assert abs(vented.locked - vented.bent) < 0.01 * vented.bend
    assert vented.kept_fraction < 0.5  # springs back
    assert jammed.kept_fraction >= 0.5  # locked
    # releasing the tendons moves the jammed tip under a fifth of the vented one's motion
    # (seed 0: 0.95 against 24.7 mm at 0 deg, 2.7 against 31.7 mm at 135 deg)
    assert abs(jammed.locked - jammed.released) < 0.2 * abs(vented.locked - vented.released)
