"""Cheap stand-in measurements for the sweep tests (imported by name in the workers)."""

from __future__ import annotations

import os
from pathlib import Path


def fake(config, vacuum, seed, log=None, crash_at=None, raise_at=None, interrupt_at=None,
         interrupt_flag=None):
    """``value = 10 friction + vacuum + seed / 100``; appends a line to ``log`` per call.

    ``crash_at``, ``raise_at``, ``interrupt_at``: a friction value at which the worker
    process dies, the measurement raises, or a KeyboardInterrupt is raised (the last only
    while the file ``interrupt_flag`` exists, like a user pressing Ctrl-C once)."""
    if log is not None:
        with Path(log).open("a") as fh:
            fh.write(f"{config.friction} {vacuum} {seed}\n")
    if crash_at is not None and config.friction == crash_at:
        os._exit(3)
    if raise_at is not None and config.friction == raise_at:
        raise RuntimeError(f"measurement failed at friction={config.friction}")
    if interrupt_at is not None and config.friction == interrupt_at and (
            interrupt_flag is None or Path(interrupt_flag).exists()):
        raise KeyboardInterrupt
    return {"value": 10.0 * config.friction + vacuum + seed / 100.0, "converged": True}


def odd(config, vacuum, seed, nan_at=None, text_at=None):
    """``value = friction``, NaN at friction ``nan_at`` and the text ``"n/a"`` at
    ``text_at`` (a measurement whose column mixes numbers, NaN and text)."""
    value = config.friction
    if nan_at is not None and config.friction == nan_at:
        value = float("nan")
    if text_at is not None and config.friction == text_at:
        value = "n/a"
    return {"value": value, "converged": True}
