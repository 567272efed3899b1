"""Numba kernels: small ``@njit(cache=True)`` functions over flat float64 arrays.

Numba's on-disk cache checks only the source file of each cached function, not the files
of the kernels it calls (inlined or not), so a change in ``contact.py`` could leave a stale
compiled ``run_loop`` from ``integrate.py``. On import we hash all kernel sources and drop
the cached machine code of this folder when the hash changed.

It also puts OpenMP first among Numba's threading layers (unless ``NUMBA_THREADING_LAYER``
or ``NUMBA_THREADING_LAYER_PRIORITY`` is set): Numba's default order tries TBB first, and
with TBB the ``prange`` force loops launched every step ran 10x slower on two threads than
on one (N = 10,000) and 1000x slower for a few hundred particles, where OpenMP gives
1.7x (benchmarks/README.md).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


def _prefer_openmp() -> None:
    if "NUMBA_THREADING_LAYER" in os.environ or "NUMBA_THREADING_LAYER_PRIORITY" in os.environ:
        return
    import numba

    numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]


def _invalidate_stale_cache() -> None:
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for src in sorted(here.glob("*.py")):
        digest.update(src.name.encode())
        digest.update(src.read_bytes())
    stamp = digest.hexdigest()
    cache = here / "__pycache__"
    marker = cache / "kernels.sha256"
    try:
        if marker.exists() and marker.read_text() == stamp:
            return
        cache.mkdir(exist_ok=True)
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        marker.write_text(stamp)
    except OSError:  # read-only install: Numba then caches elsewhere or not at all
        pass


_prefer_openmp()
_invalidate_stale_cache()
