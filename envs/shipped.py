"""Start states and target shapes of the registered envs, shipped as data.

An episode starts from the segment's settled state and chases a target shape, both made by
a damped relaxation of the bead packing. Such a relaxation is chaotic: a difference in the
last bit of one force (another CPU, another compiler) ends in another settled state, and a
settled tip that differs by 1e-3 L is another task. So the states of every registered env
(``JamSegment-v0``, ``JamSegment-v1``, ``JamSegment3D-v0``, default arguments) ship with the
package in ``envs/data/``, and every machine starts the same episode from the same state.

A state is found by a digest of its cache key (the :class:`jamgym.SegmentConfig`, the
packing seed, the settling time and conditioning cycles; a target adds its load), so an env
built with other arguments, or after a change of the config's defaults, simulates its own
(as before). Regenerate them, and check that this machine reproduces them, with::

    python -m envs.shipped            # rewrite envs/data/ (about 3 min, 2D and 3D)
    python -m envs.shipped --check    # recompute and compare, exit status 1 if they differ

Set ``JAMGYM_SHIPPED_STATES=0`` to ignore the shipped states (each env then simulates).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import hashlib
import json
import os
import platform
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: where the states live (package data)
DATA_DIR = Path(__file__).resolve().with_name("data")
INDEX = "index.json"
#: the env ids whose default states ship
SHIPPED_IDS = ("JamSegment-v0", "JamSegment-v1", "JamSegment3D-v0")
#: the command that regenerates them
COMMAND = "python -m envs.shipped"

_disabled = 0


def enabled() -> bool:
    """Whether envs use the shipped states (not inside :func:`disabled`, and
    ``JAMGYM_SHIPPED_STATES`` is not ``0``)."""
    return _disabled == 0 and os.environ.get("JAMGYM_SHIPPED_STATES", "1") != "0"


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Within this block envs simulate their start states and targets themselves."""
    global _disabled
    _disabled += 1
    try:
        yield
    finally:
        _disabled -= 1


def digest(key: Any) -> str:
    """The file name stem of a cache key: the SHA-256 of its ``repr`` (frozen dataclasses,
    tuples and floats, whose ``repr`` is the same on every machine)."""
    return hashlib.sha256(repr(key).encode()).hexdigest()[:20]


def machine() -> dict[str, str]:
    """What made a state: the CPU, the Numba target and the versions that set the bits."""
    import llvmlite
    import numba

    from jamgym import kernels

    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    target = (kernels.PINNED_CPU if kernels.cpu_target_mode == "pinned"
              else f"{kernels.cpu_target_mode}:{numba.config.CPU_NAME or 'host'}")
    return {"arch": platform.machine(), "cpu": cpu, "numba_target": target,
            "numba": numba.__version__, "llvmlite": llvmlite.__version__,
            "numpy": np.__version__, "python": platform.python_version()}


def software(m: dict[str, str]) -> dict[str, str]:
    """The part of :func:`machine` that, with the Numba target pinned, fixes the bits."""
    return {k: v for k, v in m.items() if k != "cpu"}


def _index(data_dir: Path) -> dict:
    try:
        return json.loads((data_dir / INDEX).read_text())
    except (OSError, ValueError):
        return {"entries": {}}


def _flat(state: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in state.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, name + "/"))
        else:
            out[name] = v
    return out


def _is_data(v: Any) -> bool:
    return isinstance(v, (np.ndarray, float, int, bool, np.generic))


def _canonical(flat: dict[str, Any]) -> dict[str, Any]:
    """``flat`` with the unused tail of the neighbour list (capacity past the last listed
    pair: whatever the memory held) zeroed, so that equal states compare and save equal."""
    if "world/_nbr" in flat and "world/_start" in flat:
        nbr = np.array(flat["world/_nbr"])
        nbr[int(flat["world/_start"][-1]):] = 0
        flat = {**flat, "world/_nbr": nbr}
    return flat


def _save_state(path: Path, state: dict) -> None:
    arrays = {k: np.asarray(v) for k, v in _canonical(_flat(state)).items() if _is_data(v)}
    np.savez_compressed(path, **arrays)


def _load_state(path: Path, template: dict) -> dict | None:
    """The state in ``path``, shaped like ``template`` (a fresh ``get_state()`` of the same
    segment, whose objects, the contact model, it keeps); None if they do not match."""
    try:
        with np.load(path, allow_pickle=False) as z:
            stored = {k: z[k] for k in z.files}
    except (OSError, ValueError):
        return None

    def fill(t: dict, prefix: str) -> dict | None:
        out: dict[str, Any] = {}
        for k, v in t.items():
            name = f"{prefix}{k}"
            if isinstance(v, dict):
                sub = fill(v, name + "/")
                if sub is None:
                    return None
                out[k] = sub
            elif not _is_data(v):
                out[k] = v
            elif name not in stored:
                return None
            else:
                a = stored[name]
                if isinstance(v, np.ndarray):
                    if a.dtype != v.dtype or a.ndim != v.ndim:
                        return None
                    out[k] = a.copy()
                elif a.ndim != 0:
                    return None
                else:
                    out[k] = type(v)(a.item()) if not isinstance(v, np.generic) \
                        else v.dtype.type(a.item())
        return out

    state = fill(template, "")
    if state is None or set(stored) != {k for k, v in _flat(template).items() if _is_data(v)}:
        return None
    x, x0 = state["world"]["_x"], template["world"]["_x"]
    return state if x.shape == x0.shape else None


def load_start(key: Any, template: dict, data_dir: Path | None = None) -> dict | None:
    """The shipped start state of cache key ``key`` (None if none ships, or if it does not
    fit ``template``, a fresh ``Segment.get_state()`` of the same config)."""
    if not enabled():
        return None
    d = DATA_DIR if data_dir is None else data_dir
    return _load_state(d / f"start-{digest(key)}.npz", template)


def load_target(key: Any, n_core: int, dim: int, data_dir: Path | None = None
                ) -> np.ndarray | None:
    """The shipped target shape (core positions ``(n_core, dim)``, m) of ``key``."""
    if not enabled():
        return None
    d = DATA_DIR if data_dir is None else data_dir
    try:
        x = np.load(d / f"target-{digest(key)}.npy", allow_pickle=False)
    except (OSError, ValueError):
        return None
    return x.astype(np.float64) if x.shape == (n_core, dim) else None


def _git_commit() -> str:
    """The checkout's short HEAD, with ``-dirty`` when its code (jamgym, envs, agents; not
    the shipped data) differs from it: a record written by uncommitted code says so."""
    root = Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, cwd=root, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                "jamgym", "envs", "agents", ":!jamgym/data", ":!envs/data"],
                               capture_output=True, text=True, cwd=root, timeout=10,
                               check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return sha + ("-dirty" if dirty else "")


def compute(env_id: str) -> tuple[Any, dict, dict[Any, np.ndarray]]:
    """Simulate the start state and every target of ``env_id`` (default arguments) on this
    machine, ignoring the shipped data and the process's caches: ``(start key, start
    state, {target key: shape})``."""
    import gymnasium

    import jamgym  # noqa: F401  (registers the ids)
    from envs import jam_segment as js

    saved = dict(js._START_CACHE), dict(js._TARGET_CACHE)
    js._START_CACHE.clear()
    js._TARGET_CACHE.clear()
    try:
        with disabled():
            env = gymnasium.make(env_id).unwrapped
            start = env._start_state
            targets = {env._target_key(j): env._target_shape(j)
                       for j in range(len(env.target_actuations))}
            key = env._segment_key
            env.close()
    finally:
        js._START_CACHE.clear()
        js._TARGET_CACHE.clear()
        js._START_CACHE.update(saved[0])
        js._TARGET_CACHE.update(saved[1])
    return key, start, targets


def regenerate(ids: Sequence[str] = SHIPPED_IDS, data_dir: Path | None = None) -> dict:
    """Compute the states of ``ids`` and write them (and the index) to ``data_dir``."""
    d = DATA_DIR if data_dir is None else Path(data_dir)
    d.mkdir(parents=True, exist_ok=True)
    probe = d / ".write-test"
    probe.write_text("")
    probe.unlink()
    index = _index(d)
    made = {"date": datetime.date.today().isoformat(), "commit": _git_commit(),
            "command": COMMAND, "machine": machine()}
    for env_id in ids:
        key, start, targets = compute(env_id)
        _save_state(d / f"start-{digest(key)}.npz", start)
        index["entries"][digest(key)] = {"kind": "start", "env_id": env_id,
                                        "key": repr(key), **made}
        for tk, shape in targets.items():
            np.save(d / f"target-{digest(tk)}.npy", np.asarray(shape, dtype=np.float64))
            index["entries"][digest(tk)] = {"kind": "target", "env_id": env_id,
                                           "key": repr(tk), **made}
        print(f"{env_id}: start and {len(targets)} targets written to {d}", flush=True)
    (d / INDEX).write_text(json.dumps(index, indent=1, sort_keys=True) + "\n")
    return index


def compare(env_id: str, data_dir: Path | None = None) -> dict[str, float]:
    """Recompute ``env_id``'s states and compare with the shipped ones: the largest
    absolute differences (m) of the start positions and of each target, and whether all
    agree bit for bit (``exact``, 1.0 or 0.0); ``nan`` where nothing ships."""
    d = DATA_DIR if data_dir is None else Path(data_dir)
    key, start, targets = compute(env_id)
    out: dict[str, float] = {}
    exact = True
    shipped = _load_state(d / f"start-{digest(key)}.npz", start)
    if shipped is None:
        out["start"] = float("nan")
        exact = False
    else:
        a, b = _canonical(_flat(start)), _canonical(_flat(shipped))
        out["start"] = float(np.abs(a["world/_x"] - b["world/_x"]).max())
        exact &= all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in b)
    for j, (tk, shape) in enumerate(targets.items()):
        try:
            ref = np.load(d / f"target-{digest(tk)}.npy")
        except OSError:
            out[f"target{j}"] = float("nan")
            exact = False
            continue
        out[f"target{j}"] = float(np.abs(shape - ref).max())
        exact &= bool(np.array_equal(shape, ref))
    out["exact"] = float(exact)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m envs.shipped", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ids", default=",".join(SHIPPED_IDS),
                   help="comma-separated env ids (default: %(default)s)")
    p.add_argument("--out", type=Path, default=DATA_DIR, help="data folder (default: the "
                   "package's envs/data)")
    p.add_argument("--check", action="store_true", help="recompute and compare with the "
                   "data instead of writing it; exit status 1 if any differs")
    args = p.parse_args(argv)
    ids = [s for s in args.ids.split(",") if s]
    unknown = [s for s in ids if s not in SHIPPED_IDS]
    if unknown:
        p.error(f"--ids: {', '.join(unknown)} not among {', '.join(SHIPPED_IDS)}")
    if not args.check:
        if (args.out / INDEX).exists():
            print(f"note: overwriting the states in {args.out} (git shows what changed)")
        try:
            regenerate(ids, args.out)
        except OSError as err:
            p.error(f"--out {args.out}: cannot write ({err})")
        return 0
    ok = True
    for env_id in ids:
        res = compare(env_id, args.out)
        ok &= res["exact"] == 1.0
        print(json.dumps({"env_id": env_id, **res}))
    here, made = software(machine()), {
        json.dumps(software(e["machine"]), sort_keys=True)
        for e in _index(args.out)["entries"].values()}
    print(f"this machine: {json.dumps(here, sort_keys=True)}; the data's: {sorted(made)}")
    return 0 if ok else 1


if __name__ == "__main__":
    # run as the imported module: ``python -m`` executes this file as ``__main__``, a
    # second copy whose ``disabled()`` the envs (which consult ``envs.shipped``) never
    # see, so the states would be loaded, not recomputed
    from envs import shipped as _shipped

    sys.exit(_shipped.main())
