"""Baseline controllers: bounds, memory and episode starts, batches, gate logic, settling."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import jamgym  # noqa: F401  (registers JamSegment-v0)
from agents.controllers import (
    CONTROLLERS,
    DEFAULT_FEEDFORWARD,
    PID_SETTLING_ERROR,
    PID_SETTLING_TIME,
    ControlSpec,
    make_controller,
)
from envs.jam_segment import VELOCITY_TIME

NAMES = ("pid", "bang-bang", "never-jam", "always-jam", "open-loop")
#: a cheap env: 5 ms control steps, 12 steps, one target (0.6 of the tendon maximum)
CHEAP = {"control_period": 0.005, "episode_length": 12, "target_actuations": (0.6,)}


@pytest.fixture(scope="module")
def env():
    e = gym.make("JamSegment-v0", **CHEAP)
    yield e
    e.close()


@pytest.fixture(scope="module")
def structure(env):
    return dict(env.unwrapped.observation_structure)


def synthetic(structure, e_tip, v_tip=0.0, target_tip=0.1366):
    """An observation whose centreline is the target's but for the tip's lateral offset:
    tracking error ``e_tip`` (L), tip lateral velocity ``v_tip`` (L/s)."""
    obs = np.zeros(max(s.stop for s in structure.values()), dtype=np.float32)
    m = (structure["target"].stop - structure["target"].start) // 2
    tgt = np.stack([np.linspace(0.05, 1.0, m), target_tip * np.linspace(0.05, 1.0, m) ** 2], 1)
    pos = tgt.copy()
    pos[-1, 1] -= e_tip
    vel = np.zeros_like(pos)
    vel[-1, 1] = v_tip * VELOCITY_TIME
    obs[structure["target"]] = tgt.ravel()
    obs[structure["positions"]] = pos.ravel()
    obs[structure["velocities"]] = vel.ravel()
    return obs


def test_registry_and_factory(structure):
    from agents.evaluate import AGENTS

    assert tuple(CONTROLLERS) == NAMES
    assert AGENTS == NAMES + ("ppo",)
    with pytest.raises(ValueError, match="not one of"):
        make_controller("pd", structure)
    with pytest.raises(TypeError, match="unexpected keyword"):
        make_controller("pid", structure, kq=1.0)
    with pytest.raises(ValueError, match="unjam_error"):
        make_controller("pid", structure, settle_error=0.2, unjam_error=0.1)


def test_feedforward_map_is_monotone_and_clipped():
    spec = ControlSpec({"positions": slice(0, 2), "velocities": slice(2, 4),
                        "vacuum": slice(4, 5), "target": slice(5, 7)})
    x = np.array([p[0] for p in DEFAULT_FEEDFORWARD])
    np.testing.assert_allclose(spec.actuation_for(x), [p[1] for p in DEFAULT_FEEDFORWARD])
    grid = spec.actuation_for(np.linspace(-0.5, 1.0, 301))
    assert np.all(np.diff(grid) >= 0) and grid[0] == 0.0 and grid[-1] == 1.0


def test_calibration_from_env_matches_default_and_keeps_rng(env):
    u = env.unwrapped
    u.reset(seed=123)
    before = u.np_random.bit_generator.state
    ctl = make_controller("pid", env)
    assert u.np_random.bit_generator.state == before
    assert ctl.dt == pytest.approx(0.005, rel=1e-3)
    pts = dict((a, x) for x, a in ctl.spec.feedforward)
    ref = dict((a, x) for x, a in DEFAULT_FEEDFORWARD)
    assert set(pts) == {0.0, 0.6}
    # the constants are the shipped states' (the same on every machine), rounded
    for a, x in pts.items():
        assert x == pytest.approx(ref[a], abs=1e-6)
    # and a tendon bends the vented segment toward its side, more for a larger pull
    offsets = [x for x, _ in DEFAULT_FEEDFORWARD]
    assert abs(offsets[0]) < 0.01 and np.all(np.diff(offsets) > 0.03)


def test_calibration_from_a_vector_env_and_its_sb3_adapter_is_the_envs():
    """The feed-forward of a controller built from a vector env (native, or behind the
    SB3 adapter that ``jamgym evaluate`` and the PPO residual base use) is calibrated from
    its own sub-environment, as from a single env; for JamSegment-v1, whose conditioned
    start and targets differ from v0's, not v0's constants."""
    from gymnasium.vector import AutoresetMode

    from agents.sb3_vec import GymVecEnvAdapter
    from envs.vector import make_vector_env

    kw = dict(CHEAP, lateral_load_range=(0.05, 0.15), conditioning_cycles=1)
    single = make_controller("bang-bang", gym.make("JamSegment-v0", **kw)).spec.feedforward
    venv = make_vector_env(2, env_id="JamSegment-v0", **kw)
    adapter = GymVecEnvAdapter(make_vector_env(2, env_id="JamSegment-v0",
                                               autoreset_mode=AutoresetMode.SAME_STEP, **kw))
    assert make_controller("bang-bang", venv).spec.feedforward == single
    assert make_controller("bang-bang", adapter).spec.feedforward == single
    assert single[0][0] != pytest.approx(DEFAULT_FEEDFORWARD[0][0], abs=1e-3)
    venv.close()
    adapter.close()


@pytest.mark.parametrize("name", NAMES)
def test_rollouts_act_within_bounds(env, name):
    ctl = make_controller(name, env)
    space = env.action_space
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        state, start, acts = None, True, []
        for _ in range(CHEAP["episode_length"]):
            a, state = ctl.predict(obs, state=state, episode_start=np.array([start]))
            start = False
            assert a.dtype == np.float32 and a.shape == (2,) and space.contains(a)
            assert state.shape == (ctl.state_size,)
            acts.append(a)
            obs, _, term, trunc, _ = env.step(a)
            assert not term
        acts = np.array(acts)
        if name == "never-jam":
            assert np.all(acts[:, 0] == 0) and np.allclose(acts[:, 1], 0.6)
        elif name == "always-jam":
            assert np.all(acts[:, 0] == 1) and np.allclose(acts[:, 1], 0.6)
        elif name == "open-loop":  # the bending ramp, before any jam (0.7 s)
            assert np.all(acts[:, 0] == 0) and np.all(np.diff(acts[:, 1]) > 0)
            assert acts[0, 1] == pytest.approx(0.6 * 0.005 / 0.6, rel=1e-3)
        else:  # a bent target from rest: the tendon pulls
            assert acts[0, 1] > 0.5 and np.all(acts[:, 0] == 0)


def _sequence(structure, n=10, scale=1.0):
    return [synthetic(structure, scale * 0.05 * np.cos(0.7 * k), scale * 0.2 * np.sin(0.7 * k))
            for k in range(n)]


@pytest.mark.parametrize("name", NAMES)
def test_state_resets_at_episode_start(structure, name):
    ctl = make_controller(name, structure)
    seq = _sequence(structure)
    state = None
    for k, o in enumerate(seq):
        _, state = ctl.predict(o, state=state, episode_start=np.array([k == 0]))
    init = ctl.initial_state(1)[0]
    assert not np.array_equal(state, init)  # the memory is used
    fresh_a, fresh_s = ctl.predict(seq[0])
    a, s = ctl.predict(seq[0], state=state, episode_start=np.array([True]))
    assert np.array_equal(a, fresh_a) and np.array_equal(s, fresh_s)
    a2, s2 = ctl.predict(seq[0], state=state, episode_start=np.array([False]))
    assert not np.array_equal(s2, fresh_s)
    # in a batch, only the rows that start again are reset
    both = np.stack([state, state])
    ab, sb = ctl.predict(np.stack([seq[0], seq[0]]), state=both,
                         episode_start=np.array([True, False]))
    assert np.array_equal(ab[0], fresh_a) and np.array_equal(sb[0], fresh_s)
    assert np.array_equal(ab[1], a2) and np.array_equal(sb[1], s2)
    assert np.array_equal(state, both[0])  # the caller's state is not modified


@pytest.mark.parametrize("name", NAMES)
def test_batch_agrees_with_single(structure, name):
    ctl = make_controller(name, structure)
    seqs = [_sequence(structure, 15, scale) for scale in (0.2, 1.0, -0.6)]
    singles = []
    for seq in seqs:
        st, out = None, []
        for k, o in enumerate(seq):
            a, st = ctl.predict(o, state=st, episode_start=np.array([k == 0]))
            out.append((a, st))
        singles.append(out)
    st = None
    for k in range(15):
        obs = np.stack([seq[k] for seq in seqs])
        a, st = ctl.predict(obs, state=st, episode_start=np.full(3, k == 0))
        assert a.shape == (3, 2) and a.dtype == np.float32
        for i in range(3):
            assert np.array_equal(a[i], singles[i][k][0])
            assert np.array_equal(st[i], singles[i][k][1])


def test_pid_vacuum_gate_hysteresis_hold_and_relax(structure):
    ctl = make_controller("pid", structure, control_period=0.01, settle_error=0.01,
                          settle_velocity=0.05, settle_time=0.05, unjam_error=0.1,
                          relax_delay=0.1, relax_time=0.05, relax_fraction=0.5)
    st = None

    def step(e, v=0.0):
        nonlocal st
        a, st = ctl.predict(synthetic(structure, e, v), state=st)
        return a

    assert all(step(0.05)[0] == 0 for _ in range(5))  # far: vented
    assert all(step(0.005, 0.2)[0] == 0 for _ in range(10))  # close but moving: vented
    calm = [step(0.005)[0] for _ in range(6)]
    # jams after 0.05 s calm (5 steps: the 5th), at the partial jam_vacuum
    assert calm == pytest.approx([0, 0, 0, 0, ctl.jam_vacuum, ctl.jam_vacuum])
    hold = ctl.spec.actuation_for(0.1366) + ctl.ki * st[0]
    # off target, but inside the hysteresis band: still jammed; jammed for 0.01 s at the
    # 6th calm step, so these steps are 0.02, 0.03, ... s into the jam
    held = [step(0.05)[1] for _ in range(15)]
    assert st[1] == 1.0
    factor = np.r_[np.ones(9), 0.9, 0.8, 0.7, 0.6, 0.5, 0.5]  # held 0.1 s, then ramped
    np.testing.assert_allclose(held, hold * factor, rtol=1e-5)  # to half over 0.05 s
    a = step(0.2)  # beyond unjam_error: vented and tracking again
    assert a[0] == 0 and a[1] == 1.0


@pytest.mark.parametrize("name", ["pid", "bang-bang"])
def test_gate_vents_on_a_new_target_only_with_vent_on_target(structure, name):
    """``vent_on="target"``: an error that a load makes (the target still) is carried
    jammed; a target that moves by more than ``unjam_error`` vents; the default vents on
    the error."""
    kw = dict(control_period=0.01, settle_error=0.01, settle_velocity=0.05,
              settle_time=0.05, unjam_error=0.1)
    with pytest.raises(ValueError, match="vent_on='load' is not one of error, target"):
        make_controller(name, structure, vent_on="load", **kw)
    for rule in ("error", "target"):
        ctl = make_controller(name, structure, vent_on=rule, **kw)
        jam, st = ctl.jam_vacuum, None

        def step(e, tip=0.1366, ctl=ctl):
            nonlocal st
            a, st = ctl.predict(synthetic(structure, e, target_tip=tip), state=st)
            return a[0]

        assert [step(0.005) for _ in range(6)][-2:] == [jam, jam]  # jammed when calm
        loaded = step(0.2)  # the tip pushed 0.2 L off a target that has not moved
        assert loaded == (0.0 if rule == "error" else jam)
        if rule == "target":
            assert step(0.2, tip=0.1366 - 0.05) == jam  # the target moves, within the band
            assert step(0.0, tip=0.1366 + 0.15) == 0.0  # a new target: vented
            assert [step(0.005, tip=0.2866) for _ in range(6)][-1] == jam  # jams again
            assert step(0.2, tip=0.2866) == jam  # and remembers the new target


def test_pid_anti_windup(structure):
    ctl = make_controller("pid", structure, vacuum=0.0)
    ci = ctl.state_names.index("integral")
    st = None
    for _ in range(50):  # saturated toward +: the integrator must not wind up
        a, st = ctl.predict(synthetic(structure, 0.5), state=st)
        assert a[1] == 1.0
    assert st[ci] == 0.0
    a, st = ctl.predict(synthetic(structure, -0.02), state=st)
    ff = ctl.spec.actuation_for(0.1366)
    assert a[1] == pytest.approx(ff - ctl.kp * 0.02, rel=1e-5)  # out of saturation at once
    for _ in range(2000):  # a small persistent error: the integral is clamped
        _, st = ctl.predict(synthetic(structure, 0.01), state=st)
    assert ctl.ki * st[ci] == pytest.approx(ctl.integral_limit)


def test_bang_bang_switches_on_the_error(structure):
    ctl = make_controller("bang-bang", structure, lead=0.0)
    assert ctl.predict(synthetic(structure, 0.01))[0][1] == 1.0
    assert ctl.predict(synthetic(structure, -0.01))[0][1] == 0.0
    lead = make_controller("bang-bang", structure, lead=0.1)
    # short of the target but closing fast: the lead switches off early
    assert lead.predict(synthetic(structure, 0.01, 0.5))[0][1] == 0.0
    db = make_controller("bang-bang", structure, lead=0.0, deadband=0.02)
    a, st = db.predict(synthetic(structure, 0.05))
    assert db.predict(synthetic(structure, 0.01), state=st)[0][1] == 1.0  # kept in the band


def test_sb3_evaluate_policy_runs_a_controller():
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv

    kw = dict(CHEAP, episode_length=8)
    venv = DummyVecEnv([lambda: gym.make("JamSegment-v0", **kw)])
    ctl = make_controller("pid", venv)
    venv.seed(3)
    rewards, lengths = evaluate_policy(ctl, venv, n_eval_episodes=2, deterministic=True,
                                       return_episode_rewards=True, warn=False)
    assert lengths == [8, 8]
    e = gym.make("JamSegment-v0", **kw)
    obs, _ = e.reset(seed=3)
    st, total = None, 0.0
    for k in range(8):
        a, st = ctl.predict(obs, state=st, episode_start=np.array([k == 0]))
        obs, r, *_ = e.step(a)
        total += r
    assert rewards[0] == pytest.approx(total, rel=1e-5)
    assert rewards[0] < 0


@pytest.mark.slow
@pytest.mark.parametrize("target", [1, 2])
def test_pid_settles_on_a_reachable_target(target):
    """Default env (0.02 s control steps): from rest, the default PID brings the shape error
    on target 1 or 2 (0.6 and 0.8 of the tendon maximum, the slowest) below
    PID_SETTLING_ERROR within PID_SETTLING_TIME, keeps it there, then the gate jams
    before the payload (at the episode's end, 2 s)."""
    e = gym.make("JamSegment-v0")
    ctl = make_controller("pid", e)
    obs, _ = e.reset(seed=0, options={"target_index": target, "payload_fraction": 1.0})
    st, errs, t, jammed = None, [], [], False
    for k in range(100):  # 2 s
        a, st = ctl.predict(obs, state=st, episode_start=np.array([k == 0]))
        if a[0] > 0:
            jammed = True
            break
        obs, _, term, _, info = e.step(a)
        assert not term
        errs.append(info["shape_error"])
        t.append(info["time"])
    errs, t = np.array(errs), np.array(t)
    assert errs[0] > 2 * PID_SETTLING_ERROR  # not settled from the start
    assert jammed, "the gate did not jam within the episode"
    window = t >= PID_SETTLING_TIME - 1e-9
    assert window.any()  # the jam comes after the settling time
    assert errs[window].max() < PID_SETTLING_ERROR  # settled by then, and stays
    assert len(errs) >= 15 and errs[-15:].max() < PID_SETTLING_ERROR  # calm 0.3 s, then jam
