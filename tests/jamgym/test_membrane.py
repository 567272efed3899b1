"""Membrane item of the segment issue: a membrane-wrapped bead disc under dp carries a mean
granular stress (contact virial) of dp, with small bead overlaps.

The sample is the segment's sleeve model (``jamgym.samples.membrane_sample``: the default
SegmentConfig's bead rows, contact law and latex membrane) in a closed ring. The pressure is
ramped over 20 ms and the sample relaxed with background damping (300 1/s) until its
translational kinetic energy is below 1e-6 of the elastic energy in its contacts.

The independent truth is the applied dp plus static equilibrium: summing ``x_i (x) F_i = 0``
over all particles gives ``sum_contacts l (x) f = dp depth A_loop I + sum_bonds T l e (x) e``
exactly (``A_loop``: the polygon of membrane node centres; see ``stress_budget``).
"""

from __future__ import annotations

import numpy as np
import pytest

from jamgym import SegmentConfig
from jamgym.samples import (
    contact_virial_stress,
    loop_area,
    membrane_sample,
    points_in_polygon,
    relax_under_pressure,
    stress_budget,
)

DEPTH = SegmentConfig().depth_m
N_BEADS = 150


def _bead_overlaps(world, beads) -> np.ndarray:
    c = world.contacts()
    is_bead = np.zeros(world.n, dtype=bool)
    is_bead[beads] = True
    sel = is_bead[c.pairs[:, 0]] & is_bead[c.pairs[:, 1]]
    r = world.radii
    return c.overlaps[sel] / np.minimum(r[c.pairs[sel, 0]], r[c.pairs[sel, 1]])


def _loaded(p: float, stiffness_factor: float = 1.0, seed: int = 0):
    k = SegmentConfig().sphere_contact_stiffness * stiffness_factor
    world, beads, mem = membrane_sample(n_beads=N_BEADS, p=0.0, damping_rate=300.0,
                                        contact_stiffness=k, seed=seed)
    relax_under_pressure(world, p, ramp_time=0.02, ke_tol=1e-6, max_time=0.2)
    return world, beads, mem


@pytest.fixture(scope="module", params=[80e3, 20e3], ids=["80kPa", "20kPa"])
def sample(request):
    p = request.param
    world, beads, mem = _loaded(p)
    return p, world, beads, mem, stress_budget(world, beads, mem, DEPTH)


def test_ring_stays_closed(sample):
    p, world, beads, mem, _ = sample
    x = world.positions
    area, _ = loop_area(x[mem])
    assert area > 0.0  # still counter-clockwise
    assert points_in_polygon(x[beads], x[mem]).all()


def test_equilibrium_virial_identity_is_exact(sample):
    """contacts inside the loop = dp depth A_loop I + membrane tension (full tensor)."""
    p, world, beads, mem, b = sample
    lhs = b.beads + b.band + b.membrane_contacts
    rhs = p * DEPTH * b.area_loop * np.eye(2) + b.bonds
    assert np.abs(lhs - rhs).max() < 2e-3 * p * DEPTH * b.area_loop
    assert abs(b.p_residual) < 1e-3 * p
    # the membrane-tension correction is small (latex) but included explicitly
    assert abs(b.p_tension) < 0.02 * p


def test_mean_granular_stress_equals_dp(sample):
    p, world, beads, mem, b = sample
    # contact pressure over the loop, less the membrane tension's share
    assert abs(b.p_loop - b.p_tension - p) / p < 0.02
    # the beads' own Love-Weber stress (contact-point branches) over A* (see
    # contact_virial_stress), with and without the tension's share
    sigma = contact_virial_stress(world, beads, DEPTH, membrane=mem)
    p_mean = 0.5 * np.trace(sigma)
    assert p_mean == pytest.approx(b.p_beads, rel=1e-12)
    assert abs(p_mean - p) / p < 0.02
    assert abs(b.p_beads_net - p) / p < 0.02
    # isotropic: both principal stresses within 3 % of dp
    assert np.abs(np.linalg.eigvalsh(0.5 * (sigma + sigma.T)) - p).max() < 0.03 * p


def test_bead_overlaps_default_stiffness(sample):
    """The SegmentConfig default keeps the largest bead overlap <= 1 % of r at 80 kPa
    (measured 0.67-0.98 % over 150- and 400-bead samples, mean ~0.27 %)."""
    p, world, beads, mem, _ = sample
    ov = _bead_overlaps(world, beads)
    scale = p / 80e3
    assert ov.mean() < 0.004 * scale
    assert ov.max() <= 0.01 * scale


def _sleeve_lateral_stress(cfg: SegmentConfig, p: float = 0.0) -> tuple[float, float]:
    """Build the planar segment (gravity off), relax it 0.3 s (damped) at pressure ``p``;
    return the beads' mean contact stress across the axis (Pa) and the Laplace pressure of
    the membrane at its measured radius, ``E t <max(eps - u / R, 0)> / R`` (Pa; ``u``: how
    far each membrane node moved in from R, relative to the core's centreline)."""
    from jamgym import Segment
    from jamgym.samples import contact_virial_stress

    seg = Segment(cfg, seed=0)
    w = seg.world
    w.damping_rate = 50.0
    w.pressure = p
    seg.run(0.3)
    x, a, n = w.positions, np.asarray(cfg.axis), np.asarray(seg.normal)
    core = seg.core_positions() - seg.core_positions()[0]
    mem = x[seg.parts.membrane] - seg.core_positions()[0]
    s = mem @ a
    radius = np.abs(mem @ n - np.interp(s, core @ a, core @ n))
    R = cfg.membrane_radius_m
    strain = np.maximum(cfg.membrane_prestrain - (R - radius) / R, 0.0)
    laplace = cfg.membrane_youngs_modulus * cfg.membrane_thickness * strain.mean() / R
    # the two strips the beads fill: between the core's surface and the membrane nodes'
    area = 2.0 * (s.max() - s.min()) * (radius.mean() - cfg.membrane_node_radius_m
                                        - cfg.core_radius)
    sigma = contact_virial_stress(w, seg.parts.beads, cfg.depth_m, area=area)
    return float(n @ sigma @ n), laplace


def test_prestrained_membrane_squeezes_the_vented_sleeve_by_laplace():
    """A membrane fitted over the sleeve with hoop strain eps squeezes it, vented, by the
    Laplace pressure of its tension, ``E t eps_actual / R``: the beads' contact stress
    across the axis (an independent measure: the contact forces) equals it as it equals
    an applied vacuum of the same size (measured: 1.04 and 1.05, the strip-area estimate's
    bias). The loose vented sleeve compacts under it (the membrane moves in by about 1 mm),
    so eps = 0.2 keeps about 60 % of its nominal 9.6 kPa. Without prestrain the vented,
    weightless sleeve carries no stress."""
    cfg = SegmentConfig(gravity=(0.0, 0.0), membrane_prestrain=0.2)
    assert cfg.prestress_pressure == pytest.approx(1.4e6 * 5e-4 * 0.2 / cfg.membrane_radius_m)
    sig, laplace = _sleeve_lateral_stress(cfg)
    sig_vac, _ = _sleeve_lateral_stress(cfg.with_(membrane_prestrain=0.0), p=laplace)
    sig_free, _ = _sleeve_lateral_stress(cfg.with_(membrane_prestrain=0.0))
    print(f"\nprestrain: sigma {sig:.0f} Pa, Laplace {laplace:.0f} Pa (nominal "
          f"{cfg.prestress_pressure:.0f}); vacuum {laplace:.0f} Pa: sigma {sig_vac:.0f}; "
          f"no prestrain: {sig_free:.1f}")
    assert laplace > 0.2 * cfg.prestress_pressure
    assert abs(sig / laplace - 1.0) < 0.08 and abs(sig_vac / laplace - 1.0) < 0.08
    assert abs(sig / laplace - sig_vac / laplace) < 0.03
    assert abs(sig_free) < 0.01 * laplace
    with pytest.raises(ValueError, match=r"membrane_prestrain=0.7 .*\[0, 0.5\]"):
        SegmentConfig(membrane_prestrain=0.7)
    with pytest.raises(ValueError, match="membrane_prestrain=0.1 needs membrane_hoop=True"):
        SegmentConfig(membrane_prestrain=0.1, membrane_hoop=False)
