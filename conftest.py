"""Shared test configuration (at the repository root: a conftest.py in tests/ would put
tests/ on sys.path, where tests/jamgym would shadow the package)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest


def _plain(value: Any) -> Any:
    """Numpy scalars and arrays (also inside dicts, lists, tuples) as plain Python values:
    pytest-xdist's workers can send only those back with ``record_property``."""
    if isinstance(value, dict):
        return {_plain(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


@pytest.fixture
def record_property(request: pytest.FixtureRequest):
    """pytest's ``record_property``, with the values made plain (see :func:`_plain`)."""

    def add(name: str, value: Any) -> None:
        request.node.user_properties.append((name, _plain(value)))

    return add
