"""``jamgym.detmath``: the C library's scalar functions over arrays, as numpy's to rounding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jamgym import detmath


@pytest.mark.parametrize("name", ["sin", "cos", "tanh", "exp", "expm1"])
def test_elementwise_functions_are_the_scalar_math_functions(name):
    x = np.random.default_rng(0).uniform(-20.0, 20.0, (3, 50))
    got = getattr(detmath, name)(x)
    assert got.dtype == np.float64 and got.shape == x.shape
    want = np.array([getattr(math, name)(v) for v in x.ravel()]).reshape(x.shape)
    np.testing.assert_array_equal(got, want)
    # numpy's (SIMD on some CPUs): within a few ulps
    np.testing.assert_allclose(got, getattr(np, name)(x), rtol=1e-13, atol=1e-15)
    assert getattr(detmath, name)(np.float32(0.5)).shape == ()


def test_exp_overflows_to_inf_as_numpy():
    with np.errstate(all="raise"):
        np.testing.assert_array_equal(detmath.exp([800.0, -np.inf, 0.0]), [np.inf, 0.0, 1.0])
        np.testing.assert_array_equal(detmath.expm1([800.0, -np.inf]), [np.inf, -1.0])
    assert np.isnan(detmath.exp(np.nan)) and detmath.tanh(-np.inf) == -1.0
