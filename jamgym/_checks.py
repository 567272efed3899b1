"""Input validation helpers: every error names the field, the value and the valid range."""

from __future__ import annotations

import math

import numpy as np


def check_real(name: str, value: float, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False, hi_open: bool = False) -> float:
    """Return ``value`` as float if it is a finite real number (not a string, not a bool)
    inside the range, else raise TypeError / ValueError."""
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    left = "(" if lo_open or lo is None else "["
    right = ")" if hi_open or hi is None else "]"
    rng = f"{left}{lo_s}, {hi_s}{right}"
    if isinstance(value, (str, bytes, bool, np.bool_)) or \
            (isinstance(value, np.ndarray) and value.dtype.kind not in "iuf"):
        raise TypeError(f"{name} must be a real number, got {value!r} (valid range {rng})")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {value!r} (valid range {rng})") \
            from None
    ok = math.isfinite(x)
    if ok and lo is not None:
        ok = x > lo if lo_open else x >= lo
    if ok and hi is not None:
        ok = x < hi if hi_open else x <= hi
    if not ok:
        shown = value if isinstance(value, (int, float)) else x  # not "np.float64(...)"
        raise ValueError(f"{name}={shown!r} is outside the valid range {rng}")
    return x


def check_int(name: str, value: int, lo: int | None = None, hi: int | None = None) -> int:
    """Return ``value`` as int if it is an integer inside [lo, hi], else raise."""
    lo_s = "-inf" if lo is None else str(lo)
    hi_s = "inf" if hi is None else str(hi)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r} (valid range [{lo_s}, "
                        f"{hi_s}])")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{name}={v!r} is outside the valid range [{lo_s}, {hi_s}]")
    return v


def check_bool(name: str, value: bool) -> bool:
    """Return ``value`` as bool if it is one (Python or NumPy), else raise TypeError."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def as_indices(name: str, value) -> np.ndarray:
    """Return ``value`` (an integer or an array of them) as an int64 array, else raise
    TypeError: a float or bool index would silently pick another particle."""
    a = np.asarray(value)
    if a.size and (a.dtype.kind not in "iu" or isinstance(value, (bool, np.bool_))):
        raise TypeError(f"{name} must be integer particle indices, got {value!r}")
    return a.astype(np.int64)


def check_choice(name: str, value: str, choices: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``choices``, else raise ValueError listing them."""
    if value not in choices:
        raise ValueError(f"{name}={value!r} is not one of {', '.join(map(repr, choices))}")
    return value


def as_points(name: str, value, dim: int, n: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite float64 array of shape (n, dim), else raise."""
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] == dim and n in (None, 1):
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != dim:
        raise ValueError(f"{name} must have shape (n, {dim}) for dim={dim}, got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name} must have {n} rows, got {a.shape[0]}")
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name} has a non-finite entry at row {k}: {a[k].tolist()}")
    return np.ascontiguousarray(a)


def as_vector(name: str, value, dim: int) -> np.ndarray:
    """Return ``value`` as a finite float64 vector of length ``dim``, else raise."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (dim,):
        raise ValueError(f"{name} must have {dim} components for dim={dim}, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}={a.tolist()} has a non-finite component")
    return a


def check_tendon_angles(name: str, value, dim: int) -> tuple[float, ...]:
    """Tendon anchor angles, rad: ``value`` (None: the default of ``dim``, one tendon in 2D,
    four 90 degrees apart in 3D) as a tuple of floats; ``ValueError`` naming ``name``
    unless there is one finite angle per tendon (exactly one in 2D)."""
    if value is None:
        return (0.0,) if dim == 2 else tuple(0.5 * math.pi * k for k in range(4))
    ang = np.asarray(value, dtype=float).reshape(-1)
    if len(ang) < 1 or not np.isfinite(ang).all() or (dim == 2 and len(ang) != 1):
        raise ValueError(f"{name}={value!r} must be one finite angle (rad) per tendon "
                         "(dim=2: exactly one)")
    return tuple(float(a) for a in ang)


def check_same_config(theirs, mine) -> None:
    """Raise ``ValueError`` naming every field in which the dataclass config ``theirs`` (a
    state's ``"config"``) differs from ``mine``, or that it is another type."""
    if theirs == mine:
        return
    from dataclasses import fields

    if isinstance(theirs, type(mine)):
        diff = [f"{f.name}={getattr(theirs, f.name)!r} (this segment: "
                f"{getattr(mine, f.name)!r})" for f in fields(mine)
                if getattr(theirs, f.name) != getattr(mine, f.name)]
    else:
        diff = [f"a {type(theirs).__name__}, not a {type(mine).__name__}"]
    raise ValueError("state['config'] is another segment's configuration: " + ", ".join(diff))

