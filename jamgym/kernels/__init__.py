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

And it pins the machine code Numba generates to one instruction set, so that a seed names
the same trajectory on every x86-64 machine (see :func:`pin_cpu_target`).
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


#: the instruction set jamgym compiles its kernels for on x86-64 (``JAMGYM_NUMBA_CPU`` or
#: ``NUMBA_CPU_NAME`` override it): every x86-64 CPU since 2013-2015 (Intel Haswell, AMD
#: Excavator/Zen) runs it, AVX-512 machines included.
PINNED_CPU = "x86-64-v3"
#: the host CPU features that :data:`PINNED_CPU` needs (LLVM's names)
_V3_FEATURES = ("avx", "avx2", "bmi", "bmi2", "f16c", "fma", "lzcnt", "movbe", "xsave",
                "sse4.1", "sse4.2", "ssse3", "popcnt", "cx16")

#: how the target was chosen on import: ``"pinned"``, ``"host"`` (asked for, or the CPU
#: lacks :data:`PINNED_CPU`), ``"user"`` (``NUMBA_CPU_NAME`` set) or ``"late"`` (Numba had
#: compiled before jamgym was imported, so its target could no longer change)
cpu_target_mode = "host"


def pin_cpu_target() -> str:
    """Compile every Numba function of this process for :data:`PINNED_CPU`; returns how the
    target was chosen (see :data:`cpu_target_mode`).

    The contact force loops are compiled with ``fastmath={"contract"}`` (fused
    multiply-adds). Which products LLVM fuses depends on the instruction set it targets,
    and Numba targets the host CPU by default, so an AMD AVX2 machine and an Intel AVX-512
    one computed different last bits and, the dynamics being chaotic, different episodes
    for the same seed (a settled start's tip differs by 1e-4 L, a return by 15 %). With
    one target for all machines the machine code, and so every bit, is the same wherever
    it runs (with the same Numba and LLVM: the project pins their versions). Set
    ``JAMGYM_NUMBA_CPU=host`` to compile for the host instead (for speed measurements), or
    ``NUMBA_CPU_NAME`` (Numba's own variable) to choose any target.
    """
    global cpu_target_mode
    import platform

    from numba.core import config
    from numba.core.registry import cpu_target

    want = os.environ.get("JAMGYM_NUMBA_CPU", PINNED_CPU)
    if os.environ.get("NUMBA_CPU_NAME"):
        cpu_target_mode = "user"
    elif want == "host" or platform.machine().lower() not in ("x86_64", "amd64"):
        cpu_target_mode = "host"
    elif "_toplevel_target_context" in cpu_target.__dict__ and \
            config.CPU_NAME != want:
        cpu_target_mode = "late"
        import warnings

        warnings.warn("Numba compiled code before jamgym was imported, so jamgym cannot pin "
                      f"its kernels to {want!r}: results may differ in the last bits "
                      "between machines. Import jamgym first, or set "
                      f"NUMBA_CPU_NAME={want} NUMBA_CPU_FEATURES=''.", stacklevel=3)
    else:
        from llvmlite import binding as ll

        host = ll.get_host_cpu_features()
        missing = [f for f in _V3_FEATURES if not host.get(f, False)] \
            if want == PINNED_CPU else []
        if missing:
            cpu_target_mode = "host"
            import warnings

            warnings.warn(f"this CPU lacks {', '.join(missing)} of {want}: jamgym compiles "
                          "for the host CPU, so results may differ in the last bits from "
                          "those of other machines", stacklevel=3)
        else:
            config.CPU_NAME = want
            config.CPU_FEATURES = ""  # the target's own features, not the host's
            cpu_target_mode = "pinned"
    return cpu_target_mode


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
pin_cpu_target()
_invalidate_stale_cache()
