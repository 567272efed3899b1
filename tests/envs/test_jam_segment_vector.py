"""The native vector env (``gymnasium.make_vec("JamSegment-v0")``) against N single envs.

The batched physics (:func:`jamgym.world.step_worlds`, one compiled call for all segments)
must return exactly what Gymnasium's ``SyncVectorEnv`` over N single environments returns,
step for step, through autoresets and through an unstable (diverging) sub-environment.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import jamgym  # noqa: F401  (registers the ids)
from envs.vector import JamSegmentVectorEnv, make_vector_env
from jamgym import Segment, SegmentConfig
from jamgym.world import step_worlds

pytestmark = pytest.mark.slow

# short control steps and episodes: several autoresets within a few dozen steps
KW = dict(control_period=0.005, episode_length=4, target_actuations=(0.7,))


def _same(a, b, where=""):
    """Exactly equal nested results (arrays bitwise, dicts key by key)."""
    if isinstance(a, dict):
        assert set(a) == set(b), (where, sorted(set(a) ^ set(b)))
        for k in a:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        if a.dtype == object:
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                _same(x, y, f"{where}[{i}]")
        else:
            assert np.array_equal(a, b), where
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


def _actions(n_envs, n_steps, seed=1):
    rng = np.random.default_rng(seed)
    return rng.random((n_steps, n_envs, 2)).astype(np.float32)


def _compare(native, other, n_steps, seed=3, break_env=None):
    """Roll both vector envs with the same actions; every returned value must be equal."""
    _same(native.reset(seed=seed), other.reset(seed=seed), "reset")
    dones = 0
    for t, a in enumerate(_actions(native.num_envs, n_steps)):
        if break_env is not None:  # a 1 mm/s speed limit: this sub-env diverges at t = 0
            value = 1e-3 if t == 0 else 50.0
            native.envs[break_env].segment.world.max_speed = value
            other.envs[break_env].unwrapped.segment.world.max_speed = value
        r1, r2 = native.step(a), other.step(a)
        _same(r1, r2, f"step {t}")
        dones += int(np.logical_or(r1[2], r1[3]).sum())
    return dones


def test_make_vec_uses_the_native_vector_env():
    v = gym.make_vec("JamSegment-v0", num_envs=2, **KW)
    try:
        assert isinstance(v.unwrapped, JamSegmentVectorEnv)
        assert v.num_envs == 2 and v.max_episode_steps is None  # episode_length governs
        assert v.single_observation_space.shape == (124,)
        assert v.observation_space.shape == (2, 124) and v.action_space.shape == (2, 2)
        assert v.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        assert v.observation_structure["target"] == slice(83, 123)
    finally:
        v.close()


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_native_equals_sync_step_for_step(mode):
    native = make_vector_env(3, autoreset_mode=mode, **KW)
    sync = gym.make_vec("JamSegment-v0", num_envs=3, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": mode}, **KW)
    try:
        # sub-env 1 diverges at its first step (terminated, unstable) and is autoreset
        dones = _compare(native, sync, 11, break_env=1)
        assert dones >= 7  # 3 truncations x 2 envs + the unstable one
    finally:
        native.close()
        sync.close()


def test_native_equals_sync_with_the_stiffness_jamming_model():
    """The proposal's segment stiffens its contacts with the vacuum (no pressure): the
    vector env then runs one batched call per vacuum sub-interval."""
    kw = dict(KW, config=SegmentConfig.proposal(), control_period=0.02)
    native = make_vector_env(2, **kw)
    sync = gym.make_vec("JamSegment-v0", num_envs=2, vectorization_mode="sync", **kw)
    try:
        assert not native.unwrapped._pressure_model
        _compare(native, sync, 6)
    finally:
        native.close()
        sync.close()


def test_native_equals_single_envs_and_async():
    native = make_vector_env(2, **KW)
    singles = [gym.make("JamSegment-v0", **KW) for _ in range(2)]
    asyn = gym.make_vec("JamSegment-v0", num_envs=2, vectorization_mode="async", **KW)
    try:
        obs, _ = native.reset(seed=7)
        obs_a, _ = asyn.reset(seed=7)
        assert np.array_equal(obs, obs_a)
        for i, e in enumerate(singles):
            assert np.array_equal(obs[i], e.reset(seed=7 + i)[0])
        for a in _actions(2, KW["episode_length"]):
            o, r, term, trunc, info = native.step(a)
            o_a, r_a, term_a, trunc_a, _ = asyn.step(a)
            assert np.array_equal(o, o_a) and np.array_equal(r, r_a)
            assert np.array_equal(trunc, trunc_a) and np.array_equal(term, term_a)
            for i, e in enumerate(singles):
                o1, r1, t1, tr1, info1 = e.step(a[i])
                assert np.array_equal(o[i], o1) and r[i] == r1
                assert term[i] == t1 and trunc[i] == tr1
                assert info["shape_error"][i] == info1["shape_error"]
        assert trunc.all()  # the episode length ends both at the same step
    finally:
        native.close()
        asyn.close()
        for e in singles:
            e.close()


def test_time_limit_truncates_like_gymnasium_time_limit():
    v = make_vector_env(2, max_episode_steps=2, **KW)
    try:
        v.reset(seed=0)
        _, _, term, trunc, _ = v.step(np.full((2, 2), 0.5, np.float32))
        assert not trunc.any()
        _, _, term, trunc, _ = v.step(np.full((2, 2), 0.5, np.float32))
        assert trunc.all() and not term.any()
    finally:
        v.close()


def test_reset_mask_and_disabled_autoreset():
    v = make_vector_env(2, autoreset_mode="Disabled", **KW)
    try:
        v.reset(seed=0)
        a = np.full((2, 2), 0.3, np.float32)
        for _ in range(KW["episode_length"]):
            _, _, _, trunc, _ = v.step(a)
        assert trunc.all()
        with pytest.raises(RuntimeError, match="reset_mask"):
            v.step(a)
        obs, info = v.reset(seed=[5, 6], options={"reset_mask": np.array([True, False])})
        assert info["_target_index"].tolist() == [True, False]
        with pytest.raises(RuntimeError, match=r"\[1\]"):
            v.step(a)
        v.reset(options={"reset_mask": np.array([False, True])})
        v.step(a)
        with pytest.raises(ValueError, match="reset_mask"):
            v.reset(options={"reset_mask": np.array([False, False])})
    finally:
        v.close()


@pytest.mark.parametrize("kwargs, match", [
    (dict(num_envs=0), r"num_envs=0 is outside the valid range \[1, inf\]"),
    (dict(num_envs=1, autoreset_mode="sometimes"), "autoreset_mode='sometimes'"),
    (dict(num_envs=1, max_episode_steps=0), "max_episode_steps=0"),
    (dict(num_envs=1, episode_length=0), "episode_length=0"),
])
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        JamSegmentVectorEnv(**{**KW, **kwargs})


def test_step_worlds_equals_world_step_with_a_pressure_schedule():
    segs = [Segment(SegmentConfig(), seed=s) for s in (0, 1)]
    refs = [Segment(SegmentConfig(), seed=s) for s in (0, 1)]
    chunks = [150, 0, 250]
    pressure = np.array([[0.0, 1e4, 8e4], [4e4, 4e4, 2e4]])
    for s in segs + refs:
        s.set_tendon_tension(0.8)
    assert step_worlds([s.world for s in segs], chunks, pressure) == [None, None]
    for k, s in enumerate(refs):
        for c, n in enumerate(chunks):
            s.world.pressure = pressure[k, c]
            s.step(n)
    for a, b in zip(segs, refs, strict=True):
        assert a.world.steps == b.world.steps == 400
        assert a.world.rebuilds == b.world.rebuilds
        assert a.world.pressure == b.world.pressure
        assert np.array_equal(a.world.positions, b.world.positions)
        assert np.array_equal(a.world.velocities, b.world.velocities)
        assert np.array_equal(a.world.angular_velocities, b.world.angular_velocities)


def test_step_worlds_reports_a_diverged_world_and_goes_on():
    segs = [Segment(SegmentConfig(sleeve=False), seed=0) for _ in range(2)]
    ref = Segment(SegmentConfig(sleeve=False), seed=0)
    segs[0].set_tendon_tension(1e7)
    ref.set_tendon_tension(0.5)
    segs[1].set_tendon_tension(0.5)
    errs = step_worlds([s.world for s in segs], [300, 300])
    assert isinstance(errs[0], jamgym.SimulationError) and errs[1] is None
    assert "diverged" in str(errs[0]) and segs[0].world.steps == errs[0].step < 600
    ref.step(600)
    assert np.array_equal(segs[1].world.positions, ref.world.positions)
    with pytest.raises(ValueError, match="chunks"):
        step_worlds([segs[1].world], [-1])
    with pytest.raises(ValueError, match="pressure"):
        step_worlds([segs[1].world], [1], np.zeros((2, 1)))
    with pytest.raises(ValueError, match="distinct"):
        step_worlds([segs[1].world, segs[1].world], [1])


def test_native_equals_sync_with_a_lateral_load():
    """JamSegment-v1's lateral tip load (a tip force set when the payload is hung) reaches
    the batched physics exactly as it reaches a single env's."""
    kw = dict(KW, lateral_load_range=(0.05, 0.15), payload_time_range=(0.0, 0.5))
    native = make_vector_env(2, **kw)
    sync = gym.make_vec("JamSegment-v0", num_envs=2, vectorization_mode="sync", **kw)
    try:
        _compare(native, sync, 3)  # every payload is hung by step 3 of 4
        assert all(e.segment._tip_force.any() for e in native.envs)
        _compare(native, sync, 7)  # and on through autoresets
    finally:
        native.close()
        sync.close()
