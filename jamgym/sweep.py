"""Parameter sweeps over segment designs: grids, a result cache, and local or Ray workers.

A sweep is a list of *points* (each a dict of :class:`SegmentConfig` field overrides plus
the measurement's ``vacuum``), each measured for several packing seeds. Every (point,
seed) is one *task*: a pure function call of :mod:`jamgym.measure` on the resolved
config, so its result is cached under a hash of everything it depends on (the resolved
config, vacuum, seed, measurement name and keywords, and :data:`PROTOCOL`). A sweep that
is interrupted, or rerun with more points or seeds, computes only what is not cached yet.
A task that fails (an invalid design, a packing that does not fit, a diverging
simulation, a worker process that dies) is recorded with its error and the others go on;
failed tasks are cached too (they fail the same way again) and rerun only with
``retry_failed``, except a worker that died (which may not happen again): that task is
rerun by the next sweep.

Backends: ``"local"`` (a pool of spawned processes, one task at a time each, so a worker
that dies loses only its own task), ``"ray"`` (the same tasks as Ray remote functions on
a local Ray instance or a cluster; results come back to the driver, which owns the
cache), and ``"serial"`` (in this process; for debugging). Every backend gives the same
numbers for the same tasks: each task runs on one thread and the kernels are
deterministic.

Outputs in ``out``: ``cache/<key>.json`` (one file per task: the row, the full config and
the measurement's full result), ``results.csv`` (tidy: one row per point and seed),
``results.parquet`` (when pyarrow is installed) and ``sweep.json`` (what was asked).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import importlib
import itertools
import json
import math
import os
import socket
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .segment import SegmentConfig

__all__ = ["PROTOCOL", "MEASURES", "parse_param", "grid", "read_points", "make_tasks",
           "Task", "run_task", "Cache", "SerialBackend", "LocalBackend", "RayBackend",
           "make_backend", "SweepResult", "run_sweep", "read_table", "write_table",
           "DESIGN_FIELDS"]

PROTOCOL = 1  # bump when a measurement protocol changes: old cache entries no longer match
MEASURES = ("stiffness", "deflection", "cantilever", "three-point", "vibration")
_FIELDS = {f.name: f for f in dataclasses.fields(SegmentConfig)}
#: SegmentConfig fields a sweep may vary (scalars; tuples such as ``axis`` are not).
DESIGN_FIELDS = tuple(n for n, f in _FIELDS.items() if not str(f.type).startswith("tuple"))
POINT_KEYS = DESIGN_FIELDS + ("vacuum",)


# ---------------------------------------------------------------------- grids
def _field_kind(name: str) -> str:
    if name == "vacuum":
        return "float"
    t = str(_FIELDS[name].type)
    for kind in ("bool", "int", "str", "float"):
        if t.startswith(kind):
            return kind
    return "float"


def _coerce(name: str, value: Any) -> Any:
    """A point value as its field's type (values from the command line or a CSV file)."""
    if name not in POINT_KEYS:
        raise ValueError(
            f"sweep parameter {name!r} is not 'vacuum' or a scalar SegmentConfig field; "
            f"valid names: {', '.join(POINT_KEYS)}")
    kind = _field_kind(name)
    if isinstance(value, str):
        text = value.strip()
        if text.lower() == "none" and name in _FIELDS \
                and str(_FIELDS[name].type).endswith("None"):
            return None
        if kind == "bool":
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(f"sweep parameter {name}={value!r} must be true or false")
        if kind == "str":
            return text
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"sweep parameter {name}={value!r} is not a number") from None
    if kind == "int":
        if float(value) != round(float(value)):
            raise ValueError(f"sweep parameter {name}={value!r} must be an integer")
        return int(round(float(value)))
    if kind == "bool":
        return bool(value)
    if kind == "float":
        return float(value)
    return value


def parse_param(text: str) -> tuple[str, tuple]:
    """``name=lo:hi:n`` (``n`` evenly spaced values, ends included), ``name=a,b,c`` or
    ``name=value`` -> ``(name, values)``."""
    if "=" not in text:
        raise ValueError(f"--param {text!r} must look like name=lo:hi:n, name=a,b,c or "
                         "name=value")
    name, spec = (s.strip() for s in text.split("=", 1))
    if ":" in spec:
        parts = spec.split(":")
        if len(parts) != 3:
            raise ValueError(f"--param {text!r}: a range is lo:hi:n (got {spec!r})")
        try:
            lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
        except ValueError:
            raise ValueError(f"--param {text!r}: lo and hi must be numbers and n an integer "
                             ">= 1") from None
        if n < 1:
            raise ValueError(f"--param {text!r}: n={n} must be >= 1")
        raw = [float(v) for v in np.linspace(lo, hi, n)]
        # round away linspace's last-bit noise so that values and cache keys are clean
        raw = [float(f"{v:.12g}") for v in raw]
    else:
        raw = [s for s in spec.split(",")]
        if any(not s.strip() for s in raw):
            raise ValueError(f"--param {text!r}: empty value in {spec!r}")
    return name, tuple(_coerce(name, v) for v in raw)


def grid(params: Mapping[str, Sequence] | Sequence[tuple[str, Sequence]]) -> list[dict]:
    """Cartesian product of parameter values, the first parameter varying slowest."""
    items = list(params.items()) if isinstance(params, Mapping) else list(params)
    names = [n for n, _ in items]
    if len(set(names)) != len(names):
        raise ValueError(f"sweep parameters repeat a name: {names}")
    for n, vals in items:
        if len(vals) == 0:
            raise ValueError(f"sweep parameter {n!r} has no values")
    return [{n: _coerce(n, v) for n, v in zip(names, combo, strict=True)}
            for combo in itertools.product(*(vals for _, vals in items))]


def read_points(path: str | os.PathLike) -> list[dict]:
    """Points listed in a file: CSV with a header of parameter names, or JSON (a list of
    objects)."""
    path = Path(path)
    if path.suffix.lower() == ".json":
        data = json.loads(path.read_text())
        if not isinstance(data, list) or not all(isinstance(d, dict) for d in data):
            raise ValueError(f"{path}: a points file in JSON must be a list of objects")
        rows = data
    else:
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"{path}: no points")
    return [{k.strip(): _coerce(k.strip(), v) for k, v in r.items()} for r in rows]


# ---------------------------------------------------------------------- tasks
def _canon(obj: Any) -> Any:
    """JSON-safe canonical form (tuples as lists, floats as repr-exact numbers)."""
    if isinstance(obj, Mapping):
        return {str(k): _canon(v) for k, v in sorted(obj.items())}
    if isinstance(obj, (list, tuple)):
        return [_canon(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _key(payload: Mapping) -> str:
    text = json.dumps(_canon(payload), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:24]


@dataclasses.dataclass(frozen=True)
class Task:
    """One (point, seed) of a sweep.

    Attributes:
        key: cache key (hash of config, vacuum, seed, measure, keywords and protocol).
        index: position in the sweep's task list.
        point: the point's overrides and ``vacuum``.
        seed: packing seed.
        measure: measurement name (:data:`MEASURES`) or ``"module:function"``.
        kwargs: keyword arguments of the measurement.
        config: the resolved config as a dict, or ``None`` when the point is invalid.
        error: why the point is invalid (``None`` if it is valid).
    """

    key: str
    index: int
    point: dict
    seed: int
    measure: str
    kwargs: dict
    config: dict | None
    error: str | None = None

    def payload(self) -> dict:
        """What a worker needs (plain data, picklable)."""
        return {"key": self.key, "config": self.config, "vacuum": self.point["vacuum"],
                "seed": self.seed, "measure": self.measure, "kwargs": self.kwargs}


def make_tasks(points: Sequence[Mapping], seeds: Iterable[int] = (0,), *,
               measure: str = "stiffness", measure_kw: Mapping | None = None,
               base: SegmentConfig | None = None, vacuum: float = 1.0) -> list[Task]:
    """One task per point and seed (points outer, seeds inner). A point without
    ``vacuum`` gets ``vacuum``; the rest of a point overrides fields of ``base``."""
    base = SegmentConfig() if base is None else base
    if not isinstance(base, SegmentConfig):
        raise TypeError(f"base must be a SegmentConfig, got {type(base).__name__}")
    if measure not in MEASURES and ":" not in measure:
        raise ValueError(f"measure={measure!r} must be one of {MEASURES} or "
                         "'module:function'")
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must not be empty")
    kwargs = _canon(dict(measure_kw or {}))
    tasks = []
    for p in points:
        point = {k: _coerce(k, v) for k, v in p.items()}
        point.setdefault("vacuum", float(vacuum))
        v = point["vacuum"]
        overrides = {k: val for k, val in point.items() if k != "vacuum"}
        error = None
        try:
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"vacuum={v!r} out of range [0, 1]")
            cfg = _canon(base.with_(**overrides).to_dict())
        except (ValueError, TypeError) as err:
            cfg, error = None, f"{type(err).__name__}: {err}"
        for s in seeds:
            spec = {"config": cfg if cfg is not None else
                    {"base": _canon(base.to_dict()), "overrides": overrides},
                    "vacuum": v, "seed": s, "measure": measure, "kwargs": kwargs,
                    "protocol": PROTOCOL}
            tasks.append(Task(key=_key(spec), index=len(tasks), point=dict(point), seed=s,
                              measure=measure, kwargs=kwargs, config=cfg, error=error))
    return tasks


def _flat(obj: Any) -> dict:
    """The scalar fields of a result (dataclass or mapping)."""
    items = dataclasses.asdict(obj).items() if dataclasses.is_dataclass(obj) else obj.items()
    out = {}
    for k, v in items:
        if isinstance(v, (bool, int, float, str, np.generic)) or v is None:
            out[k] = v.item() if isinstance(v, np.generic) else v
    if hasattr(obj, "converged") and "converged" not in out:
        out["converged"] = bool(obj.converged)
    return out


def _stiffness(config: SegmentConfig, vacuum: float, seed: int, **kw) -> tuple[dict, dict]:
    from .measure import tip_stiffness

    r = tip_stiffness(config, vacuum, seed, **kw)
    flat = {"stiffness": r.stiffness, "stiffness_err": r.stiffness_err,
            "converged": r.converged, "load": r.load,
            "fit_residual": float(max(abs(e) for e in r.fit_residuals)),
            "settle_time": float(sum(w.settle_time for w in r.windows)),
            "sim_time": r.sim_time}
    return flat, dataclasses.asdict(r)


def _deflection(config: SegmentConfig, vacuum: float, seed: int, **kw) -> tuple[dict, dict]:
    from .measure import steady_deflection

    r = steady_deflection(config, vacuum, seed, **kw)
    flat = {"deflection": r.deflection, "deflection_err": r.deflection_err,
            "axial": r.axial, "converged": r.converged, "tip_force": r.tip_force,
            "payload": r.payload, "sim_time": r.sim_time}
    return flat, dataclasses.asdict(r)


def _bending(r) -> tuple[dict, dict]:
    """The flat row and the detail of a :class:`jamgym.bench.BendingLoop`."""
    flat = {k: v for k, v in r.summary().items() if k not in ("vacuum", "seed")}
    flat[r.test] = flat["initial_stiffness"]  # the quantity the sweep reports
    flat["indenter_stiffness"] = r.indenter_stiffness
    flat["sim_time"] = float(r.time[-1] + r.prepare_time)
    detail = {"amplitudes": list(r.amplitudes), "time": r.time, "indenter": r.indenter,
              "deflection": r.deflection, "force": r.force, "cycle": r.cycle,
              "prepare_time": r.prepare_time, "initial_window": r.initial_window}
    if r.reaction is not None:
        detail.update(span=r.span, reaction=r.reaction)
    return flat, detail


def _cantilever(config: SegmentConfig, vacuum: float, seed: int, **kw) -> tuple[dict, dict]:
    from .bench import cantilever_test

    return _bending(cantilever_test(config, vacuum, seed, **kw))


def _three_point(config: SegmentConfig, vacuum: float, seed: int,
                 **kw) -> tuple[dict, dict]:
    from .bench import three_point_test

    return _bending(three_point_test(config, vacuum, seed, **kw))


def _vibration(config: SegmentConfig, vacuum: float, seed: int, **kw) -> tuple[dict, dict]:
    from .vibration import free_vibration

    r = free_vibration(config, vacuum, seed, **kw)
    flat = {k: v for k, v in r.summary().items() if k not in ("vacuum", "seed")}
    flat["vibration"] = flat["frequency"]  # the quantity the sweep reports
    flat["sim_time"] = float(r.prepare_time + r.time[-1])
    step = max(1, len(r.time) // 4000)  # the record, at most ~4000 samples
    empty = np.empty(0)
    tp, amp, zeta = r.decrement if r.modes else (empty, empty, empty)
    detail = {"time": r.time[::step].tolist(), "deflection": r.deflection[::step].tolist(),
              "axial": r.axial[::step].tolist(), "release_amplitude": r.release_amplitude,
              "decrement": {"time": tp.tolist(), "amplitude": amp.tolist(),
                            "damping_ratio": zeta.tolist()},
              "modes": [dataclasses.asdict(m) for m in r.modes],
              "mode_shapes": r.mode_shapes.tolist(), "arc": r.arc.tolist(),
              "prepare_time": r.prepare_time}
    return flat, detail


_BUILTIN: dict[str, Callable] = {"stiffness": _stiffness, "deflection": _deflection,
                                 "cantilever": _cantilever, "three-point": _three_point,
                                 "vibration": _vibration}


def _resolve_measure(name: str) -> Callable:
    if name in _BUILTIN:
        return _BUILTIN[name]
    mod, _, fn = name.partition(":")
    func = getattr(importlib.import_module(mod), fn)

    def wrapped(config, vacuum, seed, **kw):
        r = func(config, vacuum, seed, **kw)
        return _flat(r), (dataclasses.asdict(r) if dataclasses.is_dataclass(r) else dict(r))
    return wrapped


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj  # NaN and infinities stay floats (JSON's NaN / Infinity tokens)


#: how entries cached before NaN was kept a float wrote non-finite values
_NONFINITE_TEXT = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def _valid_entry(entry: Any) -> bool:
    """Whether a parsed cache file has the structure :func:`run_sweep` reads: an
    ``outcome`` with a known ``status``; ``ok`` with its (non-empty) ``result`` values,
    ``failed`` with its ``error`` text."""
    if not isinstance(entry, dict) or not isinstance(entry.get("outcome"), dict):
        return False
    out = entry["outcome"]
    if out.get("status") == "ok":
        res = out.get("result")
        return isinstance(res, dict) and bool(res) and all(isinstance(k, str) for k in res)
    return out.get("status") == "failed" and isinstance(out.get("error"), str)


def _guarded(work: Callable[[], dict], threads: int | None) -> dict:
    """``{"status": "ok", **work()}``, or ``{"status": "failed", "error", "traceback"}`` if
    it raises; with ``wall_time`` (s), ``host`` and ``pid``. ``threads``: Numba threads set
    first (None: as they are)."""
    t0 = time.perf_counter()
    info = {"host": socket.gethostname(), "pid": os.getpid()}
    try:
        if threads is not None:
            import numba

            numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
        out = {"status": "ok", **work()}
    except Exception as err:  # noqa: BLE001 - every failure is recorded, the caller goes on
        out = {"status": "failed", "error": f"{type(err).__name__}: {err}",
               "traceback": traceback.format_exc(limit=8)}
    out["wall_time"] = time.perf_counter() - t0
    out.update(info)
    return out


def run_task(payload: Mapping, threads: int | None = 1) -> dict:
    """Run one task (a :meth:`Task.payload`) and return its outcome; never raises.

    Returns ``{"status": "ok", "result": {scalars}, "detail": {full result}, ...}`` or
    ``{"status": "failed", "error": "Type: message", "traceback": ..., ...}``, both with
    ``wall_time`` (s), ``host`` and ``pid``. ``threads``: Numba threads for the task
    (1: the backends run one task per core).
    """
    def work() -> dict:
        cfg = SegmentConfig(**payload["config"])
        fn = _resolve_measure(payload["measure"])
        flat, detail = fn(cfg, float(payload["vacuum"]), int(payload["seed"]),
                          **dict(payload["kwargs"]))
        return {"result": _jsonable(flat), "detail": _jsonable(detail)}

    return _guarded(work, threads)


def run_function(payload: Mapping, threads: int | None = 1) -> dict:
    """Run ``payload["function"]`` (``"module:name"``, importable in the worker) on
    ``payload["kwargs"]`` and return its outcome as :func:`run_task` does; never raises.

    ``{"status": "ok", "result": value}`` (the function's return value, as it is: it
    must pickle) or ``{"status": "failed", "error": ..., "traceback": ...}``, with
    ``wall_time``, ``host`` and ``pid``. Lets the backends run other work than
    measurements (``jamgym evaluate --backend``: batches of episodes)."""
    def work() -> dict:
        module, _, name = str(payload["function"]).partition(":")
        fn = getattr(importlib.import_module(module), name)
        return {"result": fn(**dict(payload["kwargs"]))}

    return _guarded(work, threads)


class TaskFailed(RuntimeError):
    """A :func:`map_functions` payload failed: ``index`` (into the payloads), ``outcome``
    (:func:`run_function`'s, with ``error`` and ``traceback``) and ``backend``."""

    def __init__(self, index: int, payload: Mapping, outcome: Mapping, backend: str) -> None:
        self.index, self.outcome, self.backend = index, dict(outcome), backend
        super().__init__(f"{payload['function']}({dict(payload['kwargs'])}) failed on "
                         f"{backend!r}: {outcome['error']}\n{outcome.get('traceback', '')}")


def map_functions(payloads: Sequence[Mapping], backend: str = "local",
                  workers: int | None = None, address: str | None = None
                  ) -> Iterator[tuple[int, Any]]:
    """Run :func:`run_function` payloads on a backend (:func:`make_backend`); yield
    ``(i, result)`` as each finishes (any order). A failed payload raises
    :class:`TaskFailed` (its function, arguments and the worker's traceback): nothing is
    dropped."""
    with make_backend(backend, workers, address) as be:
        for i, outcome in be.map(payloads, fn=run_function):
            if outcome["status"] != "ok":
                raise TaskFailed(i, payloads[i], outcome, backend)
            yield i, outcome["result"]


# ---------------------------------------------------------------------- cache
class Cache:
    """One JSON file per task key under ``root`` (written atomically)."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        """File of ``key``."""
        return self.root / f"{key}.json"

    def get(self, key: str) -> dict | None:
        """The cached entry of ``key`` or ``None`` (also for an unreadable file or one
        without the structure of an entry: it is recomputed)."""
        p = self.path(key)
        if not p.exists():
            return None
        try:
            entry = json.loads(p.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
            return None
        if not _valid_entry(entry):
            return None
        res = entry["outcome"].get("result")
        if isinstance(res, dict):  # "nan" / "inf" text of older entries: the numbers again
            for k, v in res.items():
                if isinstance(v, str) and v in _NONFINITE_TEXT:
                    res[k] = _NONFINITE_TEXT[v]
        return entry

    def put(self, key: str, entry: Mapping) -> None:
        """Store ``entry`` under ``key``."""
        p = self.path(key)
        tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(_jsonable(entry), indent=1))
        os.replace(tmp, p)

    def __len__(self) -> int:
        return sum(1 for _ in self.root.glob("*.json"))


# ---------------------------------------------------------------------- backends
class SerialBackend:
    """Runs tasks one after another in this process."""

    name = "serial"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = 1

    def __enter__(self) -> SerialBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Nothing to release."""

    def map(self, payloads: Sequence[Mapping], fn: Callable | None = None
            ) -> Iterator[tuple[int, dict]]:
        """Yield ``(i, outcome)`` for each payload as it finishes (``fn``: the task
        runner, :func:`run_task` by default, or :func:`run_function`)."""
        fn = run_task if fn is None else fn
        for i, p in enumerate(payloads):
            yield i, fn(p, threads=None)


def _worker_died(err: BaseException) -> dict:
    hint = (" (if every task fails so: a script that runs a local sweep needs the "
            "'if __name__ == \"__main__\":' guard)")
    return {"status": "failed",
            "error": f"worker process died: {type(err).__name__}: {err}{hint}",
            "traceback": "", "transient": True, "wall_time": math.nan,
            "host": socket.gethostname(), "pid": -1}


class LocalBackend:
    """A pool of ``workers`` spawned processes, each running one task at a time.

    Each worker is its own single-process executor, so a worker that dies (a crash, the
    out-of-memory killer) fails only the task it was running; it is replaced and the
    sweep goes on. The workers are spawned (no fork: Numba's and Ray's threads do not
    survive one), so a script that runs a sweep needs the ``if __name__ == "__main__":``
    guard.
    """

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        n = (os.cpu_count() or 1) if workers is None else int(workers)
        if n < 1:
            raise ValueError(f"workers={workers!r} must be >= 1")
        self.workers = n
        self._slots: list = [None] * n

    def __enter__(self) -> LocalBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _executor(self, k: int):
        from concurrent.futures import ProcessPoolExecutor
        from multiprocessing import get_context

        if self._slots[k] is None:
            self._slots[k] = ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn"))
        return self._slots[k]

    def _drop(self, k: int, kill: bool = False) -> None:
        ex = self._slots[k]
        self._slots[k] = None
        if ex is None:
            return
        if kill:
            for proc in list(getattr(ex, "_processes", {}).values()):
                proc.terminate()
        ex.shutdown(wait=not kill, cancel_futures=True)

    def close(self, kill: bool = False) -> None:
        """Stop the workers (``kill``: without waiting for running tasks)."""
        for k in range(self.workers):
            self._drop(k, kill=kill)

    def map(self, payloads: Sequence[Mapping], fn: Callable | None = None
            ) -> Iterator[tuple[int, dict]]:
        """Yield ``(i, outcome)`` for each payload as it finishes (any order; ``fn``: the
        task runner, :func:`run_task` by default, or :func:`run_function`)."""
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        fn = run_task if fn is None else fn
        todo = list(range(len(payloads)))[::-1]
        running: dict = {}  # future -> (slot, index)
        free = list(range(self.workers))[::-1]
        finished = False
        try:
            while todo or running:
                while todo and free:
                    k = free.pop()
                    i = todo.pop()
                    try:
                        fut = self._executor(k).submit(fn, payloads[i])
                    except BrokenProcessPool:
                        self._drop(k)
                        fut = self._executor(k).submit(fn, payloads[i])
                    running[fut] = (k, i)
                done, _ = wait(list(running), return_when=FIRST_COMPLETED)
                for fut in done:
                    k, i = running.pop(fut)
                    try:
                        out = fut.result()
                    except BrokenProcessPool as err:
                        self._drop(k)
                        out = _worker_died(err)
                    free.append(k)
                    yield i, out
            finished = True
        finally:
            if not finished:  # interrupted: do not wait for the running tasks
                self.close(kill=True)


class RayBackend:
    """The tasks as Ray remote functions (``num_cpus=1`` each).

    ``address``: ``None`` starts a local Ray instance with ``workers`` CPUs (shut down on
    :meth:`close`); ``"auto"`` or ``"host:port"`` joins a running cluster, whose nodes
    must have the same jamgym installed. Results come back to this process, which keeps
    the cache, so the nodes need no shared file system.
    """

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        try:
            import ray
        except ImportError as err:
            raise ImportError("backend='ray' needs Ray: pip install 'jamgym[sweep]' "
                              "(or pip install ray)") from err
        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            kw = {"include_dashboard": False, "log_to_driver": False,
                  "configure_logging": False}
            if address is None:
                kw["num_cpus"] = (os.cpu_count() or 1) if workers is None else int(workers)
                ray.init(**kw)
            else:
                ray.init(address=address, **kw)
            self._started = True
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        self._remotes: dict = {}  # task runner -> its Ray remote function

    def __enter__(self) -> RayBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Shut down the Ray instance if this backend started it."""
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
        self._started = False

    def map(self, payloads: Sequence[Mapping], fn: Callable | None = None
            ) -> Iterator[tuple[int, dict]]:
        """Yield ``(i, outcome)`` for each payload as it finishes (any order; ``fn``: the
        task runner, :func:`run_task` by default, or :func:`run_function`)."""
        ray = self._ray
        fn = run_task if fn is None else fn
        if fn not in self._remotes:
            self._remotes[fn] = ray.remote(num_cpus=1, max_retries=0)(fn)
        remote = self._remotes[fn]
        refs = {remote.remote(dict(p)): i for i, p in enumerate(payloads)}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    i = refs.pop(ref)
                    try:
                        out = ray.get(ref)
                    except Exception as err:  # noqa: BLE001 - a dead worker or node
                        out = _worker_died(err)
                    yield i, out
        finally:
            for ref in refs:
                ray.cancel(ref, force=True)


def make_backend(backend: str = "local", workers: int | None = None,
                 address: str | None = None):
    """A backend by name: ``"local"``, ``"ray"`` or ``"serial"``."""
    if backend == "local":
        return LocalBackend(workers)
    if backend == "ray":
        return RayBackend(workers, address)
    if backend == "serial":
        return SerialBackend(workers)
    raise ValueError(f"backend={backend!r} must be one of 'local', 'ray', 'serial'")


# ---------------------------------------------------------------------- sweep
@dataclasses.dataclass
class SweepResult:
    """What a sweep produced.

    Attributes:
        rows: one dict per task (point and seed), in task order; ``status`` is ``"ok"``
            or ``"failed"`` (with ``error``), ``cached`` tells whether it came from the
            cache.
        params: the point parameters, in order (design fields, then ``vacuum``).
        computed, cached, failed: task counts.
        wall_time: wall time of the sweep, s.
        out: the output folder (``None``: nothing written).
        complete: every task has a row (False: interrupted).
    """

    rows: list[dict]
    params: list[str]
    computed: int
    cached: int
    failed: int
    wall_time: float
    out: Path | None
    complete: bool = True

    @property
    def ok(self) -> list[dict]:
        """The successful rows."""
        return [r for r in self.rows if r["status"] == "ok"]

    def column(self, name: str, ok_only: bool = True) -> np.ndarray:
        """One column as an array (NaN where missing)."""
        rows = self.ok if ok_only else self.rows
        return np.array([np.nan if r.get(name) is None else r[name] for r in rows])


def _row(task: Task, params: Sequence[str], outcome: Mapping) -> dict:
    cfg = task.config or {}
    row: dict[str, Any] = {}
    for p in params:
        row[p] = task.point["vacuum"] if p == "vacuum" else task.point.get(p, cfg.get(p))
    row["seed"] = task.seed
    row["measure"] = task.measure
    row["status"] = outcome["status"]
    row["error"] = outcome.get("error")
    row.update(outcome.get("result") or {})
    row["wall_time"] = outcome.get("wall_time")
    row["host"] = outcome.get("host")
    row["key"] = task.key
    return row


def write_table(rows: Sequence[Mapping], out: str | os.PathLike,
                stem: str = "results") -> list[Path]:
    """``rows`` as ``stem.csv`` (and ``stem.parquet`` with pyarrow) in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    paths = [out / f"{stem}.csv"]
    with paths[0].open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, restval="")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return paths
    table = pa.table({c: _arrow_column(pa, [r.get(c) for r in rows]) for c in cols})
    paths.append(out / f"{stem}.parquet")
    pq.write_table(table, paths[1])
    return paths


def _arrow_column(pa: Any, values: list) -> Any:
    """One column for pyarrow: its inferred type, else (mixed types, say numbers and
    text) the values as text, missing values as nulls."""
    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError):
        return pa.array([None if v is None else str(v) for v in values], type=pa.string())


def read_table(path: str | os.PathLike) -> list[dict]:
    """Rows of a ``results.csv`` with numbers, booleans and empty cells parsed."""
    def parse(v: str):
        if v == "":
            return None
        if v in ("True", "False"):
            return v == "True"
        try:
            f = float(v)
        except ValueError:
            return v
        return int(f) if v.lstrip("-").isdigit() else f

    with Path(path).open(newline="") as fh:
        return [{k: parse(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def _params_of(points: Sequence[Mapping]) -> list[str]:
    names: list[str] = []
    for p in points:
        names += [k for k in p if k not in names and k != "vacuum"]
    return names + ["vacuum"]


def run_sweep(points: Sequence[Mapping], seeds: Iterable[int] = (0,), *,
              measure: str = "stiffness", measure_kw: Mapping | None = None,
              base: SegmentConfig | None = None, out: str | os.PathLike | None = None,
              backend: str | Any = "local", workers: int | None = None,
              address: str | None = None, retry_failed: bool = False,
              progress: bool = True, plot: bool = False,
              meta: Mapping | None = None,
              cache: str | os.PathLike | None = None) -> SweepResult:
    """Measure every point for every seed (see the module docstring).

    Args:
        points: dicts of SegmentConfig overrides and ``vacuum`` (:func:`grid`,
            :func:`read_points`).
        seeds: packing seeds of every point.
        measure: ``"stiffness"`` (:func:`jamgym.measure.tip_stiffness`), ``"deflection"``
            (:func:`jamgym.measure.steady_deflection`), ``"cantilever"``
            (:func:`jamgym.bench.cantilever_test`), ``"three-point"``
            (:func:`jamgym.bench.three_point_test`), ``"vibration"``
            (:func:`jamgym.vibration.free_vibration`) or ``"module:function"`` taking
            ``(config, vacuum, seed, **measure_kw)``.
        measure_kw: keyword arguments of the measurement (part of the cache key).
        base: the design the points modify (default ``SegmentConfig()``).
        out: output folder (cache, tables, plots); ``None`` keeps nothing on disk.
        backend: ``"local"``, ``"ray"``, ``"serial"`` or a backend object (kept open).
        workers: worker processes (local; CPUs of a local Ray instance).
        address: Ray cluster address (``"auto"``, ``"host:port"``); ``None``: local Ray.
        retry_failed: recompute tasks whose cached outcome is a failure.
        progress: show a progress bar with the estimated finish time.
        plot: write the sweep's plots (:mod:`jamgym.sweep_plots`) into ``out``.
        meta: extra entries for ``sweep.json`` (the command line, say).
        cache: cache folder (default ``out/cache``; given without ``out``, the results are
            cached but no tables are written).
    """
    t0 = time.perf_counter()
    tasks = make_tasks(points, seeds, measure=measure, measure_kw=measure_kw, base=base)
    params = _params_of([t.point for t in tasks])
    out = None if out is None else Path(out)
    if cache is not None:
        cache = Cache(cache)
    elif out is not None:
        cache = Cache(out / "cache")
    rows: list[dict | None] = [None] * len(tasks)
    todo: list[Task] = []
    n_cached = n_failed = 0
    for t in tasks:
        if t.error is not None:
            rows[t.index] = _row(t, params, {"status": "failed", "error": t.error})
            n_failed += 1
            continue
        hit = cache.get(t.key) if cache is not None else None
        if hit is not None and hit["outcome"]["status"] == "ok" and t.measure in MEASURES \
                and t.measure not in hit["outcome"]["result"]:
            hit = None  # a built-in measurement's entry without its quantity: recompute
        retry = retry_failed or hit is not None and hit["outcome"].get("transient", False)
        if hit is not None and (hit["outcome"]["status"] == "ok" or not retry):
            rows[t.index] = _row(t, params, hit["outcome"]) | {"cached": True}
            n_cached += 1
            n_failed += hit["outcome"]["status"] != "ok"
        else:
            todo.append(t)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "sweep.json").write_text(json.dumps(_jsonable({
            "points": [dict(p) for p in points], "seeds": list(seeds), "measure": measure,
            "measure_kw": dict(measure_kw or {}), "base": (base or SegmentConfig()).to_dict(),
            "protocol": PROTOCOL, **dict(meta or {})}), indent=1))
    own = isinstance(backend, str)
    n_done = 0
    complete = False
    bar = None
    try:
        if todo:
            be = make_backend(backend, workers, address) if own else backend
            try:
                if progress:
                    from tqdm.auto import tqdm

                    bar = tqdm(total=len(todo), desc=f"sweep ({be.name}, {be.workers} "
                               "workers)", unit="task", dynamic_ncols=True)
                for j, outcome in be.map([t.payload() for t in todo]):
                    t = todo[j]
                    if cache is not None:
                        cache.put(t.key, {"outcome": outcome, "point": t.point,
                                          "seed": t.seed, "measure": t.measure,
                                          "kwargs": t.kwargs, "config": t.config,
                                          "protocol": PROTOCOL})
                    rows[t.index] = _row(t, params, outcome) | {"cached": False}
                    n_done += 1
                    n_failed += outcome["status"] != "ok"
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(failed=n_failed)
            finally:
                if own:
                    be.close()
        complete = True
    finally:
        if bar is not None:
            bar.close()
        done_rows = [r for r in rows if r is not None]
        for r in done_rows:
            r.setdefault("cached", False)
        if out is not None and done_rows:
            write_table(done_rows, out)
    result = SweepResult(rows=done_rows, params=params, computed=n_done, cached=n_cached,
                         failed=n_failed, wall_time=time.perf_counter() - t0, out=out,
                         complete=complete)
    if plot and out is not None:
        from .sweep_plots import plot_sweep

        plot_sweep(result.rows, params, out)
    return result
