"""Stable-step checks beyond the contacts: background damping and runaway speeds."""

from __future__ import annotations

import numpy as np
import pytest

import jamgym
from jamgym import SegmentConfig, SimulationError, World


def _free_particle(dt: float) -> World:
    w = World(dim=2, dt=dt)
    w.add_particles([[0.0, 0.0]], 1e-3, velocities=[[1.0, 0.0]])
    return w


def test_world_refuses_damping_rate_times_dt_above_two():
    w = _free_particle(1e-5)
    w.damping_rate = 3e5  # v <- v (1 - 3) each step: |v| doubles, 1.6e60 m/s after 200
    with pytest.raises(ValueError, match=r"damping_rate=300000 1/s with dt=1e-05 s is "
                                         r"unstable: .* dt <= 2 / damping_rate = 6.667e-06"):
        w.step(200)
    assert w.steps == 0
    w.damping_rate = 1.9e5  # stable: the particle stops
    w.step(200)
    assert abs(float(w.velocities[0, 0])) < 1e-6


def test_runaway_speed_is_a_simulation_error_without_max_speed():
    # a bond far stiffer than the step allows (bonds are not part of World.critical_dt):
    # speeds grow geometrically but stay finite for hundreds of steps
    w = World(dim=2, dt=1e-5)
    w.add_particles([[0.0, 0.0], [2.5e-3, 0.0]], 1e-3)
    w.add_bonds([[0, 1]], stiffness=1e7, rest_length=2e-3)
    assert w.max_speed is None
    with pytest.raises(SimulationError, match="faster than light"):
        w.step(2000)
    assert np.isfinite(w.velocities).all()
    assert np.abs(w.velocities).max() < 1e300


def test_segment_refuses_a_step_the_damping_makes_unstable():
    bare = dict(sleeve=False, membrane=False)
    with pytest.raises(ValueError, match=r"SegmentConfig.damping_rate=20000 1/s with "
                                         r"dt=0.0001 s .* <= dt_safety \(0.9\) x 2 / "
                                         r"damping_rate = 9e-05 s"):
        jamgym.Segment(SegmentConfig(**bare, damping_rate=2e4, dt=1e-4), seed=0)
    # the default step obeys the damping bound too, and runs
    seg = jamgym.Segment(SegmentConfig(**bare, damping_rate=1e5), seed=0)
    assert seg.dt <= 0.9 * 2 / 1e5
    seg.set_tip_force((0.0, -0.2))
    seg.run(200 * seg.dt)
    assert np.isfinite(seg.tip_position()).all()


def test_damping_bound_leaves_the_default_step_alone():
    cfg = SegmentConfig(sleeve=False, membrane=False)
    seg = jamgym.Segment(cfg, seed=0)
    damped = jamgym.Segment(cfg.with_(damping_rate=20.0), seed=0)
    assert damped.dt == seg.dt
