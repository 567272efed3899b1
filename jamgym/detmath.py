"""Array arithmetic that gives the same bits on every x86-64 machine.

Some of numpy's float64 routines pick their machine code when they run, by the CPU:
``sin``, ``cos``, ``exp``, ``log`` and their kin use Intel's SVML on AVX-512 machines and
other code elsewhere, and ``@``/``dot``/``linalg.norm`` of a vector call OpenBLAS, whose
kernels (and so their rounding: fused multiply-adds, summation order) differ per CPU
family (its AVX-512 machines also have their own small-matrix kernels). Those last bits
are harmless in a measurement, but a chaotic simulation (bead packings, jammed sleeves)
amplifies them into another episode. Every such call on the path from a seed to an
episode (building the segment, its loads, the env's observations and rewards, the
controllers' actions, a trained policy's forward pass: :mod:`agents.actor`) goes through
these functions instead: elementwise IEEE arithmetic in a fixed order, and the C library's
scalar ``math`` functions (glibc picks the same variant on every CPU with AVX2 and FMA).
"""

from __future__ import annotations

import math

import numpy as np

_sin = np.frompyfunc(math.sin, 1, 1)
_cos = np.frompyfunc(math.cos, 1, 1)


def _no_overflow(f):
    """``f`` with ``inf`` where the C library reports an overflow (``math`` raises
    ``OverflowError``; ``numpy`` returns ``inf``)."""
    def g(v: float) -> float:
        try:
            return f(v)
        except OverflowError:
            return math.inf
    return g


_tanh = np.frompyfunc(math.tanh, 1, 1)
_exp = np.frompyfunc(_no_overflow(math.exp), 1, 1)
_expm1 = np.frompyfunc(_no_overflow(math.expm1), 1, 1)


def sin(x) -> np.ndarray:
    """``np.sin`` (rad), through the C library's scalar ``sin``; float64 array."""
    return np.asarray(_sin(np.asarray(x, dtype=np.float64)), dtype=np.float64)


def cos(x) -> np.ndarray:
    """``np.cos`` (rad), through the C library's scalar ``cos``; float64 array."""
    return np.asarray(_cos(np.asarray(x, dtype=np.float64)), dtype=np.float64)


def tanh(x) -> np.ndarray:
    """``np.tanh``, through the C library's scalar ``tanh``; float64 array."""
    return np.asarray(_tanh(np.asarray(x, dtype=np.float64)), dtype=np.float64)


def exp(x) -> np.ndarray:
    """``np.exp``, through the C library's scalar ``exp``; float64 array."""
    with np.errstate(over="ignore"):  # the C library flags the overflow it returns as inf
        return np.asarray(_exp(np.asarray(x, dtype=np.float64)), dtype=np.float64)


def expm1(x) -> np.ndarray:
    """``np.expm1``, through the C library's scalar ``expm1``; float64 array."""
    with np.errstate(over="ignore"):  # the C library flags the overflow it returns as inf
        return np.asarray(_expm1(np.asarray(x, dtype=np.float64)), dtype=np.float64)


def matmul(a, b) -> np.ndarray:
    """``a @ b`` for a small second operand ``b`` of shape ``(k,)`` or ``(k, m)``: the sum
    over ``k`` in ascending order, one rounding per product and per addition."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape[-1] != b.shape[0] or b.ndim > 2:
        raise ValueError(f"matmul: shapes {a.shape} and {b.shape} do not chain")
    if b.ndim == 1:
        out = a[..., 0] * b[0]
        for i in range(1, b.shape[0]):
            out = out + a[..., i] * b[i]
        return out
    out = a[..., 0, None] * b[0]
    for i in range(1, b.shape[0]):
        out = out + a[..., i, None] * b[i]
    return out


def dot(u, v) -> float:
    """``u @ v`` of two vectors, summed in order (float)."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    if u.shape != v.shape or u.ndim != 1:
        raise ValueError(f"dot: vectors of shapes {u.shape} and {v.shape}")
    s = 0.0
    for a, b in zip(u.tolist(), v.tolist(), strict=True):
        s += a * b
    return s


def norm(u) -> float:
    """Euclidean norm of a vector (``np.linalg.norm`` without BLAS)."""
    return math.sqrt(dot(u, u))
