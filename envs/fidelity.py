"""Episode-level agreement of the two physics models of an env (issue 21, item 4).

The reduced-order segment (``model="reduced"``) is fitted to the DEM (``model="dem"``);
this module measures how far whole episodes of the two models part when both are driven
by the same open-loop actions:

- :func:`random_actions`: seeded random piecewise-constant actions (each value uniform in
  the action box, held for 5-20 control steps), the same on any machine;
- :func:`record_episode`: run one episode of an env with given actions and record, per
  control step, the free core centreline (in the env's rest frame, units of ``L``), the
  vacuum, the reward and its terms;
- :func:`compare`: the distance between two records of the same seed and actions: per
  step the RMS over the free core nodes of the distance between the two centrelines (in
  ``L``), its time average over the episode, the two returns and their relative
  difference, and the ratio of the two tip jitters (:func:`tip_jitter`: how hard each
  model's tip jerks from one control step to the next, which a controller's derivative
  term feeds on);
- :func:`record_dem_reference` / :func:`load_reference`: the DEM's records of a set of
  seeds, written as a small ``.npz`` (``envs/data/fidelity_v1.npz`` ships, with the
  command that made it), so a test or a fit needs no DEM run.

Seeds: the episode seed ``s`` seeds both the env's ``reset`` (target, payload, lateral
load) and the actions (:func:`random_actions` with ``s``).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from jamgym._checks import check_int

__all__ = ["HOLD_RANGE", "TEST_SEEDS", "FIT_SEEDS", "STATIC_FRACTIONS", "STATIC_FRACTIONS_3D",
           "random_actions", "record_episode", "compare", "summarize", "tip_jitter",
           "record_dem_reference", "load_reference",
           "reference_path", "run_reduced", "REFERENCE_COMMAND", "FIT_FIELDS", "FIT_BOUNDS",
           "fit_reduced", "plot_episodes", "static_shape", "target_shape", "env_params",
           "fit_and_write"]

#: control steps a random action is held (inclusive range)
HOLD_RANGE = (5, 20)
#: the 20 episodes of the agreement test (never used to fit the reduced model)
TEST_SEEDS = tuple(range(30000, 30020))
#: the episodes the reduced model's env-path parameters are fitted on
FIT_SEEDS = tuple(range(31000, 31020))
#: the command that regenerates the shipped DEM reference
REFERENCE_COMMAND = "python -m envs.fidelity record --env JamSegment-v1 --workers 2"

#: recorded per-step scalars (info keys)
TERMS = ("shape_error", "payload_deflection", "actuation_cost", "vacuum_cost")


def random_actions(seed: int, n_steps: int, n_action: int,
                   hold: tuple[int, int] = HOLD_RANGE) -> np.ndarray:
    """Seeded random piecewise-constant actions, float32 ``(n_steps, n_action)`` in
    [0, 1]: each value uniform, held for a uniform ``hold[0]..hold[1]`` control steps.
    Built from ``numpy.random.default_rng([seed, 21])`` (PCG64: the same on any
    machine)."""
    check_int("seed", seed, 0, None)
    check_int("n_steps", n_steps, 1, None)
    check_int("n_action", n_action, 1, None)
    lo, hi = (check_int("hold[0]", hold[0], 1, None), check_int("hold[1]", hold[1], 1, None))
    if hi < lo:
        raise ValueError(f"hold={hold!r}: the upper bound must be >= the lower")
    rng = np.random.default_rng([seed, 21])
    out = np.empty((n_steps, n_action), dtype=np.float32)
    k = 0
    while k < n_steps:
        n = int(rng.integers(lo, hi + 1))
        out[k:k + n] = rng.uniform(0.0, 1.0, n_action).astype(np.float32)
        k += n
    return out


def _centreline(env) -> np.ndarray:
    """The free core nodes in the env's rest frame, units of L (float64)."""
    return env._local(env.segment.core_positions()[1:])


def record_episode(env, seed: int, actions: np.ndarray | None = None) -> dict[str, Any]:
    """Run one episode of ``env`` (a :class:`envs.jam_segment.JamSegmentEnv`, either model)
    from ``reset(seed=seed)`` with ``actions`` (default :func:`random_actions` of
    ``seed``). Returns arrays per control step ``k = 0..T`` (0: after reset):
    ``centreline`` (T+1, n, dim) in L, ``vacuum`` (T+1,); per step ``k = 1..T``:
    ``reward`` (T,) and the raw terms of :data:`TERMS`; and ``actions``, ``seed``,
    ``steps`` (taken), ``unstable`` (bool), ``return``."""
    env = getattr(env, "unwrapped", env)
    T = env.episode_length
    if actions is None:
        actions = random_actions(seed, T, env.action_space.shape[0])
    actions = np.asarray(actions, dtype=np.float32)
    if actions.shape != (T, env.action_space.shape[0]):
        raise ValueError(f"actions has shape {actions.shape}, expected "
                         f"{(T, env.action_space.shape[0])}")
    env.reset(seed=seed)
    lines = [_centreline(env)]
    vac = [env._vacuum]
    rewards: list[float] = []
    terms: dict[str, list[float]] = {k: [] for k in TERMS}
    unstable = False
    for a in actions:
        _, r, term, trunc, info = env.step(a)
        rewards.append(float(r))
        for k in TERMS:
            terms[k].append(float(info[k]))
        if info.get("unstable", False):
            unstable = True
            break
        lines.append(_centreline(env))
        vac.append(env._vacuum)
        if term or trunc:
            break
    rec = {"seed": int(seed), "actions": actions, "centreline": np.array(lines),
           "vacuum": np.array(vac), "reward": np.array(rewards),
           "steps": len(rewards), "unstable": unstable,
           "return": float(np.sum(rewards))}
    rec.update({k: np.array(v) for k, v in terms.items()})
    return rec


def tip_jitter(centreline: np.ndarray) -> float:
    """RMS over an episode of the second difference of the tip position from one control
    step to the next, ``|x_{k+1} - 2 x_k + x_{k-1}|`` (units of ``L``; ``centreline``
    ``(T+1, n, dim)`` as :func:`record_episode`'s): the step-to-step jerk of the tip, which
    a smooth motion keeps small and a ringing one makes large. 0 for fewer than 3 steps."""
    tip = np.asarray(centreline, dtype=np.float64)[:, -1, :]
    if len(tip) < 3:
        return 0.0
    d2 = tip[2:] - 2.0 * tip[1:-1] + tip[:-2]
    return float(np.sqrt((d2 * d2).sum(axis=1).mean()))


def compare(ref: dict[str, Any], other: dict[str, Any]) -> dict[str, float]:
    """Distance between two records of the same seed and actions (``ref``: the DEM):
    ``distance`` (the time average over steps 1..T of the per-step RMS over free nodes of
    the centreline distance, L), ``distance_max`` (its largest step), ``tip_distance``
    (time-averaged tip distance, L), ``return_ref``, ``return_other``, ``return_rel``
    (``|R_other - R_ref| / |R_ref|``), ``jitter_ratio`` (:func:`tip_jitter` of ``other``
    over ``ref``'s, over the steps both ran) and ``unstable`` (either)."""
    if ref["seed"] != other["seed"] or not np.array_equal(ref["actions"], other["actions"]):
        raise ValueError(f"records of different episodes (seeds {ref['seed']}, "
                         f"{other['seed']}, or different actions)")
    n = min(len(ref["centreline"]), len(other["centreline"]))
    d = ref["centreline"][1:n] - other["centreline"][1:n]
    per_step = np.sqrt((d * d).sum(axis=2).mean(axis=1))
    tip = np.sqrt((d[:, -1] * d[:, -1]).sum(axis=1))
    r0, r1 = ref["return"], other["return"]
    j0 = tip_jitter(ref["centreline"][:n])
    j1 = tip_jitter(other["centreline"][:n])
    return {"seed": int(ref["seed"]), "distance": float(per_step.mean()),
            "distance_max": float(per_step.max()), "tip_distance": float(tip.mean()),
            "return_ref": float(r0), "return_other": float(r1),
            "return_rel": float(abs(r1 - r0) / abs(r0)) if r0 != 0 else math.inf,
            "jitter_ratio": float(j1 / j0) if j0 > 0 else math.inf,
            "unstable": bool(ref["unstable"] or other["unstable"])}


def summarize(rows: Sequence[dict[str, float]]) -> dict[str, Any]:
    """Medians, quartiles and extremes of :func:`compare`'s rows."""
    out: dict[str, Any] = {"episodes": len(rows),
                           "unstable": int(sum(r["unstable"] for r in rows))}
    for k in ("distance", "distance_max", "tip_distance", "return_rel", "jitter_ratio"):
        v = np.array([r[k] for r in rows])
        out[k] = {"median": float(np.median(v)), "q25": float(np.quantile(v, 0.25)),
                  "q75": float(np.quantile(v, 0.75)), "min": float(v.min()),
                  "max": float(v.max())}
    return out


#: tendon fractions of the static shapes in the reference: the registered targets' and
#: the largest tendon, vented (damped settling from the start, as the targets are made)
STATIC_FRACTIONS = (0.4, 0.6, 0.8, 1.0)
#: 3D: the vented segment under its first tendon alone (along ``n1``; the targets, shipped,
#: are the other static shapes): from 0.8 on the DEM folds (the tip near the base's level)
#: while its third target, the same 3.2 N along the fourth tendon, holds
STATIC_FRACTIONS_3D = (0.8, 0.9, 1.0)


def static_shape(env, fraction: float | str) -> np.ndarray:
    """The vented segment of ``env`` settled (damped) under the actuation ``fraction`` of
    ``max_actuation`` from the start state: the free centreline, L. The DEM runs the
    targets' own protocol (:meth:`JamSegmentEnv._simulate_target`); the reduced segment
    the same damping for a fixed 1.5 s (times ``time_scale``; it settles to round-off).
    ``fraction`` may also be ``"target J"``: the load of the env's target ``J`` (the 3D
    env's targets pull along their own directions), whose DEM shape is the target."""
    from jamgym import ReducedSegment

    env = getattr(env, "unwrapped", env)
    if env.actuation != "tendon":
        raise ValueError(f"static_shape needs a tendon env (actuation={env.actuation!r})")
    if isinstance(fraction, str):
        j = int(fraction.split()[-1])
        if env.model == "dem":
            return target_shape(env, j)
        load = env._target_load(j)
    else:
        load = float(fraction) * env.max_actuation
    if env.model == "dem":
        x = env._simulate_target(load)
    else:
        seg = env.segment
        cfg = seg.config.with_(damping_rate=env._settle_damping)
        tmp = ReducedSegment(cfg)
        state = dict(env._start_state)
        state["config"] = cfg
        tmp.set_state(state)
        tmp.set_vacuum(0.0)
        if np.ndim(load):
            tmp.set_tendon_tensions(load)
        else:
            tmp.set_tendon_tension(load)
        tmp.run(1.5 * env.time_scale)
        x = tmp.core_positions()
    env.reset(seed=0)  # sets the frame's base
    return env._local(x[1:])


# ------------------------------------------------------------------ the DEM reference
def reference_command(env_id: str) -> str:
    """The command that regenerates the shipped DEM reference of ``env_id``."""
    return f"python -m envs.fidelity record --env {env_id} --workers 2"


def reference_path(env_id: str = "JamSegment-v1") -> Path:
    """The shipped DEM reference of ``env_id``."""
    name = {"JamSegment-v1": "fidelity_v1.npz", "JamSegment-v0": "fidelity_v0.npz",
            "JamSegment3D-v0": "fidelity_3d.npz"}
    if env_id not in name:
        raise ValueError(f"no DEM fidelity reference for env_id={env_id!r} (valid: "
                         f"{sorted(name)})")
    return Path(__file__).with_name("data") / name[env_id]


_WORKER_ENVS: dict[str, Any] = {}


def _worker_env(env_id: str):
    """The DEM env ``env_id`` (registered defaults) of this process, built once."""
    env = _WORKER_ENVS.get(env_id)
    if env is None:
        import gymnasium as gym

        import jamgym  # noqa: F401  (registers the ids)

        env = _WORKER_ENVS[env_id] = gym.make(env_id).unwrapped
    return env


def _dem_episode(env_id: str, seed: int) -> dict[str, Any]:
    """One DEM episode of ``env_id`` with :func:`random_actions`."""
    return record_episode(_worker_env(env_id), seed)


def _dem_static(env_id: str, fraction: float) -> np.ndarray:
    """:func:`static_shape` of the DEM env ``env_id`` (one env per process)."""
    return static_shape(_worker_env(env_id), fraction)


def target_shape(env, j: int) -> np.ndarray:
    """Target ``j`` of ``env`` as a free centreline in its rest frame, L: the DEM's settled
    shape (shipped), whichever model ``env`` runs (the targets of ``model="reduced"`` are
    the DEM's), as :func:`static_shape` gives it for ``"target J"`` on the DEM."""
    env = getattr(env, "unwrapped", env)
    x = env._target_shape(j)
    env.reset(seed=0)  # sets the frame's base
    return env._local(x[1:])


def _check_out(out: str | os.PathLike, refuse_existing: str | None) -> Path:
    """``out`` as a path, after checking (before any work) that its folder can be written
    and, with ``refuse_existing`` (what to do instead), that it does not exist yet."""
    out = Path(out)
    if refuse_existing is not None and out.exists():
        raise FileExistsError(f"{out} exists: {refuse_existing}")
    if not out.parent.is_dir() or not os.access(out.parent, os.W_OK):
        raise PermissionError(f"cannot write {out}: {out.parent} is not a writable folder")
    return out


def record_dem_reference(env_id: str, seeds: Iterable[int], out: str | os.PathLike,
                         workers: int = 1, progress: bool = True,
                         statics: Sequence[float] = STATIC_FRACTIONS,
                         episodes: dict[int, dict] | None = None,
                         episodes_meta: dict[str, Any] | None = None) -> Path:
    """Record DEM episodes of ``env_id`` (registered defaults) for ``seeds`` with
    :func:`random_actions`, and the static shapes of :data:`STATIC_FRACTIONS`, and write
    them to ``out`` (``.npz``; refused if it exists). ``episodes``: records already made
    (by this function on this machine), not run again; ``episodes_meta``: the meta of the
    reference they come from (its commit, date, machine and time are kept as
    ``episodes_recorded``)."""
    from tqdm.auto import tqdm

    out = _check_out(out, "remove it first (it is the reference data)")
    seeds = [int(s) for s in seeds]
    workers = check_int("workers", workers, 1, None)
    t0 = time.perf_counter()
    recs: dict[int, dict] = {s: r for s, r in (episodes or {}).items() if s in seeds}
    todo = [s for s in seeds if s not in recs]
    fracs = [float(f) for f in statics]
    if workers == 1:
        for s in tqdm(todo, desc=f"DEM {env_id}", disable=not progress):
            recs[s] = _dem_episode(env_id, s)
        shapes = [_dem_static(env_id, f) for f in fracs]
    else:  # jamgym.sweep's local backend: spawned workers, one Numba thread each
        from jamgym.sweep import map_functions

        payloads = [{"function": "envs.fidelity:_dem_static",
                     "kwargs": {"env_id": env_id, "fraction": f}} for f in fracs]
        payloads += [{"function": "envs.fidelity:_dem_episode",
                      "kwargs": {"env_id": env_id, "seed": s}} for s in todo]
        results: list[Any] = [None] * len(payloads)
        for i, result in tqdm(map_functions(payloads, "local", workers), total=len(payloads),
                              desc=f"DEM {env_id}", disable=not progress):
            results[i] = result
        shapes = results[:len(fracs)]
        for r in results[len(fracs):]:
            recs[r["seed"]] = r
    wall = time.perf_counter() - t0
    kept = None if episodes_meta is None else \
        {k: episodes_meta.get(k) for k in ("code_commit", "date", "machine", "wall_s")}
    _write(out, env_id, [recs[s] for s in seeds], dict(zip(fracs, shapes, strict=True)),
           wall, kept)
    return out


def _write(out: Path, env_id: str, recs: list[dict], shapes: dict[float, np.ndarray],
           wall: float, kept: dict[str, Any] | None = None) -> None:
    from .shipped import _git_commit, machine

    arrays: dict[str, np.ndarray] = {}
    for r in recs:
        p = f"s{r['seed']}_"
        arrays[p + "centreline"] = r["centreline"].astype(np.float32)
        arrays[p + "vacuum"] = r["vacuum"].astype(np.float32)
        arrays[p + "actions"] = r["actions"]
        arrays[p + "reward"] = r["reward"]
        for k in TERMS:
            arrays[p + k] = r[k].astype(np.float32)
    for k, x in enumerate(shapes.values()):
        arrays[f"static{k}"] = x
    meta = {"env_id": env_id, "seeds": [r["seed"] for r in recs],
            "static_fractions": list(shapes),
            "unstable": [r["unstable"] for r in recs],
            "returns": [r["return"] for r in recs], "hold_range": list(HOLD_RANGE),
            "command": reference_command(env_id), "code_commit": _git_commit(),
            "machine": machine(), "wall_s": round(wall, 1),
            "date": time.strftime("%Y-%m-%d")}
    if kept is not None:
        meta["episodes_recorded"] = kept
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez_compressed(out, **arrays)


def load_reference(path: str | os.PathLike | None = None,
                   env_id: str = "JamSegment-v1") -> tuple[dict, dict[int, dict]]:
    """Read a DEM reference: ``(meta, {seed: record})`` (records as
    :func:`record_episode`'s, the centreline as float64 of the stored float32);
    ``meta["static"]``: ``{tendon fraction: static centreline (n, dim), L}``."""
    path = Path(path) if path is not None else reference_path(env_id)
    with np.load(path) as z:
        meta = json.loads(bytes(z["meta"]).decode())
        meta["static"] = {f: z[f"static{k}"]
                          for k, f in enumerate(meta.get("static_fractions", []))}
        recs = {}
        for s, unstable, ret in zip(meta["seeds"], meta["unstable"], meta["returns"],
                                    strict=True):
            p = f"s{s}_"
            r = {"seed": s, "actions": z[p + "actions"],
                 "centreline": z[p + "centreline"].astype(np.float64),
                 "vacuum": z[p + "vacuum"].astype(np.float64), "reward": z[p + "reward"],
                 "unstable": bool(unstable), "return": float(ret)}
            r["steps"] = len(r["reward"])
            for k in TERMS:
                r[k] = z[p + k].astype(np.float64)
            recs[s] = r
    return meta, recs


def run_reduced(env_id: str, refs: dict[int, dict], reduced_params: dict | None = None,
                env: Any = None, on_episode: Callable | None = None) -> list[dict]:
    """Replay the reference episodes ``refs`` on the reduced model (``reduced_params``
    changed from the calibrated ones) and return :func:`compare`'s rows."""
    import gymnasium as gym

    import jamgym  # noqa: F401

    own = env is None
    if own:
        env = gym.make(env_id, model="reduced", reduced_params=reduced_params).unwrapped
    rows = []
    try:
        for s, ref in refs.items():
            rec = record_episode(env, s, ref["actions"])
            rows.append(compare(ref, rec))
            if on_episode is not None:
                on_episode(s, rec)
    finally:
        if own:
            env.close()
    return rows


#: ReducedConfig fields the shipped env-path fit adjusts (the sleeve law, shortening,
#: compaction, damping); ``sleeve_EA_jammed`` and ``added_mass`` can be fitted too
#: (:data:`FIT_BOUNDS`; docs/reduced.md says why they are not shipped)
FIT_FIELDS = ("sleeve_EI_vented", "yield_moment_vented", "hardening_ratio",
              "vent_relax_rate", "sleeve_EI_jammed", "stiffness_exponent",
              "yield_moment_jammed", "yield_exponent", "shortening_jammed",
              "shortening_exponent", "compaction", "damping_rate")
#: (vented, jammed) fields whose jammed value is at least the vented one
MONOTONE_PAIRS = (("sleeve_EI_vented", "sleeve_EI_jammed"),
                  ("yield_moment_vented", "yield_moment_jammed"))
#: fit bounds (natural units; of the increment for a pair's jammed member); all but
#: ``hardening_ratio`` and ``compaction`` are fitted in log space
FIT_BOUNDS = {"sleeve_EI_vented": (1e-5, 1.0), "yield_moment_vented": (1e-5, 1.0),
              "hardening_ratio": (1e-3, 0.95), "vent_relax_rate": (1e-2, 1e3),
              "sleeve_EI_jammed": (1e-4, 10.0), "stiffness_exponent": (0.05, 20.0),
              "yield_moment_jammed": (1e-4, 10.0), "yield_exponent": (0.02, 20.0),
              "shortening_jammed": (1e-4, 0.2), "shortening_exponent": (0.05, 20.0),
              "damping_rate": (1e-3, 100.0), "bending_retardation": (1e-7, 0.3),
              "axial_retardation": (1e-6, 0.3), "confinement_EI": (1e-5, 0.1),
              "confinement_moment": (1e-3, 10.0),
              "compaction": (1e-3, 1.0), "mass": (0.02, 1.0),
              "sleeve_EA_jammed": (1.0, 1e5), "added_mass": (1e-3, 0.5)}


def _residuals(env, refs: dict[int, dict], node_stride: int, step_stride: int,
               return_weight: float, statics: dict[float, np.ndarray] | None = None,
               static_weight: float = 1.0, jitter_weight: float = 0.0) -> np.ndarray:
    out = []
    for f, shape in (statics or {}).items():
        d = (static_shape(env, f) - shape)[node_stride - 1::node_stride].ravel()
        out.append(static_weight * np.nan_to_num(d, nan=1.0) / math.sqrt(d.size))
    for s, ref in refs.items():
        rec = record_episode(env, s, ref["actions"])
        a = ref["centreline"][1::step_stride, node_stride - 1::node_stride]
        if len(rec["centreline"]) == len(ref["centreline"]):
            d = np.nan_to_num((rec["centreline"][1::step_stride, node_stride - 1::node_stride]
                               - a).ravel(), nan=1.0)
        else:  # ended early (unstable): a large miss
            d = np.full(a.size, 1.0)
        out.append(d / math.sqrt(d.size))
        out.append([return_weight * (rec["return"] - ref["return"]) / abs(ref["return"])])
        if jitter_weight > 0:  # the log of the jitter ratio (a miss of 2x: 0.69 w)
            j0 = tip_jitter(ref["centreline"])
            j1 = tip_jitter(rec["centreline"])
            out.append([jitter_weight * math.log(max(j1, 1e-12) / max(j0, 1e-12))])
    return np.concatenate(out)


def fit_reduced(env_id: str, refs: dict[int, dict], fields: Sequence[str] = FIT_FIELDS,
                start: dict[str, float] | None = None, node_stride: int = 4,
                step_stride: int = 2, return_weight: float = 0.3,
                statics: dict[float, np.ndarray] | None = None, static_weight: float = 1.0,
                jitter_weight: float = 0.0, max_nfev: int = 400,
                progress: bool = True, log: str | os.PathLike | None = None
                ) -> dict[str, Any]:
    """Fit ``fields`` of the reduced model (from the calibrated values, or ``start``) to
    the DEM records ``refs`` by least squares (scipy ``least_squares``, trust region, in
    log space): residuals are the centreline differences (every ``node_stride``-th free
    node, every ``step_stride``-th step, L, each episode weighted as one) and
    ``return_weight`` times each episode's relative return difference; with ``statics``
    (``{tendon fraction: DEM shape}``, :func:`static_shape`) also the static shapes'
    differences, each weighted as ``static_weight`` episodes; with ``jitter_weight`` > 0
    also that times the log of each episode's :func:`tip_jitter` ratio (the model's over
    the DEM's: its step-to-step jerk, which the distance hardly sees). Returns the fitted
    ``params``, the cost before and after, and the evaluations used. ``log``: a JSON file
    rewritten with the best parameters so far at each improvement."""
    import gymnasium as gym
    from scipy.optimize import least_squares
    from tqdm.auto import tqdm

    import jamgym  # noqa: F401
    from jamgym import SimulationError
    from jamgym.calibrate import calibrated_config

    probe = gym.make(env_id, model="reduced", reduced_params=start or {}).unwrapped
    try:
        base = calibrated_config(dim=probe.config.dim)
    except ValueError:  # no static calibration of this dimension: the env's own start
        base = probe.reduced_config
    probe.close()
    x0 = {f: float(getattr(base, f)) for f in fields}
    x0.update(start or {})
    unknown = set(fields) - set(FIT_BOUNDS)
    if unknown:
        raise ValueError(f"fields {sorted(unknown)} cannot be fitted (valid: "
                         f"{sorted(FIT_BOUNDS)})")
    logf = [f not in ("hardening_ratio", "compaction") for f in fields]
    lo = np.array([math.log(FIT_BOUNDS[f][0]) if lg else FIT_BOUNDS[f][0]
                   for f, lg in zip(fields, logf, strict=True)])
    hi = np.array([math.log(FIT_BOUNDS[f][1]) if lg else FIT_BOUNDS[f][1]
                   for f, lg in zip(fields, logf, strict=True)])

    # a jammed value is fitted as its increment over the vented one (jamming stiffens
    # and strengthens the sleeve: EI_jammed >= EI_vented, M_y jammed >= M_y vented)
    pairs = {j: v for v, j in MONOTONE_PAIRS if v in fields and j in fields}

    def decode(z):
        p = {f: float(math.exp(v) if lg else v)
             for f, v, lg in zip(fields, z, logf, strict=True)}
        for j, v in pairs.items():
            p[j] += p[v]
        return p

    def encode(x):
        x = dict(x)
        for j, v in pairs.items():
            x[j] = x[j] - x[v]
        return np.array([math.log(max(x[f], FIT_BOUNDS[f][0])) if lg else x[f]
                         for f, lg in zip(fields, logf, strict=True)])

    z0 = encode(x0)
    z0 = np.clip(z0, lo + 1e-9, hi - 1e-9)
    bar = tqdm(desc="fit (evaluations)", disable=not progress)
    best = {"cost": math.inf, "params": decode(z0)}

    def fun(z):
        p = decode(z)
        env = gym.make(env_id, model="reduced", reduced_params=p).unwrapped
        try:
            r = _residuals(env, refs, node_stride, step_stride, return_weight, statics,
                           static_weight, jitter_weight)
        except (ValueError, ArithmeticError, SimulationError):
            r = np.full(n_res, 10.0)
        finally:
            env.close()
        c = float(0.5 * r @ r)
        if c < best["cost"]:
            best.update(cost=c, params=p)
            if log is not None:
                Path(log).write_text(json.dumps(best, indent=1))
        bar.update(1)
        bar.set_postfix(cost=f"{best['cost']:.4g}")
        return r

    t0 = time.perf_counter()
    n_res = 0
    r0 = fun(z0)
    n_res = r0.size
    c0 = float(0.5 * r0 @ r0)
    res = least_squares(fun, z0, bounds=(lo, hi), x_scale=1.0, diff_step=1e-3,
                        max_nfev=max_nfev)
    bar.close()
    return {"params": decode(res.x), "start": decode(z0), "cost_start": c0,
            "cost": float(res.cost), "nfev": int(res.nfev), "status": int(res.status),
            "message": str(res.message), "wall_s": time.perf_counter() - t0,
            "fields": list(fields), "seeds": [int(s) for s in refs]}


def plot_episodes(refs: dict[int, dict], others: dict[int, dict], path: str | os.PathLike,
                  label: str = "reduced", seeds: Sequence[int] | None = None) -> Path:
    """PNG: per episode (a row each), the tip's normal and axial position (L) and the
    vacuum against time, DEM against ``others`` (records of the same seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = list(seeds if seeds is not None else refs)[:6]
    fig, axes = plt.subplots(len(seeds), 3, figsize=(12, 2.2 * len(seeds)), squeeze=False,
                             sharex=True)
    for row, s in zip(axes, seeds, strict=True):
        a, b = refs[s], others[s]
        for k, (ax, what) in enumerate(zip(row, ("tip normal / L", "tip axial / L",
                                                   "vacuum"), strict=True)):
            for rec, name, style in ((a, "DEM", "k-"), (b, label, "C1--")):
                y = rec["vacuum"] if k == 2 else rec["centreline"][:, -1, 1 - k]
                ax.plot(np.arange(len(y)), y, style, lw=1.2, label=name)
            ax.set_ylabel(what)
            if k == 0:
                ax.set_title(f"seed {s}: return DEM {a['return']:.2f}, {label} "
                             f"{b['return']:.2f}", fontsize=9, loc="left")
                ax2 = ax.twinx()
                ax2.step(np.arange(len(a["actions"])), a["actions"][:, 1], "C2", lw=0.8,
                         where="post", alpha=0.6)
                ax2.set_ylabel("tendon a", color="C2", fontsize=8)
    axes[0, 0].legend(fontsize=8, loc="upper left")
    for ax in axes[-1]:
        ax.set_xlabel("control step")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


# ------------------------------------------------------------------ the shipped fit
#: the env-path parameters of the reduced model, fitted by ``python -m envs.fidelity fit``
ENV_PARAMS_FILE = Path(__file__).with_name("data") / "reduced_env_2d.json"
#: the 3D env's (``JamSegment3D-v0``)
ENV_PARAMS_FILE_3D = Path(__file__).with_name("data") / "reduced_env_3d.json"
FIT_COMMAND = "python -m envs.fidelity fit"
#: weight of each static shape in the fit, in episodes: the targets are held by tendon
#: feed-forward, so a model that misses them misleads every controller that holds one
STATIC_WEIGHT = 1.0


def env_params(path: str | os.PathLike | None = None, dim: int = 2) -> dict[str, float]:
    """The shipped env-path fit: :class:`jamgym.ReducedConfig` fields that the envs of
    the default segment of ``dim`` (``SegmentConfig()``, ``SegmentConfig(dim=3)``) put
    over the static calibration (:func:`jamgym.calibrate.calibrated_config`); ``{}`` when
    none ships."""
    p = Path(path) if path is not None else (ENV_PARAMS_FILE if dim == 2
                                             else ENV_PARAMS_FILE_3D)
    if not p.exists():
        return {}
    return dict(json.loads(p.read_text())["params"])


#: the 3D env's fit: its fields (the 3D sleeve law, shortening, damping; fewer than the
#: planar fit's, since a 3D reduced episode costs ~10 times more) and its fit seeds
FIT_FIELDS_3D = ("sleeve_EI_vented", "yield_moment_vented", "hardening_ratio",
                 "vent_relax_rate", "sleeve_EI_jammed", "stiffness_exponent",
                 "yield_moment_jammed", "yield_exponent", "shortening_jammed",
                 "damping_rate", "bending_retardation", "axial_retardation",
                 "confinement_EI", "confinement_moment")
FIT_SEEDS_3D = FIT_SEEDS[:10]
#: weight of each 3D fit episode's log jitter ratio (:func:`tip_jitter`): the shipped 3D
#: fit without it left the model's tip jerking about 2-6 times the DEM's from step to
#: step, which made the DEM-tuned PID's derivative term unstable on the model
JITTER_WEIGHT_3D = 0.1


def fit_and_write(out: str | os.PathLike | None = None, max_nfev: int = 40,
                  overwrite: bool = False, progress: bool = True,
                  env_id: str = "JamSegment-v1", start: dict[str, float] | None = None,
                  result: dict[str, Any] | None = None) -> dict[str, Any]:
    """Fit the env-path parameters of ``env_id`` (``JamSegment-v1`` or
    ``JamSegment3D-v0``) on the shipped DEM reference's fit episodes (:data:`FIT_SEEDS`;
    3D: :data:`FIT_SEEDS_3D`, with the env's targets as static shapes), from ``start``
    (default: the shipped fit), measure them on its :data:`TEST_SEEDS` episodes, and
    write both (JSON; default the shipped file of the env's dimension). ``result``: a
    :func:`fit_reduced` result made before (by the same code on the same reference) to
    measure and write instead of fitting."""
    import gymnasium as gym

    from .shipped import _git_commit, machine

    three = env_id == "JamSegment3D-v0"
    if out is None:
        out = ENV_PARAMS_FILE_3D if three else ENV_PARAMS_FILE
    out = _check_out(out, None if overwrite else
                     "pass overwrite=True (--overwrite) to replace it")
    meta, refs = load_reference(env_id=env_id)
    fit_seeds = FIT_SEEDS_3D if three else FIT_SEEDS
    if three:  # the static shapes: the env's targets (the DEM's, shipped) and the first
        # tendon's alone (the reference's)
        dem = gym.make(env_id, model="reduced").unwrapped
        meta["static"] = {**{f"target {j}": target_shape(dem, j)
                             for j in range(len(dem.target_actuations))}, **meta["static"]}
        dem.close()
    if result is None:
        res = fit_reduced(env_id, {s: refs[s] for s in fit_seeds},
                          fields=FIT_FIELDS_3D if three else FIT_FIELDS,
                          start=env_params(dim=3 if three else 2) if start is None
                          else start, max_nfev=max_nfev, statics=meta["static"],
                          static_weight=STATIC_WEIGHT,
                          jitter_weight=JITTER_WEIGHT_3D if three else 0.0,
                          progress=progress)
    else:
        res = dict(result)
    statics, static_rms = {}, {}
    if meta["static"]:
        st_env = gym.make(env_id, model="reduced", reduced_params=res["params"]).unwrapped
        for f, dem in meta["static"].items():
            red = static_shape(st_env, f)
            statics[str(f)] = {"dem": dem[-1].tolist(), "reduced": red[-1].tolist()}
            static_rms[str(f)] = float(np.sqrt(((dem - red) ** 2).sum(axis=1).mean()))
        st_env.close()
    test = run_reduced(env_id, {s: refs[s] for s in TEST_SEEDS if s in refs},
                       reduced_params=res["params"])
    fit_rows = run_reduced(env_id, {s: refs[s] for s in fit_seeds},
                           reduced_params=res["params"])
    doc = {"schema": 1, "env_id": env_id,
           "command": FIT_COMMAND + (" --env JamSegment3D-v0" if three else ""),
           "code_commit": _git_commit(), "machine": machine(),
           "date": time.strftime("%Y-%m-%d"), "reference": reference_path(env_id).name,
           "reference_commit": meta["code_commit"], "params": res["params"],
           "fit": {k: v for k, v in res.items() if k != "params"},
           "agreement_test": summarize(test), "agreement_fit": summarize(fit_rows),
           "static_tip": statics, "static_rms": static_rms, "test_episodes": test}
    if three:  # the static calibration alone, on the same test episodes
        from jamgym.calibrate import calibrated_config

        base = calibrated_config(dim=3)
        alone = run_reduced(env_id, {s: refs[s] for s in TEST_SEEDS if s in refs},
                            reduced_params={f: getattr(base, f) for f in res["params"]})
        doc["agreement_test_static"] = summarize(alone)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def _main(argv: Sequence[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m envs.fidelity",
                                description="DEM reference episodes for the reduced model")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="record the DEM reference (test and fit seeds)")
    r.add_argument("--env", default="JamSegment-v1")
    r.add_argument("--workers", type=int, default=1)
    r.add_argument("--out", default=None, help="default: the shipped file")
    c = sub.add_parser("compare", help="replay the reference on the reduced model")
    c.add_argument("--env", default="JamSegment-v1")
    c.add_argument("--reference", default=None)
    c.add_argument("--seeds", choices=("test", "fit", "all"), default="test")
    f = sub.add_parser("fit", help="fit the env-path parameters on the fit seeds")
    f.add_argument("--env", default="JamSegment-v1",
                   choices=("JamSegment-v1", "JamSegment3D-v0"))
    f.add_argument("--out", default=None, help="default: the shipped file")
    f.add_argument("--max-nfev", type=int, default=40)
    f.add_argument("--overwrite", action="store_true")
    a = p.parse_args(argv)
    if a.cmd == "fit":
        doc = fit_and_write(a.out, a.max_nfev, a.overwrite, env_id=a.env)
        print(json.dumps({"params": doc["params"], "test": doc["agreement_test"]}, indent=1))
        return 0
    if a.cmd == "record":
        out = a.out or reference_path(a.env)
        # 3D: the first tendon alone (the targets pull along their own directions)
        statics = STATIC_FRACTIONS_3D if a.env == "JamSegment3D-v0" else STATIC_FRACTIONS
        print(record_dem_reference(a.env, TEST_SEEDS + FIT_SEEDS, out, workers=a.workers,
                                   statics=statics))
        return 0
    _, refs = load_reference(a.reference, a.env)
    want = {"test": TEST_SEEDS, "fit": FIT_SEEDS, "all": tuple(refs)}[a.seeds]
    rows = run_reduced(a.env, {s: refs[s] for s in want if s in refs})
    for row in rows:
        print(json.dumps(row))
    print(json.dumps(summarize(rows), indent=1))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m envs.fidelity``: a refused output is an error message (exit 2)."""
    import sys

    try:
        return _main(argv)
    except (FileExistsError, PermissionError, FileNotFoundError) as err:
        print(f"python -m envs.fidelity: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
