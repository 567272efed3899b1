"""``model="reduced"`` on ``JamSegment3D-v0``: the 3D reduced-order segment is the DEM env's
task.

Same spaces, targets and random draws per seed as the DEM env (one DEM env for the module,
from its shipped start state); the calibrated parameters are the ones that run; episodes
run to truncation with finite rewards; pickling, deep copies and the native vector env
continue bit for bit; rendering works. Agreement with the DEM's episodes:
``tests/envs/test_fidelity3d.py``.
"""

from __future__ import annotations

import copy
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from rollouts import assert_same

import jamgym  # noqa: F401  (registers the ids)
from envs import fidelity
from envs.jam_segment3d import JamSegment3DEnv
from envs.vector import JamSegment3DVectorEnv
from jamgym import ReducedSegment3D, SegmentConfig
from jamgym.calibrate import calibrated_config

KW = dict(episode_length=8, model="reduced")
OPTIONS = {"target_index": 1, "payload_mass": 0.03, "payload_fraction": 0.25,
           "lateral_load": 0.1, "lateral_angle": 2.0}
DRAWN = ("target_index", "payload_mass", "payload_step", "lateral_load", "lateral_angle")


@pytest.fixture(scope="module")
def red3d():
    e = gym.make("JamSegment3D-v0", model="reduced").unwrapped
    yield e
    e.close()


def test_spaces_targets_and_draws_are_the_dem_envs(red3d):
    dem = gym.make("JamSegment3D-v0").unwrapped
    assert isinstance(red3d.segment, ReducedSegment3D)
    assert red3d.observation_space == dem.observation_space
    assert red3d.action_space == dem.action_space
    assert red3d.observation_structure == dem.observation_structure
    assert red3d._period == pytest.approx(dem._period, rel=1e-4)  # DEM: whole DEM steps
    np.testing.assert_array_equal(red3d._frame, dem._frame)
    np.testing.assert_allclose(red3d.segment.tendon_anchors, dem.segment.tendon_anchors,
                               rtol=0, atol=1e-15)
    for j in range(len(dem.target_actuations)):  # the DEM's shipped targets
        assert np.array_equal(red3d._target_shape(j), dem._target_shape(j))
    for seed in range(8):
        oi = [e.reset(seed=seed) for e in (dem, red3d)]
        assert {k: oi[0][1][k] for k in DRAWN} == {k: oi[1][1][k] for k in DRAWN}
        t = dem.observation_structure["target"]
        assert np.array_equal(oi[0][0][t], oi[1][0][t])
    dem.close()


def test_the_calibrated_parameters_run(red3d):
    rc = red3d.reduced_config
    assert red3d.reduced_calibrated
    assert rc == calibrated_config(3, segment_config=SegmentConfig(dim=3)).with_(
        **fidelity.env_params(dim=3))
    assert rc.dim == 3 and rc.mass_scaling == 25.0 and rc.dt == 5e-3
    assert red3d._n_sub == 20
    start = red3d._start_state
    assert not start["v"].any() and start["vacuum"] == 0.0
    x = start["x"]  # settled, hanging below its base
    assert x[-1, 2] < -0.9 * rc.length and np.hypot(*x[-1, :2]) < 1e-3 * rc.length


def test_check_env_and_an_episode_to_truncation():
    env = JamSegment3DEnv(**KW)
    check_env(env, skip_render_check=True)
    env.reset(seed=4, options=OPTIONS)
    rng = np.random.default_rng(0)
    rewards = []
    for _ in range(KW["episode_length"]):
        obs, r, term, trunc, info = env.step(rng.random(5).astype(np.float32))
        assert np.isfinite(obs).all() and math.isfinite(r) and not info["unstable"]
        rewards.append(r)
    assert trunc and not term and env._hung and env._side_force.any()


def test_pickle_and_deepcopy_continue_bit_for_bit():
    env = JamSegment3DEnv(**KW)
    rng = np.random.default_rng(5)
    env.reset(seed=3, options=OPTIONS)
    for _ in range(3):
        env.step(rng.random(5).astype(np.float32))
    assert env._hung and env._side_force.any()
    clones = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    actions = rng.random((5, 5)).astype(np.float32)
    ref = [env.step(a) for a in actions] + [env.reset()]
    for c in clones:
        assert_same(ref, [c.step(a) for a in actions] + [c.reset()])


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_equals_single_envs_bit_for_bit(mode):
    n = 3
    vec = gym.make_vec("JamSegment3D-v0", num_envs=n, autoreset_mode=mode, **KW)
    assert isinstance(vec, JamSegment3DVectorEnv) and vec.model == "reduced"
    singles = [gym.make("JamSegment3D-v0", **KW).unwrapped for _ in range(n)]
    sync = gym.vector.SyncVectorEnv([(lambda e=e: e) for e in singles], autoreset_mode=mode)
    actions = np.random.default_rng(2).random((KW["episode_length"] + 3, n, 5)).astype(
        np.float32)
    o1, _ = vec.reset(seed=7)
    o2, _ = sync.reset(seed=7)
    assert np.array_equal(o1, o2)
    for k, a in enumerate(actions):
        r1, r2 = vec.step(a), sync.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            assert np.array_equal(x, y), k
    vec.close()
    sync.close()


def test_render_draws_the_reduced_segment():
    env = JamSegment3DEnv(**KW, render_mode="rgb_array")
    env.reset(seed=1)
    env.step(np.full(5, 0.5, np.float32))
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.std() > 0
    env.close()
