"""Shared helpers of the environment tests: rollouts and exact comparison."""

from __future__ import annotations

import numpy as np


def rollout(e, seed, actions):
    """reset(seed) then step through ``actions``; returns every returned tuple."""
    obs, info = e.reset(seed=seed)
    out = [(obs, info)]
    for a in actions:
        out.append(e.step(a))
    return out


def assert_same(r1, r2):
    """Two rollouts are exactly equal (arrays bitwise, with the same dtype)."""
    assert len(r1) == len(r2)
    for a, b in zip(r1, r2, strict=True):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            if isinstance(x, np.ndarray):
                assert x.dtype == y.dtype and np.array_equal(x, y)
            else:
                assert x == y


def assert_replays_reference(env_id, meta, ref, n_steps, centreline_bound, reward_rtol):
    """The first ``n_steps`` control steps of the DEM reference record ``ref`` (of
    :func:`envs.fidelity.load_reference`, its ``meta``) replayed on the DEM env ``env_id``:
    to the float32 storage on the machine that made the record (the DEM is
    deterministic), elsewhere within ``centreline_bound`` (L) and ``reward_rtol`` (the
    physical spread a test states from its measurement)."""
    import json

    import gymnasium as gym

    from envs import fidelity, shipped

    env = gym.make(env_id).unwrapped
    env.reset(seed=ref["seed"])
    lines, rewards = [fidelity._centreline(env)], []
    for a in ref["actions"][:n_steps]:
        rewards.append(env.step(a)[1])
        lines.append(fidelity._centreline(env))
    env.close()
    lines, rewards = np.array(lines), np.array(rewards)
    expect_lines = ref["centreline"][:n_steps + 1]
    expect_rewards = ref["reward"][:n_steps]
    if json.dumps(meta["machine"], sort_keys=True) == json.dumps(shipped.machine(),
                                                                 sort_keys=True):
        np.testing.assert_allclose(lines, expect_lines, atol=1e-6)
        np.testing.assert_allclose(rewards, expect_rewards, rtol=1e-9, atol=1e-12)
    else:
        assert np.abs(lines - expect_lines).max() < centreline_bound
        np.testing.assert_allclose(rewards, expect_rewards, rtol=reward_rtol)
