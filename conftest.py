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


LONG_ENV = "JAMGYM_LONG_TESTS"
#: the files that take longest (make test's --durations, 2026-12-24), longest first
LONGEST_FILES = ("test_jamming3d_planes.py", "test_jamming3d.py", "test_jamming.py",
                 "test_jam_segment.py", "test_packing.py")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The longest files first; tests marked ``long`` (extra cases of a physics check that
    ``make test`` already runs in a shorter form; together they would push the suite past
    its 15-minute budget on 2 cores) run only with ``JAMGYM_LONG_TESTS=1``
    (``make test-long``)."""
    import os

    # files with slow tests first (in their collection order, each file's tests kept
    # together): ``--dist loadfile`` then hands the long files out at the start and the
    # short ones fill the gaps, instead of one worker starting a 5-minute file last
    slow_files = {item.path for item in items if "slow" in item.keywords}
    order = {id(item): i for i, item in enumerate(items)}

    def rank(item: pytest.Item) -> tuple[int, int]:
        name = item.path.name
        first = LONGEST_FILES.index(name) if name in LONGEST_FILES else len(LONGEST_FILES)
        return (first, item.path not in slow_files, order[id(item)])

    items.sort(key=rank)
    if os.environ.get(LONG_ENV, "") not in ("", "0"):
        return
    skip = pytest.mark.skip(reason=f"long: run with {LONG_ENV}=1 (make test-long)")
    for item in items:
        if "long" in item.keywords:
            item.add_marker(skip)
