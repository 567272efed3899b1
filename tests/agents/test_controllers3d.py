"""The baseline controllers on JamSegment3D-v0: what the spec reads from the env, the
tendon map, bounds and episode starts on short episodes, batches, and PID tracking toward an
out-of-plane target on the default 3D segment."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import jamgym  # noqa: F401  (registers the ids)
from agents.controllers import (
    CONTROLLERS,
    DEFAULT_FEEDFORWARD_3D,
    ControlSpec,
    control_spec,
    make_controller,
    tracking_error,
)
from envs.jam_segment import VELOCITY_TIME
from jamgym import SegmentConfig

NAMES = tuple(CONTROLLERS)
#: the small segment of tests/envs/test_jam_segment3d.py, 0.02 s control steps, 4 steps
SMALL = SegmentConfig(dim=3, length=0.06, n_core=7, packing_fraction=0.5)
CHEAP = dict(config=SMALL, control_period=0.02, episode_length=4, settle_time=0.5,
             target_actuations=(0.6,), target_directions=(math.pi / 2,))


@pytest.fixture(scope="module")
def env():
    e = gym.make("JamSegment3D-v0", **CHEAP)
    yield e
    e.close()


@pytest.fixture(scope="module")
def structure(env):
    return dict(env.unwrapped.observation_structure)


def synthetic(structure, e_tip, v_tip=(0.0, 0.0), target_tip=(0.0, 0.2)):
    """A 3D observation whose centreline is the target's but for the tip's lateral offset:
    tracking error ``e_tip`` ((n1, n2), L), tip lateral velocity ``v_tip`` (L/s of
    controller time, i.e. observed over VELOCITY_TIME)."""
    obs = np.zeros(max(s.stop for s in structure.values()), dtype=np.float32)
    m = (structure["target"].stop - structure["target"].start) // 3
    shape = np.linspace(0.1, 1.0, m) ** 2
    tgt = np.stack([np.linspace(0.1, 1.0, m), target_tip[0] * shape, target_tip[1] * shape], 1)
    pos = tgt.copy()
    pos[-1, 1:] -= np.asarray(e_tip)
    vel = np.zeros_like(pos)
    vel[-1, 1:] = np.asarray(v_tip) * VELOCITY_TIME
    obs[structure["target"]] = tgt.ravel()
    obs[structure["positions"]] = pos.ravel()
    obs[structure["velocities"]] = vel.ravel()
    return obs


# ------------------------------------------------------------------ the spec
def test_spec_reads_dimension_tendons_and_time_scale_from_the_env(env, structure):
    u = env.unwrapped
    u.reset(seed=5)
    before = u.np_random.bit_generator.state
    spec = make_controller("pid", env).spec
    assert u.np_random.bit_generator.state == before  # calibration keeps the generator
    assert spec.dim == 3 and spec.tendon_angles == SMALL.tendon_angles
    assert spec.time_scale == 5.0 and spec.control_period == u._period
    ctl = make_controller("pid", env)
    assert ctl.dt == pytest.approx(0.02 / 5.0, rel=1e-3)  # controller time
    assert ctl.state_names == ("integral_n1", "integral_n2", "jammed", "calm_time",
                               "jam_time", "hold_n1", "hold_n2", "jam_target_n1",
                               "jam_target_n2")
    # feed-forward: (start, 0) and (|target tip offset|, 0.6), checked against the world
    # geometry (m) of the simulated target and start, not the observation it was read from:
    # the tips' distances from the axis line through the base, in units of L
    (x0, a0), (x1, a1) = spec.feedforward
    u.reset(seed=0)
    frame = SMALL.frame  # rows: axis, n1, n2

    def lateral(p):
        d = p - u.segment.core_positions()[0]
        return d - (d @ frame[0]) * frame[0]

    tgt = lateral(u._target_shape(0)[-1])
    assert (a0, a1) == (0.0, 0.6)
    assert x1 == pytest.approx(np.linalg.norm(tgt) / SMALL.length, rel=1e-5)
    assert x0 == pytest.approx(np.linalg.norm(lateral(u.segment.tip_position()))
                               / SMALL.length, rel=1e-5, abs=1e-6)
    assert x0 < 0.05 * x1  # the start is straight, the target bent (0.2 L)
    # ... toward the target's direction, pi/2 from n1 toward n2 (measured 92.8 deg)
    assert math.degrees(math.atan2(tgt @ frame[2], tgt @ frame[1])) == pytest.approx(90, abs=15)
    # from the layout alone: 3D inferred from the action size, the default 3D map
    spec2 = control_spec(structure)
    assert spec2.dim == 3 and spec2.feedforward == DEFAULT_FEEDFORWARD_3D
    assert np.allclose(spec2.tendon_angles, SMALL.tendon_angles)
    with pytest.raises(ValueError, match="last_action"):
        ControlSpec(structure, dim=3, tendon_angles=(0.0, 1.0))
    with pytest.raises(ValueError, match="dim=4"):
        ControlSpec(structure, dim=4, tendon_angles=(0.0,) * 4)


def test_tendon_map_and_feedforward_direction(structure):
    spec = control_spec(structure)
    a = np.array([[0.5, 0.0], [-0.3, 0.4], [2.0, -3.0], [0.0, 0.0]])
    t = spec.tendon_fractions(a)
    np.testing.assert_allclose(t, [[0.5, 0, 0, 0], [0, 0.4, 0.3, 0], [1, 0, 0, 1],
                                   [0, 0, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(spec.saturate(a), [[0.5, 0], [-0.3, 0.4], [1, -1], [0, 0]],
                               atol=1e-12)
    ff = spec.feedforward_vector(np.array([[0.0, -0.2], [0.3, 0.4], [0.0, 0.0]]))
    mag = spec.actuation_for(np.array([0.2, 0.5, 0.0]))
    np.testing.assert_allclose(ff, [[0, -mag[0]], [0.6 * mag[1], 0.8 * mag[1]], [0, 0]],
                               atol=1e-12)


def test_feedback_pulls_toward_the_error(structure):
    """An error toward +n2 (with the target itself in -n1): PID adds tendon 2 (90 degrees)
    to the feed-forward's tendon 3; bang-bang pulls fully toward the error."""
    pid = make_controller("pid", structure, vacuum=0.0, kd=0.0, ki=0.0)
    a, _ = pid.predict(synthetic(structure, (0.0, 0.1), target_tip=(-0.2, 0.0)))
    ff = pid.spec.actuation_for(0.2)
    np.testing.assert_allclose(a, [0.0, 0.0, pid.kp * 0.1, ff, 0.0], rtol=1e-5)
    bb = make_controller("bang-bang", structure, lead=0.0)
    a, _ = bb.predict(synthetic(structure, (0.03, 0.04)))
    np.testing.assert_allclose(a, [0.0, 0.6, 0.8, 0.0, 0.0], rtol=1e-5, atol=1e-7)
    e, rate = tracking_error(pid.parse(synthetic(structure, (0.03, -0.02), (0.5, 0.0))[None]))
    np.testing.assert_allclose(e, [[0.03, -0.02]], rtol=1e-5)
    np.testing.assert_allclose(rate, [[-0.5, 0.0]], rtol=1e-5)


@pytest.mark.parametrize("name", NAMES)
def test_batch_agrees_with_single(structure, name):
    ctl = make_controller(name, structure)
    rng = np.random.default_rng(1)
    seqs = [[synthetic(structure, rng.normal(0, 0.03, 2), rng.normal(0, 0.3, 2))
             for _ in range(6)] for _ in range(3)]
    st, singles = None, [[] for _ in range(3)]
    for i in range(3):
        s = None
        for obs in seqs[i]:
            a, s = ctl.predict(obs, state=s)
            singles[i].append((a, s))
    for k in range(6):
        a, st = ctl.predict(np.stack([seqs[i][k] for i in range(3)]), state=st)
        for i in range(3):
            assert np.array_equal(a[i], singles[i][k][0])
            assert np.array_equal(st[i], singles[i][k][1])


# ------------------------------------------------------------------ on the env
@pytest.mark.parametrize("name", NAMES)
def test_controllers_act_within_bounds_and_reset_between_episodes(env, name):
    """Two episodes from the same reset seed, the memory carried across: the second
    repeats the first exactly, because episode_start resets the memory."""
    ctl = make_controller(name, env)
    state, runs = None, []
    for _ in range(2):
        obs, _ = env.reset(seed=0)
        actions = []
        for k in range(env.unwrapped.episode_length):
            a, state = ctl.predict(obs, state=state, episode_start=np.array([k == 0]))
            assert a.shape == (5,) and a.dtype == np.float32
            assert np.all(a >= 0.0) and np.all(a <= 1.0) and a in env.action_space
            obs, reward, term, trunc, info = env.step(a)
            assert not term and math.isfinite(reward)
            actions.append(a)
        assert trunc
        runs.append(np.array(actions))
    assert np.array_equal(runs[0], runs[1])
    assert runs[0][:, 1:].max() > 0  # it pulls a tendon


@pytest.mark.slow
def test_pid_reduces_the_tip_error_toward_an_out_of_plane_target():
    """Default 3D segment and control period (0.1 s), default PID: one target bent toward
    -n2 (270 degrees, 0.5 of 4 N), out of the segment's n1 bending plane. From rest, the
    lateral tip error (against the target's tip, from the observation) must fall to a
    third within 10 steps (1 s) and stay in the n2 direction (no swing into n1)."""
    e = gym.make("JamSegment3D-v0", target_actuations=(0.5,),
                 target_directions=(1.5 * math.pi,), settle_time=1.0,
                 payload_time_range=(1.0, 1.0))
    ctl = make_controller("pid", e)
    s = e.unwrapped.observation_structure
    obs, _ = e.reset(seed=0)
    st, errs = None, []

    def tip_error(o):
        tip = o[s["positions"]].reshape(-1, 3)[-1]
        tgt = o[s["target"]].reshape(-1, 3)[-1]
        return tgt[1:] - tip[1:]

    e0 = tip_error(obs)
    assert e0[1] < -0.1 and abs(e0[0]) < 0.01  # the target is out of the n1 plane
    for k in range(10):
        a, st = ctl.predict(obs, state=st, episode_start=np.array([k == 0]))
        obs, _, term, _, info = e.step(a)
        assert not term
        errs.append(tip_error(obs))
    errs = np.array(errs)
    mag = np.linalg.norm(errs, axis=1)  # measured: 0.185 L -> 0.031 L after 10 steps
    assert mag[-1] < np.linalg.norm(e0) / 3
    assert mag[-4:].max() < np.linalg.norm(e0) / 2 and np.all(np.diff(mag[:6]) < 0)
    assert np.abs(errs[:, 0]).max() < 0.05
    e.close()
