"""JamSegment3D-v0: Gymnasium API and checker, spaces, determinism, reward terms, actions,
pickling, rendering and the native vector env against single envs.

A small 3D segment keeps these cheap (6 cm, 7 core nodes, ~450 particles: about 0.6
simulated s per CPU s), with 0.02 s control steps, a short settling run and one target in
the n2 direction; envs of the same segment share its settled start and its target (the
process cache), so only the first env pays for them.
"""

from __future__ import annotations

import copy
import inspect
import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from rollouts import assert_same, rollout

import jamgym  # noqa: F401  (registers the ids)
from envs.jam_segment import DEFAULT_EPISODE_LENGTH, JamSegmentEnv
from envs.jam_segment3d import JamSegment3DEnv
from envs.vector import JamSegment3DVectorEnv, make_vector_env
from jamgym import SegmentConfig

SMALL = SegmentConfig(dim=3, length=0.06, n_core=7, packing_fraction=0.5)
KW = dict(config=SMALL, control_period=0.02, episode_length=6, settle_time=0.5,
          target_actuations=(0.6,), target_directions=(math.pi / 2,))
WEIGHTED = ("reward_shape", "reward_payload", "reward_actuation", "reward_vacuum",
            "reward_unstable")
N_ACT = 5  # vacuum + 4 tendons


@pytest.fixture(scope="module")
def env():
    e = JamSegment3DEnv(**KW)
    yield e
    e.close()


def _actions(n, seed=0, shape=(N_ACT,)):
    return np.random.default_rng(seed).random((n, *shape)).astype(np.float32)


# ------------------------------------------------------------------ registration and API
def test_registration_and_defaults():
    spec = gym.spec("JamSegment3D-v0")
    assert spec.entry_point == "envs.jam_segment3d:JamSegment3DEnv"
    assert spec.vector_entry_point == "envs.vector:JamSegment3DVectorEnv"
    default = inspect.signature(JamSegment3DEnv).parameters["episode_length"].default
    assert default == DEFAULT_EPISODE_LENGTH
    assert spec.max_episode_steps is None  # the env truncates itself at episode_length
    # timings of the default 3D segment (mass_scaling 25): the 2D ones times sqrt(25)
    e = JamSegment3DEnv(config=SMALL, settle_time=0.5, target_actuations=(0.6,),
                        target_directions=(math.pi / 2,))
    assert e.time_scale == 5.0
    assert e.control_period == pytest.approx(0.1) and e.vacuum_time_constant == 0.75
    assert e.max_actuation == 4.0 and e.metadata["render_fps"] == 10
    assert JamSegment3DEnv.__init__.__kwdefaults__["settle_time"] is None  # 0.4 x 5 s


def test_check_env_passes_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        e = gym.make("JamSegment3D-v0", render_mode="rgb_array", **KW)
        assert e.spec.max_episode_steps is None
        check_env(e.unwrapped)
        e.close()


def test_spaces_and_structure(env):
    assert env.action_space == gym.spaces.Box(0.0, 1.0, (N_ACT,), np.float32)
    assert env.n_tendons == 4
    space = env.observation_space
    assert space.dtype == np.float32
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
    n = SMALL.n_core - 1
    sizes = {k: s.stop - s.start for k, s in env.observation_structure.items()}
    assert sizes == {"positions": 3 * n, "velocities": 3 * n, "vacuum": 1,
                     "last_action": N_ACT, "target": 3 * n, "time": 1}
    assert sum(sizes.values()) == space.shape[0]
    obs, _ = env.reset(seed=0)
    s = env.observation_structure
    # (s, n1, n2) in units of L: the settled vented segment hangs along its axis
    pos = obs[s["positions"]].reshape(n, 3)
    assert np.all(np.diff(pos[:, 0]) > 0) and pos[-1, 0] == pytest.approx(1.0, abs=0.02)
    assert np.abs(pos[:, 1:]).max() < 0.01
    # the target bends toward n2 (target_directions = 90 degrees)
    tip = obs[s["target"]].reshape(n, 3)[-1]
    assert tip[2] > 0.1 and abs(tip[1]) < 0.1 * tip[2]


# ------------------------------------------------------------------ determinism
def test_reset_is_reproducible_and_two_envs_agree(env):
    obs1, info1 = env.reset(seed=3)
    env.step(np.ones(N_ACT, np.float32))
    obs2, info2 = env.reset(seed=3)
    assert np.array_equal(obs1, obs2) and info1 == info2
    actions = _actions(3, seed=5)
    other = JamSegment3DEnv(**KW)
    assert_same(rollout(env, 11, actions), rollout(other, 11, actions))


# ------------------------------------------------------------------ rewards and actions
def test_reward_terms_sum_to_the_reward(env):
    obs, _ = env.reset(seed=1, options={"payload_fraction": 0.5})
    s = env.observation_structure
    for k, a in enumerate(_actions(env.episode_length, seed=2) * 1.2 - 0.1):
        obs, reward, terminated, truncated, info = env.step(a)
        assert obs.dtype == np.float32 and obs in env.observation_space
        assert not terminated and not info["unstable"]
        assert truncated == (k == env.episode_length - 1)
        assert reward == pytest.approx(sum(info[n] for n in WEIGHTED), abs=1e-12)
        applied = np.clip(a, 0.0, 1.0)
        assert np.array_equal(obs[s["last_action"]], applied)
        # a^2 = sum of the squared tendon fractions
        assert info["actuation_cost"] == pytest.approx(float((applied[1:] ** 2).sum()),
                                                       rel=1e-6)
        assert info["reward_actuation"] == pytest.approx(-0.05 * info["actuation_cost"])
        assert info["shape_error"] >= 0 and math.isfinite(info["shape_error"])
    assert info["payload_hung"] and info["payload_deflection"] > 0


def test_each_tendon_pulls_the_tip_toward_its_side(env):
    """Tendon 2 (anchor at 90 degrees) bends toward +n2, tendon 3 (180) toward -n1."""
    n = SMALL.n_core - 1
    s = env.observation_structure
    for k, axis, sign in ((2, 2, 1.0), (3, 1, -1.0)):
        env.reset(seed=0)
        a = np.zeros(N_ACT, np.float32)
        a[k] = 1.0
        for _ in range(4):
            obs, *_ = env.step(a)
        tip = obs[s["positions"]].reshape(n, 3)[-1]
        assert sign * tip[axis] > 0.02
        assert abs(tip[3 - axis]) < 0.2 * abs(tip[axis])


def test_bad_actions_and_arguments_are_refused(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(5,\)"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="target_directions=.* one angle per target"):
        JamSegment3DEnv(**{**KW, "target_directions": (0.0, 1.0)})
    with pytest.raises(ValueError, match=r"target_directions\[0\]=nan"):
        JamSegment3DEnv(**{**KW, "target_directions": (math.nan,)})
    with pytest.raises(ValueError, match=r"config.dim=2: JamSegment3DEnv needs a "
                                         r"SegmentConfig\(dim=3\)"):
        JamSegment3DEnv(config=SegmentConfig(), target_actuations=(0.6,),
                        target_directions=(0.0,))
    with pytest.raises(ValueError, match=r"config.dim=3: JamSegmentEnv needs"):
        JamSegmentEnv(config=SMALL)


def test_unstable_step_terminates_with_a_finite_observation(env):
    obs0, _ = env.reset(seed=0)
    saved = env.max_actuation
    env.max_actuation = 1e5
    try:
        obs, reward, terminated, truncated, info = env.step(
            np.array([0.0, 1.0, 0.0, 0.0, 0.0], np.float32))
    finally:
        env.max_actuation = saved
    assert terminated and not truncated and info["unstable"]
    assert np.array_equal(obs, obs0) and np.isfinite(obs).all()
    assert reward == pytest.approx(sum(info[n] for n in WEIGHTED))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(N_ACT, np.float32))


# ------------------------------------------------------------------ pickling and rendering
def test_pickle_round_trip_continues_the_episode(env):
    # hung at the start of step 2, with a lateral load (per-episode state, as in v1)
    env.reset(seed=2, options={"payload_fraction": 0.3, "lateral_load": 0.1,
                               "lateral_angle": 1.0})
    for a in _actions(3, seed=4):
        env.step(a)
    assert env._hung and env._side_force.any()
    clones = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    actions = _actions(3, seed=1)  # to the end of the episode (6 steps)
    ref = [env.step(a) for a in actions] + [env.reset()]  # the generator travelled too
    assert ref[-2][3] and ref[-2][4]["lateral_load"] == 0.1
    for clone in clones:
        assert_same(ref, [clone.step(a) for a in actions] + [clone.reset()])


def test_render_gives_an_rgb_frame():
    e = JamSegment3DEnv(render_mode="rgb_array", **KW)
    e.reset(seed=0)
    e.step(np.array([0.5, 0.0, 1.0, 0.0, 0.0], np.float32))
    frame = e.render()
    assert frame.dtype == np.uint8 and frame.shape == (400, 400, 3)
    assert frame.std() > 10  # not blank
    e.close()


# ------------------------------------------------------------------ the native vector env
def test_make_vec_is_the_native_vector_env_and_equals_sync():
    kw = dict(KW, episode_length=3)
    native = gym.make_vec("JamSegment3D-v0", num_envs=2, **kw)
    sync = gym.make_vec("JamSegment3D-v0", num_envs=2, vectorization_mode="sync", **kw)
    try:
        assert isinstance(native.unwrapped, JamSegment3DVectorEnv)
        assert native.action_space.shape == (2, N_ACT)
        r1, r2 = native.reset(seed=4), sync.reset(seed=4)
        assert np.array_equal(r1[0], r2[0])
        dones = 0
        for a in _actions(7, seed=6, shape=(2, N_ACT)):  # two autoresets (NEXT_STEP)
            o1, rew1, te1, tr1, i1 = native.step(a)
            o2, rew2, te2, tr2, i2 = sync.step(a)
            assert np.array_equal(o1, o2) and np.array_equal(rew1, rew2)
            assert np.array_equal(te1, te2) and np.array_equal(tr1, tr2)
            assert set(i1) == set(i2)
            assert all(np.array_equal(i1[k], i2[k]) for k in i1)
            dones += int(tr1.sum())
        assert dones == 4
    finally:
        native.close()
        sync.close()


def test_vector_env_same_step_equals_single_envs():
    kw = dict(KW, episode_length=2)
    v = make_vector_env(2, env_id="JamSegment3D-v0", autoreset_mode=AutoresetMode.SAME_STEP,
                        **kw)
    singles = [JamSegment3DEnv(**kw) for _ in range(2)]
    try:
        obs, _ = v.reset(seed=[8, 9])
        for i, e in enumerate(singles):
            assert np.array_equal(obs[i], e.reset(seed=8 + i)[0])
        for t, a in enumerate(_actions(3, seed=7, shape=(2, N_ACT))):
            o, r, term, trunc, info = v.step(a)
            for i, e in enumerate(singles):
                o1, r1, t1, tr1, _ = e.step(a[i])
                assert r[i] == r1 and term[i] == t1 and trunc[i] == tr1
                if tr1:  # SAME_STEP: the final observation is in the info
                    assert np.array_equal(info["final_obs"][i], o1)
                    o1, _ = e.reset()
                assert np.array_equal(o[i], o1), (t, i)
    finally:
        v.close()
    with pytest.raises(ValueError, match="env_id='JamSegment4D-v0'"):
        make_vector_env(1, env_id="JamSegment4D-v0")


def test_lateral_load_points_around_the_axis():
    """3D lateral load: ``lateral_load`` N at ``lateral_angle`` from n1 toward n2, normal to
    the axis, drawn uniformly over the circle; on from the payload's step."""
    e = JamSegment3DEnv(lateral_load_range=(0.1, 0.1), payload_time_range=(0.0, 0.0), **KW)
    frame = e.segment.frame  # rows: axis, n1, n2
    angles = []
    for s in range(6):
        _, info = e.reset(seed=s)
        assert not e.segment._tip_force.any()
        e.step(np.zeros(N_ACT, np.float32))
        ang = info["lateral_angle"]
        angles.append(ang)
        np.testing.assert_allclose(
            e.segment._tip_force, 0.1 * (math.cos(ang) * frame[1] + math.sin(ang) * frame[2]),
            atol=1e-15)
        assert abs(e.segment._tip_force @ frame[0]) < 1e-15
    assert min(angles) >= 0.0 and max(angles) < 2 * math.pi and len(set(angles)) == 6
    e.close()
