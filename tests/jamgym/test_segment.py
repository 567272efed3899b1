"""Segment behaviour: exact state restore, loads, bad configs, and the jamming contrast."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from jamgym import Segment, SegmentConfig, World
from jamgym.figures import simulate


def test_state_restore_replays_bit_for_bit():
    seg = Segment(SegmentConfig(), seed=1)
    seg.set_vacuum(0.5)
    seg.run(0.01)
    state = seg.get_state()
    seg.set_tip_force((0.05, 0.0))
    seg.run(0.01)
    a = seg.world.positions.copy()
    seg.set_state(state)
    seg.set_tip_force((0.05, 0.0))
    seg.run(0.01)
    assert np.array_equal(a, seg.world.positions)


@pytest.mark.parametrize("axis", [(0.0, -1.0), (1.0, 0.0)])
def test_planar_pressure_loop_is_the_sleeve_outline(axis):
    """The vacuum acts on a simple counter-clockwise polygon around the sleeve: its
    enclosed area (shoelace) is the rectangle ``2 R L`` of membrane node centres, and its
    edges join neighbours only. (Before the fix the base cap was walked upward: two
    edges of 2 R crossed the cap and pushed the membrane nodes next to the base along the
    axis with about 34 N each at full vacuum.)"""
    cfg = SegmentConfig(axis=axis)
    seg = Segment(cfg, seed=0, relax=False)
    area = seg.world.bonded_energy()["pressure_volume"] / cfg.depth_m
    assert area == pytest.approx(2.0 * cfg.membrane_radius_m * cfg.length, rel=1e-9)
    x = seg.world.positions[seg.parts.loop]
    edges = np.linalg.norm(np.roll(x, -1, axis=0) - x, axis=1)
    # the longest: each cap's step across the core, between its particles either side
    gap = 2.0 * (cfg.core_radius + cfg.membrane_node_radius_m)
    assert edges.max() == pytest.approx(gap, rel=1e-9)
    assert np.sum(edges > 2.5 * cfg.membrane_node_radius_m) == 2


def test_vacuum_overlap_stays_small():
    """Under full vacuum (80 kPa) the mean bead overlap stays below 1 % of the radius."""
    seg = Segment(SegmentConfig(), seed=0)
    for k in range(10):
        seg.set_vacuum((k + 1) / 10)
        seg.run(0.005)
    seg.run(0.05)
    ov = seg.bead_overlaps()
    assert ov.mean() < 0.01
    assert ov.max() < 0.03


def test_every_packing_seed_builds_a_full_non_overlapping_sleeve():
    """Packing seed 4's first draw of its first strip does not relax free of overlaps at
    the default fraction: that strip is redrawn (``PACKING_DRAWS``). Seed 4 then builds a
    sleeve like seed 0's: the bead count within 2, beads inside the sleeve, and no two
    beads overlapping by more than 5 % of the smallest radius once built and relaxed."""
    from jamgym import packing as pk
    from jamgym.segment import PACKING_DRAWS

    cfg = SegmentConfig()
    y0, y1 = cfg.core_radius, cfg.membrane_radius_m - cfg.membrane_node_radius_m
    strip = pk.Box((cfg.membrane_node_radius_m, y0),
                   (cfg.length - cfg.membrane_node_radius_m, y1))

    def radii(rng, k):
        return cfg.bead_radius * (1.0 + cfg.bead_radius_spread * (rng.random(k) - 0.5))

    with pytest.raises(pk.PackingError):  # the draw that used to stop seed 4
        pk.random_packing(strip, fraction=cfg.packing_fraction, radii=radii, seed=2 * 4)
    assert PACKING_DRAWS >= 2
    counts = []
    for seed in (0, 4):
        seg = Segment(cfg, seed=seed)
        b = seg.parts.beads
        x = seg.world.positions[b]
        r = seg.world.radii[b]
        counts.append(len(b))
        lateral = np.abs(x[:, 0])  # the axis hangs along -y: the lateral coordinate is x
        assert np.all(lateral > y0 - 0.05 * cfg.bead_radius)
        assert np.all(lateral < y1 + 0.05 * cfg.bead_radius)
        d = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.eye(len(b))
        overlap = (r[:, None] + r[None] - d) / r.min()
        assert overlap.max() < 0.05, (seed, overlap.max())
    assert abs(counts[1] - counts[0]) <= 2


def test_jammed_segment_deflects_far_less_than_vented():
    """Same 0.2 N transverse tip load: the jammed (pressure model) segment holds."""
    cfg = SegmentConfig()
    vented = simulate(cfg, 0.0, "default", duration=0.2, frames=20)
    jammed = simulate(cfg, 1.0, "default", duration=0.2, frames=20)
    assert jammed.peak_deflection < 0.2 * vented.peak_deflection


def test_payload_and_tendon_loads_move_the_tip_the_right_way():
    cfg = SegmentConfig(sleeve=False, axis=(1.0, 0.0), gravity=(0.0, -9.81))
    seg = Segment(cfg.with_(damping_rate=20.0))
    seg.run(0.3)
    y0 = seg.tip_position()[1]
    seg.set_payload(0.002)
    seg.run(0.3)
    assert seg.tip_position()[1] < y0  # heavier tip sags further
    seg2 = Segment(SegmentConfig(sleeve=False, gravity=(0.0, 0.0), damping_rate=20.0))
    seg2.set_tendon_tension(0.05)
    seg2.run(0.3)
    # the tendon pulls the tip toward the anchor on the left normal side
    assert seg2.tip_deflection() > 0.0


@pytest.mark.parametrize("field,value,match", [
    ("bead_radius", -1e-3, "bead_radius"),
    ("jamming_model", "magic", "jamming_model"),
    ("packing_fraction", 0.95, "packing_fraction"),
    ("p_max", -5.0, "p_max"),
    ("sleeve_thickness", 1e-3, "sleeve_thickness"),
])
def test_bad_config_names_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        SegmentConfig(**{field: value})


def test_dt_above_stable_bound_is_refused():
    with pytest.raises(ValueError, match="stable bound"):
        Segment(SegmentConfig(dt=1e-3))


def test_proposal_config_is_the_proposals_segment():
    cfg = SegmentConfig.proposal()
    assert (cfg.length, cfg.n_core, cfg.core_radius, cfg.core_youngs_modulus) == \
        (0.15, 21, 5e-3, 50e3)
    assert cfg.dx == pytest.approx(7.5e-3)
    seg = Segment(cfg, seed=0)
    assert seg.dt == 1e-4
    assert len(seg.parts.beads) == 6 * 21
    assert seg.world.radii[seg.parts.beads] == pytest.approx(4e-3)
    # annulus rule on the generator's output (relax=False: same seed, same draws): the
    # beads are 6 per core node, each at r_core + 1.5 r_b .. r_core + 3 r_b from its node,
    # i.e. a one-to-one matching of beads to 6 slots per node within the annulus exists
    raw = Segment(cfg, seed=0, relax=False)
    x = raw.world.positions[raw.parts.beads]
    core = raw.world.positions[raw.parts.core]
    r_in, r_out = 5e-3 + 1.5 * 4e-3, 5e-3 + 3.0 * 4e-3
    dist = np.linalg.norm(x[:, None, :] - core[None, :, :], axis=2)
    slots = np.repeat(np.arange(21), 6)
    cost = ((dist[:, slots] < r_in) | (dist[:, slots] > r_out)).astype(float)
    rows, cols = linear_sum_assignment(cost)
    assert cost[rows, cols].sum() == 0
    # ... drawn at random around the node (every quadrant of the annulus is used) ...
    own = slots[cols[np.argsort(rows)]]
    rel = x - core[own]
    assert np.unique(np.sign(rel[:, 0]) + 2 * np.sign(rel[:, 1])).size == 4
    assert np.array_equal(raw.world.positions[raw.parts.core], seg.core_positions())
    k_bond = seg.world._bpar[0, 0]
    assert k_bond == pytest.approx(cfg.EA / cfg.dx)
    seg.set_vacuum(1.0)
    assert seg.world.contact.stiffness == pytest.approx(1e3 * (1 + 9.0))
    seg.run(0.01)


def test_relaxed_proposal_sleeve_still_surrounds_the_core():
    """The proposal's annulus rule puts 6 beads per node in a ring that holds a third of
    them, overlapping by up to a diameter; the relaxation must only push them apart, not
    blow them away (it did until 2026-12-25: median 30 r_b from the core, max 80). Apart,
    they need the width of a dense packing (phi_J = 0.84) in the two strips along the core,
    ``w = N pi r_b^2 / (2 L phi_J)``: the median bead lies inside ``r_core + w`` (measured
    4.0-4.2 r_b against 7.5 r_b on packings 0-3), none beyond twice that (max 7.7-9.2
    r_b), and the overlaps are resolved (<= 0.08 r_b)."""
    cfg = SegmentConfig.proposal()
    seg = Segment(cfg, seed=0)
    x = seg.world.positions[seg.parts.beads]
    dist = np.linalg.norm(x[:, None, :] - seg.core_positions()[None, :, :], axis=2).min(axis=1)
    width = len(x) * math.pi * cfg.bead_radius**2 / (2.0 * cfg.length * 0.84)
    edge = cfg.core_radius + width
    assert np.median(dist) < edge and dist.max() < 2.0 * edge, (np.median(dist), dist.max(),
                                                                 edge)
    assert seg.bead_overlaps().max() < 0.15


def test_set_state_refuses_another_segments_state_and_changes_nothing():
    """States of another dimension, configuration or packing seed are refused, naming what
    differs, before anything changes (core-only segments keep this cheap)."""
    cfg = SegmentConfig(sleeve=False)
    seg = Segment(cfg, seed=0)
    seg.set_tip_force((0.01, 0.0))
    seg.run(0.002)
    before = seg.get_state()
    x0 = seg.world.positions.copy()
    others = [
        (Segment(SegmentConfig(dim=3, sleeve=False)).get_state(), r"dim=3 \(this segment: 2\)"),
        (Segment(cfg.with_(n_core=11)).get_state(), r"n_core=11 \(this segment: 21\)"),
        (Segment(cfg, seed=1).get_state(), r"state\['seed'\]=1"),
        (dict(before, tensions=np.zeros(3)), r"state\['tensions'\] must be 1 finite"),
        (dict(before, world={**before["world"], "dim": 3}), r"state\['dim'\]=3"),
    ]
    for state, match in others:
        with pytest.raises(ValueError, match=match):
            seg.set_state(state)
        after = seg.get_state()
        assert np.array_equal(seg.world.positions, x0)
        assert np.array_equal(after["tip_force"], before["tip_force"])
        assert after["world"]["steps"] == before["world"]["steps"]
        assert all(np.array_equal(after["world"][k], before["world"][k])
                   for k in World._STATE)
    seg.run(0.002)
    a = seg.world.positions.copy()
    seg.set_state(before)
    seg.run(0.002)
    assert np.array_equal(a, seg.world.positions)


@pytest.mark.parametrize("kwargs, match", [
    (dict(sleeve_thickness=0.2), r"SegmentConfig\.sleeve_thickness=0\.2 is outside the valid "
     r"range \(0, 0\.0668\] m .*must not exceed length=0\.15"),
    (dict(dim=3, sleeve_thickness=0.2), r"sleeve_thickness=0\.2 is outside the valid range "
     r"\(0, 0\.064\] m"),
    (dict(length=0.02), r"sleeve_thickness=0\.008 is outside .*length=0\.02"),
    (dict(sleeve=False, core_radius=0.1), r"SegmentConfig\.core_radius=0\.1: .*valid range of "
     r"core_radius: \(0, 0\.075\] m"),
    (dict(bead_radius=1e-4, bead_radius_spread=0.0), r"sleeve_thickness=0\.008 is outside the "
     r"valid range \[0\.0002, 0\.005\] m: at most 25 bead diameters"),
    (dict(dim=3, bead_radius=3e-4, bead_radius_spread=0.0), r"SegmentConfig\.bead_radius=0\.0003 "
     r"is outside the valid range \[0\.0006878, inf\) m .*about 602580 beads, more than 50000"),
])
def test_implausible_geometry_is_refused_before_building(kwargs, match):
    """A segment wider than long, a sleeve of more than 25 bead diameters or of more than
    50000 beads is refused at once (``sleeve_thickness=0.2`` used to build for 471 s and
    then diverge)."""
    with pytest.raises(ValueError, match=match):
        SegmentConfig(**kwargs)


def test_every_shipped_and_tested_geometry_stays_valid():
    from jamgym.optimize import SPACE

    configs = [SegmentConfig(), SegmentConfig.proposal(), SegmentConfig(dim=3),
               SegmentConfig(dim=3, mass_scaling=1.0),
               SegmentConfig(dim=3, length=0.06, n_core=7, packing_fraction=0.5),
               SegmentConfig(sleeve=False, membrane=False),
               SegmentConfig(sleeve=False, length=0.15, core_radius=1e-3)]
    corners = [{k: (d.low, d.high)[(q >> i) & 1] for i, (k, d) in enumerate(SPACE.items())}
               for q in range(2 ** len(SPACE))]
    # the design space's corners that fit one bead diameter (the others were refused before)
    configs += [SegmentConfig(**c) for c in corners
                if c["sleeve_thickness"] >= 2.4 * c["bead_radius"]]
    assert len(configs) > 7 + 8
    assert all(2 * c.outer_radius <= c.length for c in configs)
