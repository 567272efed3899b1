"""JamSegment-v0 contract: Stable-Baselines3's env checker, random-action fuzzing (Hypothesis)
and pickled episode state.

The env exposes no ``get_state``/``set_state``; its episode state travels by pickling
(``__getstate__``/``__setstate__``). ``test_jam_segment.py`` already checks a round trip
early in an episode; here: after the payload is hung (through truncation), ``copy.deepcopy``,
an env never reset, and an env that terminated as unstable.
"""

from __future__ import annotations

import copy
import math
import pickle
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from rollouts import assert_same

from envs.jam_segment import JamSegmentEnv

pytestmark = pytest.mark.slow

# short episodes, one cached target shape (the same settings as test_jam_segment.py)
KW = dict(control_period=0.02, episode_length=12, target_actuations=(0.7,))
TERMS = ("shape_error", "payload_deflection", "actuation_cost", "vacuum_cost")
WEIGHTED = ("reward_shape", "reward_payload", "reward_actuation", "reward_vacuum",
            "reward_unstable")

# SB3's one notice for a Box action space other than [-1, 1]: the spec fixes Box(0, 1)
SB3_ACTION_NOTICE = r"We recommend you to use a symmetric and normalized Box action space"


@pytest.fixture(scope="module")
def env():
    e = JamSegmentEnv(**KW)
    yield e
    e.close()


# ------------------------------------------------------------------ Stable-Baselines3
def test_sb3_check_env_passes_with_only_the_action_space_notice(env):
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("error")  # every other warning fails the test
        warnings.filterwarnings("always", message=SB3_ACTION_NOTICE, category=UserWarning)
        check_env(env, warn=True)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and messages[0].startswith(SB3_ACTION_NOTICE[:40]), messages


# ------------------------------------------------------------------ fuzzing
_f32 = np.float32
# the range ends and the clipping edges, and the float32 values either side of them
EDGES = tuple(float(x) for x in (
    _f32(-0.5), np.nextafter(_f32(0.0), _f32(-1.0)), _f32(0.0), np.nextafter(_f32(0.0), _f32(1.0)),
    _f32(0.5), np.nextafter(_f32(1.0), _f32(0.0)), _f32(1.0), np.nextafter(_f32(1.0), _f32(2.0)),
    _f32(1.5)))
component = st.one_of(st.sampled_from(EDGES),
                      st.floats(-0.5, 1.5, allow_nan=False, allow_infinity=False, width=32))
action = arrays(np.float32, (2,), elements=component)


@settings(max_examples=30, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), actions=st.lists(action, min_size=1, max_size=5))
def test_random_actions_never_break_the_contract(env, seed, actions):
    obs, info = env.reset(seed=seed)
    assert obs.dtype == np.float32 and obs in env.observation_space
    s = env.observation_structure
    for k, a in enumerate(actions):
        obs, reward, terminated, truncated, info = env.step(a)
        assert not terminated and not info["unstable"], info.get("error")
        assert truncated == (k + 1 >= env.episode_length)
        assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
        assert np.isfinite(obs).all() and obs in env.observation_space
        assert isinstance(reward, float) and math.isfinite(reward) and reward <= 0.0
        for name in TERMS + WEIGHTED:
            assert math.isfinite(info[name]), name
        assert reward == pytest.approx(sum(info[n] for n in WEIGHTED), abs=1e-12)
        # out-of-range components are clipped into [0, 1]
        assert np.array_equal(obs[s["last_action"]], np.clip(a, 0.0, 1.0))
        assert 0.0 <= info["vacuum"] <= 1.0


# ------------------------------------------------------------------ pickled episode state
def test_pickle_after_the_payload_continues_to_truncation(env):
    env.reset(seed=7, options={"payload_fraction": 0.25})  # hung at the start of step 3
    rng = np.random.default_rng(3)
    for _ in range(5):
        env.step(rng.random(2).astype(np.float32))
    assert env._hung
    clone = pickle.loads(pickle.dumps(env))
    actions = rng.random((env.episode_length - 5, 2)).astype(np.float32)
    a = [env.step(x) for x in actions]
    b = [clone.step(x) for x in actions]
    assert_same(a, b)
    assert a[-1][3] and b[-1][3]  # both truncated at the same step
    assert_same([env.reset()], [clone.reset()])  # and the generator travelled


def test_deepcopy_continues_the_episode(env):
    env.reset(seed=4)
    env.step(np.array([1.0, 0.8], np.float32))
    clone = copy.deepcopy(env)
    assert clone.segment is not env.segment
    actions = np.random.default_rng(8).random((2, 2)).astype(np.float32)
    assert_same([env.step(x) for x in actions], [clone.step(x) for x in actions])


def test_pickle_of_a_fresh_and_of_a_terminated_env_needs_a_reset(env):
    fresh = pickle.loads(pickle.dumps(JamSegmentEnv(**KW)))
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(np.zeros(2, np.float32))

    env.reset(seed=0)
    saved = env.max_actuation
    env.max_actuation = 1e5  # diverges within the step (see test_jam_segment.py)
    try:
        _, _, terminated, _, info = env.step(np.array([0.0, 1.0], np.float32))
    finally:
        env.max_actuation = saved
    assert terminated and info["unstable"]
    clone = pickle.loads(pickle.dumps(env))
    with pytest.raises(RuntimeError, match="reset"):
        clone.step(np.zeros(2, np.float32))
    assert_same([env.reset(seed=5)], [clone.reset(seed=5)])
    assert_same([fresh.reset(seed=5)], [env.reset(seed=5)])
