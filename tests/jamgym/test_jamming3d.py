"""The 3D segment reproduces the planar jamming trends (:mod:`jamgym.measure`, the same
protocol as ``test_jamming.py``; its damping rate is divided by ``sqrt(mass_scaling)``).

* Tip stiffness of the default 3D segment rises monotonically with vacuum over
  v = 0, 0.25, 0.5, 0.75, 1 (bending along n1); the jammed/vented ratio is printed and
  recorded next to the 2-8x published for granular-jamming devices (not asserted).

Other bending planes (an oblique plane's stiffness, shape locking on a tendon's plane and
between two tendons) are in ``test_jamming3d_planes.py``, a separate file so that
``pytest -n`` runs the two on different cores.
"""

from __future__ import annotations

import pytest

from jamgym import SegmentConfig
from jamgym.measure import tip_stiffness

pytestmark = pytest.mark.slow

#: make test: vented and jammed (the test budget: each level is ~65 CPU s); the monotone
#: rise over the levels between (docs/physics.md's table) with JAMGYM_LONG_TESTS=1
LEVELS = (0.0, 1.0)
LONG_LEVELS = (0.0, 0.25, 0.5, 0.75, 1.0)
PUBLISHED_RATIO = (2.0, 8.0)


def _report(res: dict, plane: float) -> str:
    lines = [f"3D, bending {plane:g} deg from n1", "vacuum   k (N/m)        +-     settle (s)"]
    for v, r in res.items():
        lines.append(f"{v:6.2f} {r.stiffness:10.4g} {r.stiffness_err:10.2g}   "
                     f"{', '.join(f'{w.settle_time:.2f}' for w in r.windows)}")
    ratio = res[max(res)].stiffness / res[0.0].stiffness
    lo, hi = PUBLISHED_RATIO
    lines.append(f"jammed/vented ratio {ratio:.3g} (published for granular-jamming devices: "
                 f"{lo:g}-{hi:g}x; {'inside' if lo <= ratio <= hi else 'outside'} that range)")
    return "\n".join(lines)


@pytest.mark.parametrize("levels", [pytest.param(LEVELS, id="2-levels"),
                                    pytest.param(LONG_LEVELS, id="5-levels",
                                                 marks=pytest.mark.long)])
def test_3d_tip_stiffness_rises_monotonically_with_vacuum(levels, record_property):
    cfg = SegmentConfig(dim=3)
    res = {v: tip_stiffness(cfg, v, seed=0) for v in levels}
    print("\n" + _report(res, 0.0))
    record_property("stiffness_N_per_m", {v: r.stiffness for v, r in res.items()})
    record_property("jammed_vented_ratio", res[1.0].stiffness / res[0.0].stiffness)
    for v, r in res.items():
        assert r.converged, f"v={v}: equilibrium not reached: {r.windows}"
        assert r.relative_err < 0.05
    ks = [res[v].stiffness for v in levels]
    assert all(ks[i + 1] > ks[i] for i in range(len(ks) - 1)), ks
