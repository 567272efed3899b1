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
