"""Episode state and its boundaries: pickled and deep-copied envs continue bit for bit with
every per-episode option, unpickling leaves the process caches alone, ``episode_length``
governs ``gymnasium.make``/``make_vec``, a finished episode refuses more steps, and the
vector env checks the shape of its action batch.

Short episodes of the default planar segment (its start state and target are cached for
the whole module; ``JamSegment-v1`` adds one conditioning cycle to its start state); the
pickling tests run for both physics models (``model="dem"`` and ``"reduced"``).
"""

from __future__ import annotations

import copy
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
from rollouts import assert_same

import jamgym  # noqa: F401  (registers the ids)
from envs import jam_segment
from envs.jam_segment import JamSegmentEnv
from envs.vector import JamSegmentVectorEnv

pytestmark = pytest.mark.slow

KW = dict(control_period=0.02, episode_length=8, target_actuations=(0.7,))
#: every option that holds per-episode state, with a payload and a lateral load hung at
#: step 2 (of 8)
OPTIONS = {"target_index": 0, "payload_mass": 0.03, "payload_fraction": 0.25,
           "lateral_load": 0.1, "lateral_angle": math.pi}


def _copies(env):
    return [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]


def _continue(env, clones, actions):
    """Step the env and its clones through ``actions`` to the end of the episode, then
    reset all of them (unseeded: the generator travelled too): every return identical."""
    ref = [env.step(a) for a in actions] + [env.reset()]
    for c in clones:
        assert_same(ref, [c.step(a) for a in actions] + [c.reset()])
    return ref


@pytest.mark.parametrize("model", ["dem", "reduced"])
@pytest.mark.parametrize("kwargs", [
    dict(),
    dict(actuation="tip_force"),
    dict(observe_payload=True, lateral_load_range=(0.05, 0.15), actuation_weight=0.2),
], ids=["tendon", "tip_force", "payload_lateral"])
def test_pickle_and_deepcopy_continue_mid_episode_bit_for_bit(kwargs, model):
    env = JamSegmentEnv(**KW, **kwargs, model=model)
    rng = np.random.default_rng(5)
    env.reset(seed=3, options=OPTIONS)
    for _ in range(3):  # past the hang (step 2): payload and lateral load on
        env.step(rng.random(2).astype(np.float32))
    assert env._hung and env._side_force.any()
    clones = _copies(env)
    for c in clones:
        assert c._lateral_load == 0.1 and np.array_equal(c._side_force, env._side_force)
    ref = _continue(env, clones, rng.random((KW["episode_length"] - 3, 2)).astype(np.float32))
    assert ref[-2][3]  # truncated
    assert all(r[4]["lateral_load"] == 0.1 for r in ref[:-1])


@pytest.mark.parametrize("model", ["dem", "reduced"])
def test_pickle_of_jamsegment_v1_through_gymnasium_make_continues_the_lateral_load(model):
    """The registered v1 (lateral load drawn, one conditioning cycle) with its wrappers."""
    env = gym.make("JamSegment-v1", **KW, model=model)
    env.reset(seed=11, options={"payload_fraction": 0.0})
    rng = np.random.default_rng(2)
    for _ in range(2):
        env.step(rng.random(2).astype(np.float32))
    load = env.unwrapped._lateral_load
    assert 0.05 <= load <= 0.15
    clones = _copies(env)
    ref = _continue(env, clones, rng.random((KW["episode_length"] - 2, 2)).astype(np.float32))
    assert all(r[4]["lateral_load"] == load for r in ref[:-2])


@pytest.mark.parametrize("model", ["dem", "reduced"])
def test_pickle_of_the_native_vector_env_continues_bit_for_bit(model):
    vec = JamSegmentVectorEnv(2, **KW, model=model)
    vec.reset(seed=[4, 5], options=OPTIONS)
    rng = np.random.default_rng(9)
    for _ in range(3):
        vec.step(rng.random((2, 2)).astype(np.float32))
    clones = [pickle.loads(pickle.dumps(vec)), copy.deepcopy(vec)]
    actions = rng.random((KW["episode_length"] + 2, 2, 2)).astype(np.float32)  # autoresets
    ref = [vec.step(a) for a in actions]
    for c in clones:
        for r, a in zip(ref, actions, strict=True):
            out = c.step(a)
            for x, y in zip(r[:4], out[:4], strict=True):
                assert np.array_equal(x, y)
            assert set(r[4]) == set(out[4])
            for k in r[4]:
                assert np.array_equal(r[4][k], out[4][k]), k


@pytest.mark.parametrize("model", ["dem", "reduced"])
def test_unpickling_never_writes_the_process_caches(model):
    """A pickle may come from another machine: the restored env keeps its start state and
    targets to itself, even through a reset."""
    env = JamSegmentEnv(**KW, model=model)
    env.reset(seed=0)
    blob = pickle.dumps(env)
    saved = dict(jam_segment._START_CACHE), dict(jam_segment._TARGET_CACHE)
    jam_segment._START_CACHE.clear()
    jam_segment._TARGET_CACHE.clear()
    try:
        clone = pickle.loads(blob)
        clone.reset(seed=1)
        clone.step(np.zeros(2, np.float32))
        assert not jam_segment._START_CACHE and not jam_segment._TARGET_CACHE
        assert_same([clone.reset(seed=2)], [env.reset(seed=2)])
    finally:
        jam_segment._START_CACHE.update(saved[0])
        jam_segment._TARGET_CACHE.update(saved[1])


def test_pickle_of_an_older_format_is_refused_clearly():
    env = JamSegmentEnv.__new__(JamSegmentEnv)
    with pytest.raises(ValueError, match="pickle version None"):
        env.__setstate__({"kwargs": {}, "caches": {}, "dynamic": None, "rng": None})


# ------------------------------------------------------------------ episode length
@pytest.mark.parametrize("env_id", ["JamSegment-v0", "JamSegment-v1", "JamSegment3D-v0"])
def test_registered_ids_have_no_time_limit_of_their_own(env_id):
    assert gym.spec(env_id).max_episode_steps is None


def test_episode_length_governs_gymnasium_make_and_make_vec():
    """An episode_length above the former registered limit (100) is not cut short: the
    time observation reaches 1 at the last step, and truncation comes exactly there."""
    kw = dict(KW, episode_length=103, control_period=0.005)
    env = gym.make("JamSegment-v0", **kw)
    t = env.unwrapped.observation_structure["time"]
    env.reset(seed=0)
    a = np.zeros(2, np.float32)
    for k in range(1, 104):
        obs, _, term, trunc, _ = env.step(a)
        assert not term and trunc == (k == 103), k
    assert obs[t][0] == 1.0
    vec = gym.make_vec("JamSegment-v0", num_envs=1, **kw)
    assert vec.unwrapped.max_episode_steps is None
    vec.reset(seed=0)
    truncs = [bool(vec.step(a[None])[3][0]) for _ in range(103)]
    assert truncs == [False] * 102 + [True]
    vec.close()


def test_a_finished_episode_refuses_more_steps():
    env = JamSegmentEnv(**dict(KW, episode_length=2))
    with pytest.raises(RuntimeError, match=r"before reset\(\)"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    assert env.step(np.zeros(2, np.float32))[3]
    with pytest.raises(RuntimeError, match=r"after the episode ended .*call reset\(\)"):
        env.step(np.zeros(2, np.float32))
    env.reset()
    assert not env.step(np.zeros(2, np.float32))[3]


def test_the_vector_env_checks_the_shape_of_the_action_batch():
    vec = JamSegmentVectorEnv(3, **KW)
    vec.reset(seed=0)
    for bad in [(4, 2), (2, 2), (3,), (3, 3), (2,)]:
        with pytest.raises(ValueError, match=rf"must have shape \(3, 2\) .*got shape "
                           rf"{re_shape(bad)}"):
            vec.step(np.zeros(bad, np.float32))
    vec.step(np.zeros((3, 2), np.float32))


def re_shape(shape: tuple[int, ...]) -> str:
    return str(shape).replace("(", r"\(").replace(")", r"\)")
