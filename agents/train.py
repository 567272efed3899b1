"""``jamgym train ppo``: Stable-Baselines3 PPO on the batched ``JamSegment-v0`` (or
``JamSegment3D-v0``, ``--env``) vector env.

The training env is :func:`envs.vector.make_vector_env` (``SAME_STEP`` autoreset) seen
through :class:`agents.sb3_vec.GymVecEnvAdapter`, wrapped in ``VecMonitor`` and
``VecNormalize``. Hyperparameters come from ``agents/ppo.yaml`` (:func:`resolve_hyperparams`).

A run directory holds:

====================================  ==================================================
``config.yaml``                       resolved run: env id, timesteps, seed, env kwargs,
                                      hyperparameters, evaluation seeds, versions
``command.txt``                       the command line (one line per start or resume)
``checkpoints/model_{T}_steps.zip``   model, ``vecnormalize_{T}_steps.pkl`` (statistics)
                                      and ``state_{T}_steps.json`` every
                                      ``checkpoint_freq`` steps, at the end and on an
                                      interrupt (Ctrl-C: :class:`TrainInterrupted`)
``evaluations.csv`` / ``.npz``        periodic evaluations on held-out seeds
``episodes.csv``                      training episodes (timesteps, return, length)
``best_model.zip``                    best evaluated model, ``best_vecnormalize.pkl``,
                                      ``best.json``
``last_model.zip``, ``vecnormalize.pkl``  the final model and statistics
``learning_curve.png``                evaluation mean +- std and training returns
``logs/``                             SB3's progress CSV (and TensorBoard events when
                                      tensorboard is installed)
====================================  ==================================================

With the hyperparameter ``residual`` (``JamSegment-v0``'s default: ``pid``; ``--residual``
on the command line, ``none`` to turn it off) the policy is residual
(:mod:`agents.residual`): :class:`agents.residual.ResidualVecEnv` sits between the adapter
and ``VecMonitor``, the env gets the controller's action plus ``residual_scale`` times the
policy's, and :func:`load_policy` returns an :class:`agents.residual.ResidualPolicy` that
applies the same rule in ``jamgym evaluate``.

Evaluations and checkpoints happen at rollout boundaries (after a PPO update), at the
first boundary at or after each multiple of their frequency, so that a checkpoint is an
exact point to resume from. Training seeds are ``seed + i`` for env ``i`` (``seed`` in
``[0, 10000 - n_envs]``); evaluation episode ``i`` starts from seed ``10000 + i`` (the same
episodes at every evaluation); a resumed run reseeds its envs with
``2**32 * (seed + 1) + T + i`` (``T``: the checkpoint's step), disjoint from both.

torch and Stable-Baselines3 are imported only inside the functions that use them.
"""

from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import functools
import importlib.util
import inspect
import json
import math
import os
import pickle
import shlex
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["train", "load_policy", "resolve_hyperparams", "PolicyPredictor", "TrainConfigError",
           "TrainInterrupted",
           "run_config", "env_kwargs_of", "plot_learning_curve", "ENV_ID", "EVAL_SEED_BASE",
           "HYPERPARAMS_FILE", "add_parser", "parse_env_kwargs", "ENV_IDS", "PHYSICS",
           "with_physics", "physics_of"]

#: the default env id
ENV_ID = "JamSegment-v0"
#: the env ids that train (each with its section in agents/ppo.yaml); a copy of
#: envs.vector.ENV_IDS (tested), so that importing this module loads no env
ENV_IDS = ("JamSegment-v0", "JamSegment-v1", "JamSegment3D-v0")
#: evaluation episode ``i`` is reset with seed ``EVAL_SEED_BASE + i``
EVAL_SEED_BASE = 10_000
#: the physics of ``--physics`` (the planar env's ``model`` argument; a copy of
#: ``envs.jam_segment.MODELS``, without importing the envs)
PHYSICS = ("dem", "reduced")
#: the env ids that take ``model="reduced"``
REDUCED_ENV_IDS = ("JamSegment-v0", "JamSegment-v1", "JamSegment3D-v0")
#: the second key of the per-episode noise streams of a stochastic ``jamgym evaluate``
#: (:meth:`PolicyPredictor.seed_episodes`), apart from the env's own seeding
NOISE_STREAM = 0x5EED
#: hyperparameters added after runs were saved without them, with the value that keeps
#: such a run's behaviour when it is resumed
_ADDED_KEYS: dict[str, Any] = {"eval_deterministic": True, "eval_expected": False,
                               "value_warmup_steps": 0}
#: resumed runs reseed their envs above this (disjoint from training and evaluation seeds)
RESUME_SEED_BASE = 2**32
#: the most envs an evaluation steps at once (more episodes run several per env)
MAX_EVAL_ENVS = 16
HYPERPARAMS_FILE = Path(__file__).with_name("ppo.yaml")

_CONFIG = "config.yaml"
_CHECKPOINTS = "checkpoints"
_EVAL_FIELDS = ["timesteps", "mean_return", "std_return", "min_return", "max_return",
                "mean_length", "n_episodes", "wall_time_s", "returns", "lengths"]
_EPISODE_FIELDS = ["timesteps", "return", "length"]


class TrainConfigError(ValueError):
    """Bad input to :func:`train` (the message names the field, the value and the range)."""


class TrainInterrupted(KeyboardInterrupt):
    """:func:`train` was interrupted (Ctrl-C). ``run_dir``: the run directory; ``step``:
    the step of its last checkpoint (the interrupt saves one), ``None`` if it has none;
    the message says how to go on."""

    def __init__(self, run_dir: Path, step: int | None) -> None:
        self.run_dir, self.step = Path(run_dir), step
        if step is not None:
            msg = (f"interrupted; checkpoint at {step} steps in {run_dir}: continue with "
                   f"--resume {run_dir}")
        elif (self.run_dir / _CONFIG).is_file():
            msg = (f"interrupted before the first checkpoint of {run_dir}: nothing to resume; "
                   f"delete {run_dir} and start the run again, or choose another --out")
        else:
            msg = "interrupted before the run started: nothing was saved; start it again"
        super().__init__(msg)


# ====================================================================== hyperparameters
def _check_bool(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be true or false, got {value!r}")
    return bool(value)


def _check_layers(name: str, value: Any) -> list[int]:
    from jamgym._checks import check_int

    if not isinstance(value, (list, tuple)):
        raise TypeError(f"{name} must be a list of layer sizes, got {value!r}")
    return [check_int(f"{name}[{i}]", v, 1, None) for i, v in enumerate(value)]


def _check_net_arch(name: str, value: Any) -> Any:
    if isinstance(value, Mapping):
        unknown = set(value) - {"pi", "vf"}
        if unknown or not value:
            raise ValueError(f"{name} keys {sorted(map(str, unknown))} are not valid "
                             "(valid: 'pi', 'vf')")
        return {k: _check_layers(f"{name}.{k}", v) for k, v in value.items()}
    return _check_layers(name, value)


def _check_learning_rate(name: str, value: Any) -> float | str:
    from jamgym._checks import check_real

    if isinstance(value, str):
        if value.startswith("lin_"):
            try:
                x = float(value[4:])
            except ValueError:
                x = math.nan
            if math.isfinite(x) and x > 0:
                return value
        raise ValueError(f"{name}={value!r} is not valid: a number in (0, inf) or "
                         "'lin_<number>' (linear decay to 0)")
    return check_real(name, value, 0.0, None, lo_open=True)


_ACTIVATIONS = ("tanh", "relu", "elu", "leaky_relu")


def _controller_names() -> tuple[str, ...]:
    from agents.controllers import CONTROLLERS

    return tuple(CONTROLLERS)


def _check_params(name: str, value: Any) -> dict[str, Any]:
    """A mapping of controller keyword arguments (checked by the controller itself)."""
    if value is None:
        return {}
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise TypeError(f"{name} must be a mapping of controller arguments, got {value!r}")
    return dict(value)


def _spec() -> dict[str, Any]:
    """Validator of every hyperparameter key (nested dicts for the dict-valued keys)."""
    from jamgym._checks import check_choice, check_int, check_real

    def integer(lo: int, hi: int | None = None):
        return lambda n, v: check_int(n, v, lo, hi)

    def real(lo: float | None, hi: float | None = None, lo_open: bool = False):
        return lambda n, v: check_real(n, v, lo, hi, lo_open=lo_open)

    def choice(*options: str):
        return lambda n, v: check_choice(n, v, options)

    def optional(check):
        return lambda n, v: None if v is None else check(n, v)

    return {
        "n_timesteps": integer(1),
        "n_envs": integer(1),
        "policy": choice("MlpPolicy"),
        "n_steps": integer(1),
        "batch_size": integer(2),
        "n_epochs": integer(1),
        "gamma": real(0.0, 1.0),
        "gae_lambda": real(0.0, 1.0),
        "learning_rate": _check_learning_rate,
        "ent_coef": real(0.0),
        "vf_coef": real(0.0),
        "clip_range": real(0.0, None, lo_open=True),
        "max_grad_norm": real(0.0, None, lo_open=True),
        "target_kl": optional(real(0.0, None, lo_open=True)),
        "normalize_advantage": _check_bool,
        "rescale_actions": _check_bool,
        "device": choice("cpu", "auto", "cuda"),
        "policy_kwargs": {
            "net_arch": _check_net_arch,
            "activation_fn": choice(*_ACTIVATIONS),
            "log_std_init": real(None),
            "ortho_init": _check_bool,
        },
        "normalize": {
            "norm_obs": _check_bool,
            "norm_reward": _check_bool,
            "clip_obs": real(0.0, None, lo_open=True),
            "clip_reward": real(0.0, None, lo_open=True),
        },
        "eval_freq": integer(0),
        "eval_episodes": integer(1),
        "checkpoint_freq": integer(0),
        "residual": optional(choice(*_controller_names())),
        "residual_scale": real(0.0, 1.0, lo_open=True),
        "residual_params": _check_params,
        "eval_deterministic": _check_bool,
        "eval_expected": _check_bool,
        "value_warmup_steps": integer(0),
    }


def _merge(base: dict[str, Any], over: Mapping[str, Any], where: str) -> dict[str, Any]:
    """``base`` updated by ``over``; dict-valued keys merge one level (unknown keys raise)."""
    spec = _spec()
    out = copy.deepcopy(base)
    if not isinstance(over, Mapping):
        raise TypeError(f"{where} must be a mapping of hyperparameters, got {over!r}")
    for key, value in over.items():
        if key not in spec:
            raise ValueError(f"unknown hyperparameter {key!r} in {where} (valid: "
                             f"{', '.join(sorted(spec))})")
        if isinstance(spec[key], dict):
            if not isinstance(value, Mapping):
                raise TypeError(f"{key} in {where} must be a mapping, got {value!r}")
            sub = dict(out.get(key) or {})
            for k, v in value.items():
                if k not in spec[key]:
                    raise ValueError(f"unknown hyperparameter {key}.{k!s} in {where} (valid: "
                                     f"{', '.join(sorted(spec[key]))})")
                sub[k] = copy.deepcopy(v)
            out[key] = sub
        else:
            out[key] = copy.deepcopy(value)
    return out


def _validate(hp: dict[str, Any]) -> dict[str, Any]:
    """Check every key of a complete hyperparameter set; returns it normalised."""
    spec = _spec()
    missing = [k for k in spec if k not in hp]
    if missing:
        raise ValueError(f"hyperparameters {missing} are missing (the 'default' section of "
                         f"{HYPERPARAMS_FILE.name} defines every key)")
    out: dict[str, Any] = {}
    for key, check in spec.items():
        if isinstance(check, dict):
            sub = hp[key] or {}
            out[key] = {k: check[k](f"{key}.{k}", sub[k]) for k in check if k in sub}
        else:
            out[key] = check(key, hp[key])
    rollout = out["n_steps"] * out["n_envs"]
    if rollout < 2:
        raise ValueError(f"n_steps * n_envs = {rollout} is outside the valid range [2, inf)")
    if out["batch_size"] > rollout:
        raise ValueError(f"batch_size={out['batch_size']} is outside the valid range "
                         f"[2, n_steps * n_envs = {rollout}]")
    if out["eval_expected"] and not out["eval_deterministic"]:
        raise ValueError("eval_expected=True acts deterministically (the mean of the clipped "
                         "Gaussian): it needs eval_deterministic=True, got False")
    return out


def _load_yaml(path: str | os.PathLike) -> Any:
    try:
        import yaml
    except ImportError:  # pragma: no cover - pyyaml is a dependency of the train extra
        raise ImportError("reading hyperparameters needs PyYAML: pip install pyyaml") from None
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"hyperparameter file {str(p)!r} does not exist")
    with p.open() as f:
        return yaml.safe_load(f)


def _sections(data: Any, env_id: str, where: str) -> dict[str, Any]:
    """A keyed file's ``default`` then ``env_id`` sections merged, or a flat mapping."""
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise TypeError(f"{where} must be a mapping, got {type(data).__name__}")
    if "default" in data or any(k in data for k in ENV_IDS):
        extra = set(data) - {"default", *ENV_IDS}
        if extra:
            raise ValueError(f"{where}: sections {sorted(map(str, extra))} are not valid "
                             f"(valid: 'default', {', '.join(map(repr, ENV_IDS))})")
        out = _merge({}, data.get("default") or {}, f"{where} [default]")
        return _merge(out, data.get(env_id) or {}, f"{where} [{env_id}]")
    return _merge({}, data, where)


def resolve_hyperparams(overrides: Mapping[str, Any] | str | os.PathLike | None = None,
                        env_id: str = ENV_ID, **extra: Any) -> dict[str, Any]:
    """The validated hyperparameters for ``env_id``: ``agents/ppo.yaml``'s ``default``
    section, its ``env_id`` section, then ``overrides`` (a mapping or a YAML file, either
    keyed by ``default`` / ``env_id`` or flat), then the keyword arguments that are not
    ``None`` (e.g. ``n_envs=8``)."""
    base = _load_yaml(HYPERPARAMS_FILE)
    if not isinstance(base, Mapping) or "default" not in base:
        raise ValueError(f"{HYPERPARAMS_FILE} must have a 'default' section")
    hp = _merge({}, base["default"], f"{HYPERPARAMS_FILE.name} [default]")
    hp = _merge(hp, base.get(env_id) or {}, f"{HYPERPARAMS_FILE.name} [{env_id}]")
    if overrides is not None:
        if isinstance(overrides, (str, os.PathLike)):
            hp = _merge(hp, _sections(_load_yaml(overrides), env_id, str(overrides)),
                        str(overrides))
        else:
            hp = _merge(hp, _sections(overrides, env_id, "hyperparams"), "hyperparams")
    hp = _merge(hp, {k: v for k, v in extra.items() if v is not None}, "arguments")
    return _validate(hp)


def _ppo_kwargs(hp: dict[str, Any]) -> dict[str, Any]:
    """SB3 ``PPO(...)`` keyword arguments of a resolved hyperparameter set."""
    import torch as th
    from stable_baselines3.common.utils import LinearSchedule

    lr = hp["learning_rate"]
    if isinstance(lr, str):
        lr = LinearSchedule(float(lr[4:]), 0.0, 1.0)
    pk = dict(hp["policy_kwargs"])
    if "activation_fn" in pk:
        pk["activation_fn"] = {"tanh": th.nn.Tanh, "relu": th.nn.ReLU, "elu": th.nn.ELU,
                               "leaky_relu": th.nn.LeakyReLU}[pk["activation_fn"]]
    if isinstance(pk.get("net_arch"), dict):
        pk["net_arch"] = dict(pk["net_arch"])
    keys = ("n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "ent_coef", "vf_coef",
            "clip_range", "max_grad_norm", "target_kl", "normalize_advantage", "device")
    return {"policy": hp["policy"], "learning_rate": lr, "policy_kwargs": pk,
            **{k: hp[k] for k in keys}}


# ====================================================================== env kwargs
def _check_env_id(env_id: Any) -> str:
    if env_id not in ENV_IDS:
        raise ValueError(f"env_id={env_id!r} is not one of {', '.join(map(repr, ENV_IDS))}")
    return env_id


def _env_class(env_id: str) -> type:
    if _check_env_id(env_id) == "JamSegment3D-v0":
        from envs.jam_segment3d import JamSegment3DEnv

        return JamSegment3DEnv
    from envs.jam_segment import JamSegmentEnv

    return JamSegmentEnv


def _env_parameters(env_id: str = ENV_ID) -> dict[str, inspect.Parameter]:
    params = inspect.signature(_env_class(env_id).__init__).parameters
    return {k: p for k, p in params.items() if k != "self"}


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value


def _normalise_env_kwargs(env_kwargs: Mapping[str, Any] | str | None,
                          env_id: str = ENV_ID) -> dict[str, Any]:
    """Env kwargs (a mapping or a JSON object string) in plain JSON/YAML form; a
    ``SegmentConfig`` becomes the dict of its fields."""
    if env_kwargs is None:
        return {}
    if isinstance(env_kwargs, str):
        try:
            env_kwargs = json.loads(env_kwargs)
        except json.JSONDecodeError as err:
            raise ValueError(f"env_kwargs={env_kwargs!r} is not valid JSON: {err}") from None
    if not isinstance(env_kwargs, Mapping):
        raise TypeError(f"env_kwargs must be a JSON object / mapping, got {env_kwargs!r}")
    valid = _env_parameters(env_id)
    out: dict[str, Any] = {}
    for key, value in env_kwargs.items():
        if key not in valid:
            raise ValueError(f"env_kwargs key {key!r} is not a {env_id} argument "
                             f"(valid: {', '.join(valid)})")
        if key == "config" and dataclasses.is_dataclass(value):
            value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)
                     if f.init}
        out[key] = _jsonable(value)
    return out


def _make_env_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """Plain env kwargs -> the env's arguments (``config`` dict -> ``SegmentConfig``)."""
    from jamgym import SegmentConfig

    def tuples(v: Any) -> Any:
        return tuple(tuples(x) for x in v) if isinstance(v, list) else v

    out = {k: tuples(v) for k, v in env_kwargs.items()}
    cfg = out.get("config")
    if isinstance(cfg, Mapping):
        names = {f.name for f in dataclasses.fields(SegmentConfig) if f.init}
        unknown = set(cfg) - names
        if unknown:
            raise ValueError(f"env_kwargs config keys {sorted(unknown)} are not SegmentConfig "
                             f"fields (valid: {', '.join(sorted(names))})")
        out["config"] = SegmentConfig(**cfg)
    elif cfg is not None:
        raise TypeError(f"env_kwargs config must be a mapping of SegmentConfig fields, "
                        f"got {cfg!r}")
    return out


def parse_env_kwargs(env_kwargs: Mapping[str, Any] | str | None,
                     env_id: str = ENV_ID) -> dict[str, Any]:
    """``env_id`` arguments (default ``JamSegment-v0``) from a mapping or a JSON object
    string (as the command lines take them: ``config`` as a dict of ``SegmentConfig``
    fields, lists as tuples), checked against the env's parameters; ready for
    ``gymnasium.make``."""
    return _make_env_kwargs(_normalise_env_kwargs(env_kwargs, env_id))


# ====================================================================== run files
def _read_csv(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _write_csv(path: Path, fields: list[str], rows: list[dict[str, Any]]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def _append_csv(path: Path, fields: list[str], row: dict[str, Any]) -> None:
    new = not path.is_file()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        if new:
            w.writeheader()
        w.writerow(row)


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


def _write_eval_npz(run_dir: Path, rows: list[dict[str, Any]]) -> None:
    """SB3's ``evaluations.npz`` layout: ``timesteps`` (n,), ``results`` and
    ``ep_lengths`` (n, episodes)."""
    ts = np.array([int(r["timesteps"]) for r in rows], dtype=np.int64)
    res = [np.array(str(r["returns"]).split(), dtype=float) for r in rows]
    lens = [np.array(str(r["lengths"]).split(), dtype=float).astype(np.int64) for r in rows]
    width = max((len(r) for r in res), default=0)

    def pad(a: list[np.ndarray], fill: float) -> np.ndarray:
        out = np.full((len(a), width), fill)
        for i, x in enumerate(a):
            out[i, :len(x)] = x
        return out

    np.savez(run_dir / "evaluations.npz", timesteps=ts, results=pad(res, np.nan),
             ep_lengths=pad(lens, 0).astype(np.int64))


def _checkpoints(run_dir: Path) -> list[tuple[int, Path]]:
    """Complete checkpoints (state JSON, model and statistics), by step."""
    out = []
    for p in (run_dir / _CHECKPOINTS).glob("state_*_steps.json"):
        try:
            t = int(p.name[len("state_"):-len("_steps.json")])
        except ValueError:
            continue
        if _ckpt_model(run_dir, t).is_file() and _ckpt_stats(run_dir, t).is_file():
            out.append((t, p))
    return sorted(out)


def _ckpt_model(run_dir: Path, t: int) -> Path:
    return run_dir / _CHECKPOINTS / f"model_{t}_steps.zip"


def _ckpt_stats(run_dir: Path, t: int) -> Path:
    return run_dir / _CHECKPOINTS / f"vecnormalize_{t}_steps.pkl"


def plot_learning_curve(run_dir: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Write ``learning_curve.png``: evaluation mean return +- std against timesteps, and
    the training episode returns (points and a running mean)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    run = Path(run_dir)
    evals = _read_csv(run / "evaluations.csv")
    eps = _read_csv(run / "episodes.csv")
    fig = Figure(figsize=(7, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    if eps:
        t = np.array([float(r["timesteps"]) for r in eps])
        r = np.array([float(r["return"]) for r in eps])
        ax.plot(t, r, ".", color="0.6", ms=3, label="training episodes")
        k = max(1, min(20, len(r) // 5))
        if len(r) >= k > 1:
            mean = np.convolve(r, np.ones(k) / k, mode="valid")
            ax.plot(t[k - 1:], mean, "-", color="0.35", lw=1.2,
                    label=f"training, running mean of {k}")
    if evals:
        t = np.array([float(r["timesteps"]) for r in evals])
        m = np.array([float(r["mean_return"]) for r in evals])
        s = np.array([float(r["std_return"]) for r in evals])
        ax.fill_between(t, m - s, m + s, color="tab:blue", alpha=0.25, lw=0)
        ax.plot(t, m, "o-", color="tab:blue", ms=4,
                label=f"evaluation mean +- std ({evals[-1]['n_episodes']} held-out episodes)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return")
    title = run.name
    cfg = run / _CONFIG
    if cfg.is_file():
        try:
            c = _load_yaml(cfg)
            phys = " (reduced-order physics)" if c.get("physics") == "reduced" else ""
            title = f"PPO on {c['env_id']}{phys}, seed {c['seed']} ({run.name})"
        except Exception:  # noqa: BLE001 - the plot must not fail on a damaged config
            pass
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    if evals or eps:
        ax.legend(fontsize=8, loc="lower right")
    else:
        ax.text(0.5, 0.5, "no episode finished yet", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    path = Path(out) if out is not None else run / "learning_curve.png"
    fig.savefig(path)
    return path


def with_physics(env_kwargs: Mapping[str, Any], physics: str | None,
                 env_id: str = ENV_ID) -> dict[str, Any]:
    """``env_kwargs`` with the env's ``model`` argument set to ``physics`` (``"dem"`` or
    ``"reduced"``; None: unchanged). Refuses ``"reduced"`` for an env without it and a
    ``model`` in ``env_kwargs`` that says otherwise."""
    out = dict(env_kwargs)
    if physics is None:
        return out
    from jamgym._checks import check_choice

    check_choice("physics", physics, PHYSICS)
    if physics != "dem" and env_id not in REDUCED_ENV_IDS:
        raise ValueError(f"physics={physics!r}: the reduced-order model is only for "
                         f"{', '.join(REDUCED_ENV_IDS)} (not {env_id})")
    given = out.get("model")
    if given is not None and given != physics:
        raise ValueError(f"physics={physics!r} contradicts env_kwargs model={given!r}: give "
                         "one of them")
    if env_id in REDUCED_ENV_IDS:
        out["model"] = physics
    return out


def physics_of(env_kwargs: Mapping[str, Any] | None) -> str:
    """The physics (``"dem"`` or ``"reduced"``) that env arguments select."""
    return str((env_kwargs or {}).get("model") or "dem")


# ====================================================================== the plan
@dataclasses.dataclass
class _Plan:
    run_dir: Path
    timesteps: int
    seed: int
    env_kwargs: dict[str, Any]
    hp: dict[str, Any]
    resume_step: int | None = None  # checkpoint step when resuming
    env_id: str = ENV_ID
    config: dict[str, Any] = dataclasses.field(default_factory=dict)
    init_from: tuple[Path, Path] | None = None  # (model .zip, VecNormalize .pkl) to start from


def _versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    import jamgym

    return {"python": sys.version.split()[0], "jamgym": str(jamgym.__version__),
            "stable_baselines3": str(stable_baselines3.__version__),
            "torch": str(torch.__version__), "gymnasium": str(gymnasium.__version__),
            "numpy": str(np.__version__)}


#: hyperparameters that fix what a policy means: a run may start from another run's policy
#: (``init_from``) only when these are the same
_POLICY_KEYS = ("policy", "policy_kwargs", "rescale_actions", "residual", "residual_scale",
                "residual_params", "normalize")


def _init_source(init_from: str | os.PathLike, env_id: str, hp: dict[str, Any]
                 ) -> tuple[Path, Path]:
    """The model and normalisation files that :func:`load_policy` would load from the run
    (or shipped model) ``init_from``, to start a new run from, checked against it."""
    src = Path(init_from)
    cfg = run_config(src) if src.is_dir() else None
    if not isinstance(cfg, Mapping) or not isinstance(cfg.get("hyperparams"), Mapping):
        raise FileNotFoundError(f"init_from={str(src)!r} is not a run directory or shipped "
                                f"model (no {_CONFIG} with hyperparams)")
    model = _model_file(src)
    stats = _stats_for(model)
    if cfg.get("env_id") != env_id:
        raise ValueError(f"init_from={str(src)!r} was trained on {cfg.get('env_id')!r}, "
                         f"not {env_id!r}: its policy does not fit")
    theirs = _validate({**_ADDED_KEYS, **cfg["hyperparams"]})
    differ = [k for k in _POLICY_KEYS if theirs.get(k) != hp.get(k)]
    if differ:
        raise ValueError(f"init_from={str(src)!r}: its {', '.join(differ)} differ from this "
                         "run's (" + "; ".join(f"{k}: {theirs.get(k)!r} there, {hp.get(k)!r} "
                                               "here" for k in differ)
                         + "): the policy would mean something else")
    return model, stats


def _plan_new(timesteps, n_envs, seed, out_dir, env_kwargs, hyperparams, eval_freq,
              eval_episodes, checkpoint_freq, env_id=ENV_ID, residual=None,
              physics=None, init_from=None) -> _Plan:
    from jamgym._checks import check_int

    env_id = _check_env_id(env_id)
    if timesteps is not None:
        check_int("timesteps", timesteps, 1, None)
    hp = resolve_hyperparams(hyperparams, env_id=env_id, n_envs=n_envs, eval_freq=eval_freq,
                             eval_episodes=eval_episodes, checkpoint_freq=checkpoint_freq,
                             n_timesteps=timesteps)
    if residual is not None:  # "none": a plain policy (the YAML's residual overridden)
        hp = _validate(_merge(hp, {"residual": None if residual == "none" else residual},
                              "arguments"))
    try:
        seed = check_int("seed", 0 if seed is None else seed, 0, EVAL_SEED_BASE - hp["n_envs"])
    except ValueError as err:
        raise ValueError(f"{err}: the training seeds seed + i (i < n_envs={hp['n_envs']}) "
                         f"stay below the held-out evaluation seeds {EVAL_SEED_BASE} + i") \
            from None
    kw = with_physics(_normalise_env_kwargs(env_kwargs, env_id), physics, env_id)
    _make_env_kwargs(kw)  # checks the config fields early
    source = None if init_from is None else _init_source(init_from, env_id, hp)
    if out_dir is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out_dir = Path("out") / "runs" / f"ppo_{env_id}_seed{seed}_{stamp}"
    run = Path(out_dir)
    if (run / _CONFIG).exists():
        if _checkpoints(run):
            raise ValueError(f"out_dir={str(run)!r} already holds a run ({_CONFIG}): resume "
                             f"it with --resume {run}, or choose another --out")
        raise ValueError(f"out_dir={str(run)!r} already holds a run ({_CONFIG}) that stopped "
                         "before its first checkpoint: nothing to resume; delete it to start "
                         "again there, or choose another --out")
    if run.exists() and (not run.is_dir() or any(run.iterdir())):
        raise ValueError(f"out_dir={str(run)!r} exists and is not an empty directory")
    from agents._cliutil import prepare_out

    prepare_out(run, flag="out_dir")  # writable, before any env is built
    return _Plan(run_dir=run, timesteps=hp["n_timesteps"], seed=seed, env_kwargs=kw, hp=hp,
                 env_id=env_id, init_from=source)


def _plan_resume(resume, timesteps, given: dict[str, Any]) -> _Plan:
    from jamgym._checks import check_int

    fixed = [k for k, v in given.items() if v is not None]
    if fixed:
        raise ValueError(f"{', '.join(fixed)} cannot be given with resume: a resumed run keeps "
                         f"the settings of its {_CONFIG} (only timesteps may be changed)")
    run = Path(resume)
    if not (run / _CONFIG).is_file():
        raise FileNotFoundError(f"resume={str(run)!r} is not a run directory (no {_CONFIG})")
    cfg = _load_yaml(run / _CONFIG)
    if not isinstance(cfg, Mapping) or not isinstance(cfg.get("hyperparams"), Mapping) \
            or "timesteps" not in cfg or "seed" not in cfg:
        raise ValueError(f"resume={str(run)!r}: {_CONFIG} is not a run's config (it needs "
                         "hyperparams, timesteps and seed)")
    ckpts = _checkpoints(run)
    if not ckpts:
        raise ValueError(f"resume={str(run)!r} has no checkpoint in {run / _CHECKPOINTS} "
                         "(one is written every checkpoint_freq steps and on an interrupt): "
                         f"nothing to resume from; delete {run} and start the run again "
                         "there, or start a new run with another --out")
    from agents._cliutil import prepare_out

    prepare_out(run, flag="resume")  # writable, before any env is built
    step = ckpts[-1][0]
    # keys added since the run began take the values that keep its old behaviour
    hp = _validate({**_ADDED_KEYS, **cfg["hyperparams"]})
    target = int(cfg["timesteps"])
    if timesteps is not None:
        target = check_int("timesteps", timesteps, step + 1, None)
    env_id = _check_env_id(cfg.get("env_id", ENV_ID))
    kw = _normalise_env_kwargs(cfg.get("env_kwargs") or {}, env_id)
    return _Plan(run_dir=run, timesteps=target, seed=int(cfg["seed"]), env_kwargs=kw, hp=hp,
                 resume_step=step, config=cfg, env_id=env_id)


# ====================================================================== callbacks
#: the parameters of SB3's ``ActorCriticPolicy`` that belong to the value function (not
#: frozen by the value warm-up); every other one (the actor's layers, ``action_net``,
#: ``log_std``) is
_VALUE_PARAMS = ("mlp_extractor.value_net.", "value_net.", "vf_features_extractor.")


@functools.cache
def _run_callback_class() -> type:
    """The training callback (defined lazily: it subclasses SB3's ``BaseCallback``)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.evaluation import evaluate_policy

    class RunCallback(BaseCallback):
        """Evaluations, checkpoints, best model, episode log and progress bar of a run."""

        def __init__(self, plan: _Plan, eval_env, progress: bool, verbose: int) -> None:
            super().__init__(verbose)
            self.plan = plan
            self.run = plan.run_dir
            self.eval_env = eval_env
            self.progress = progress
            self.bar = None
            evals = _read_csv(self.run / "evaluations.csv")
            self.last_eval = max((int(r["timesteps"]) for r in evals), default=None)
            ckpts = _checkpoints(self.run)
            self.last_ckpt = ckpts[-1][0] if ckpts else None
            best = self.run / "best.json"
            self.best = json.loads(best.read_text())["mean_return"] if best.is_file() \
                else -math.inf
            self.t0 = time.time()
            self.bar_at = 0

        @staticmethod
        def _due(t: int, last: int | None, freq: int) -> bool:
            if freq <= 0:
                return False
            return t // freq > (-1 if last is None else last // freq)

        # -------------------------------------------------------------- SB3 hooks
        def _on_training_start(self) -> None:
            if self.progress:
                from tqdm import tqdm

                self.bar_at = self.num_timesteps
                self.bar = tqdm(total=self.plan.timesteps, initial=self.num_timesteps,
                                unit="step", desc="PPO", dynamic_ncols=True)

        def _on_rollout_start(self) -> None:
            t = self.num_timesteps
            if self.eval_env is not None and self._due(t, self.last_eval,
                                                       self.plan.hp["eval_freq"]):
                self.evaluate()
            if self._due(t, self.last_ckpt or 0, self.plan.hp["checkpoint_freq"]):
                self.checkpoint()

        def _on_rollout_end(self) -> None:
            # value warm-up: the update after this rollout trains the value function only
            freeze = self.num_timesteps <= self.plan.hp["value_warmup_steps"]
            for name, p in self.model.policy.named_parameters():
                if not name.startswith(_VALUE_PARAMS):
                    p.requires_grad_(not freeze)

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                ep = info.get("episode")
                if ep is not None:
                    _append_csv(self.run / "episodes.csv", _EPISODE_FIELDS,
                                {"timesteps": self.num_timesteps, "return": float(ep["r"]),
                                 "length": int(ep["l"])})
            if self.bar is not None:
                self.bar.update(self.num_timesteps - self.bar_at)
                self.bar_at = self.num_timesteps
            return True

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()
                self.bar = None

        # -------------------------------------------------------------- actions
        def evaluate(self) -> None:
            """Evaluate on the held-out seeds with the training statistics (frozen)."""
            t = self.num_timesteps
            train_norm = self.model.get_vec_normalize_env()
            self.eval_env.obs_rms = copy.deepcopy(train_norm.obs_rms)
            self.eval_env.seed(EVAL_SEED_BASE)
            t_start = time.time()
            import torch

            # the actor acts through agents.actor (numpy, the same bits for any batch and
            # machine), as jamgym evaluate does: a stochastic evaluation draws its noise from
            # per-env streams seeded as jamgym evaluate's for the seeds 10000 + i; torch's
            # random state is left as it was (the training is the same for any choice)
            hp = self.plan.hp
            actor = _EvalActor(self.model, self.eval_env, hp)
            with torch.random.fork_rng():
                torch.manual_seed(EVAL_SEED_BASE)
                returns, lengths = evaluate_policy(
                    actor, self.eval_env, n_eval_episodes=self.plan.hp["eval_episodes"],
                    deterministic=self.plan.hp["eval_deterministic"],
                    return_episode_rewards=True, warn=False)
            r = np.asarray(returns, dtype=float)
            n = np.asarray(lengths, dtype=int)
            row = {"timesteps": t, "mean_return": float(r.mean()), "std_return": float(r.std()),
                   "min_return": float(r.min()), "max_return": float(r.max()),
                   "mean_length": float(n.mean()), "n_episodes": len(r),
                   "wall_time_s": round(time.time() - t_start, 3),
                   "returns": " ".join(repr(float(x)) for x in r),
                   "lengths": " ".join(str(int(x)) for x in n)}
            _append_csv(self.run / "evaluations.csv", _EVAL_FIELDS, row)
            _write_eval_npz(self.run, _read_csv(self.run / "evaluations.csv"))
            self.last_eval = t
            self.logger.record("eval/mean_return", row["mean_return"])
            self.logger.record("eval/std_return", row["std_return"])
            new_best = row["mean_return"] > self.best
            if new_best:
                self.best = row["mean_return"]
                self.model.save(self.run / "best_model.zip")
                train_norm.save(str(self.run / "best_vecnormalize.pkl"))
                _write_json(self.run / "best.json", {"timesteps": t,
                                                     "mean_return": row["mean_return"],
                                                     "std_return": row["std_return"]})
            plot_learning_curve(self.run)
            if self.verbose:
                print(f"eval at {t} steps: return {row['mean_return']:.3f} +- "
                      f"{row['std_return']:.3f} over {len(r)} episodes"
                      + (" (new best)" if new_best else ""), flush=True)

        def checkpoint(self) -> None:
            """Model, statistics and a state JSON (written last: marks it complete)."""
            t = self.num_timesteps
            (self.run / _CHECKPOINTS).mkdir(exist_ok=True)
            self.model.save(_ckpt_model(self.run, t))
            self.model.get_vec_normalize_env().save(str(_ckpt_stats(self.run, t)))
            _write_json(self.run / _CHECKPOINTS / f"state_{t}_steps.json",
                        {"num_timesteps": t, "target_timesteps": self.plan.timesteps,
                         "n_updates": int(getattr(self.model, "_n_updates", 0)),
                         "best_mean_return": None if math.isinf(self.best) else self.best,
                         "last_eval_timesteps": self.last_eval,
                         "time": time.strftime("%Y-%m-%dT%H:%M:%S")})
            self.last_ckpt = t
            if self.verbose > 1:
                print(f"checkpoint at {t} steps", flush=True)

    return RunCallback


# ====================================================================== training
def _make_envs(plan: _Plan):
    """Training env (VecNormalize over VecMonitor over the adapter) and eval env."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from agents.sb3_vec import make_sb3_vec_env

    hp = plan.hp
    kw = _make_env_kwargs(plan.env_kwargs)
    norm = hp["normalize"]

    def make(n: int):
        if hp["residual"] is None:
            return make_sb3_vec_env(n, rescale_actions=hp["rescale_actions"],
                                    env_id=plan.env_id, **kw)
        from agents.controllers import make_controller
        from agents.residual import ResidualVecEnv

        base = make_sb3_vec_env(n, rescale_actions=False, env_id=plan.env_id, **kw)
        try:
            controller = make_controller(hp["residual"], base.venv, **hp["residual_params"])
        except (TypeError, ValueError) as err:
            base.close()
            raise TrainConfigError(f"residual_params={hp['residual_params']!r} for the "
                                   f"{hp['residual']!r} controller: {err}") from err
        return ResidualVecEnv(base, controller, hp["residual_scale"])

    train_env = VecMonitor(make(hp["n_envs"]))
    eval_env = None
    if hp["eval_freq"] > 0:
        n_eval = min(hp["eval_episodes"], MAX_EVAL_ENVS)
        eval_env = VecNormalize(
            VecMonitor(make(n_eval)),
            training=False, norm_obs=norm.get("norm_obs", True), norm_reward=False,
            clip_obs=norm.get("clip_obs", 10.0), gamma=hp["gamma"])
    return train_env, eval_env


def _gaussian(model: Any, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation ``(rows, action_dim)`` of ``model``'s Gaussian for a
    batch of normalised observations (before any clipping, in the model's action units),
    float32: :class:`agents.actor.Actor` (numpy, a pure function of the weights and the
    row: the same for any batch size, thread count and x86-64 CPU)."""
    from agents.actor import actor_of

    return actor_of(model).gaussian(batch)


def _sample(mean: np.ndarray, std: np.ndarray, rngs: Sequence[np.random.Generator],
            low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Actions ``(rows, action_dim)`` drawn from the Gaussians, row ``i``'s noise from
    ``rngs[i]``, clipped to ``[low, high]`` as SB3's ``predict`` does (float32)."""
    z = np.stack([g.standard_normal(mean.shape[1]) for g in rngs])
    return np.clip(mean + std * z, low, high).astype(np.float32)


class _EvalActor:
    """The model as the trainer's evaluations run it (``predict`` for SB3's
    ``evaluate_policy`` on the run's eval env), acting through :mod:`agents.actor` exactly as
    :class:`PolicyPredictor` does in ``jamgym evaluate``: the weights are read when it is
    built (at each evaluation).

    Deterministic: SB3's action, the mean clipped to the model's action box. Stochastic:
    samples with env ``i``'s noise from the stream that ``jamgym evaluate`` gives the episode
    of seed ``EVAL_SEED_BASE + i`` (:meth:`PolicyPredictor.seed_episodes`), continued over
    the env's later episodes. With ``eval_expected``: the mean of the clipped Gaussian. A
    plain policy's action is then ``E[clip(X)]`` to the model's action box. A residual
    policy's env applies ``clip(base + s clip(r, -1, 1), low, high)``, one clip of
    ``base + s X`` to ``[max(low, base - s), min(high, base + s)]``; the actor returns the
    ``r`` that makes it the mean of that clip (the base is the tail of the raw
    observation)."""

    def __init__(self, model: Any, eval_env: Any, hp: dict[str, Any]) -> None:
        from agents.actor import actor_of

        self.model, self.eval_env = model, eval_env
        self.actor = actor_of(model)
        self.residual = hp["residual"] is not None
        self.expected = bool(hp["eval_expected"])
        self._rngs = [np.random.default_rng([EVAL_SEED_BASE + i, NOISE_STREAM])
                      for i in range(eval_env.num_envs)]

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        space = self.model.action_space
        if not deterministic:
            mean, std = self.actor.gaussian(observation)
            return _sample(mean, std, self._rngs, space.low, space.high), state
        if not self.expected:
            return self.actor.deterministic_action(observation), state
        from agents.residual import ResidualVecEnv, clipped_gaussian_mean, expected_action

        mean, std = self.actor.gaussian(observation)
        if not self.residual:  # SB3 clips to the model's box ([-1, 1] with rescale_actions)
            return clipped_gaussian_mean(mean, std, space.low, space.high).astype(np.float32), \
                state
        env = self.eval_env
        while not isinstance(env, ResidualVecEnv):  # under VecNormalize and VecMonitor
            env = env.venv
        base = self.eval_env.get_original_obs()[:, -mean.shape[1]:].astype(np.float64)
        a = expected_action(base, mean, std, env.scale, env.env_action_space)
        return np.clip((a - base) / env.scale, -1.0, 1.0).astype(np.float32), state


def _residual_info(hp: dict[str, Any]) -> dict[str, Any] | None:
    """What a saved model needs to rebuild its residual rule (None: a plain policy)."""
    if hp["residual"] is None:
        return None
    return {"controller": hp["residual"], "params": dict(hp["residual_params"]),
            "scale": float(hp["residual_scale"])}


def _logger(run_dir: Path, suffix: str, verbose: int):
    from stable_baselines3.common.logger import Logger, make_output_format

    logs = run_dir / "logs"
    formats = [make_output_format("csv", str(logs), suffix)]
    if importlib.util.find_spec("tensorboard") is not None:
        formats.append(make_output_format("tensorboard", str(logs / "tensorboard")))
    if verbose > 1:
        formats.append(make_output_format("stdout", str(logs)))
    return Logger(str(logs), formats)


def _truncate_logs(run_dir: Path, step: int) -> None:
    """Drop the evaluations and episodes logged after checkpoint ``step``."""
    for name, fields in (("evaluations.csv", _EVAL_FIELDS), ("episodes.csv", _EPISODE_FIELDS)):
        path = run_dir / name
        if path.is_file():
            rows = [r for r in _read_csv(path) if int(r["timesteps"]) <= step]
            _write_csv(path, fields, rows)
    if (run_dir / "evaluations.csv").is_file():
        _write_eval_npz(run_dir, _read_csv(run_dir / "evaluations.csv"))


def _run(plan: _Plan, command: str, progress: bool, verbose: int, callback: Any) -> Path:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    run, hp = plan.run_dir, plan.hp
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # deterministic for a seed (and the physics gets the cores)
    train_env = eval_env = None
    try:
        try:
            train_env, eval_env = _make_envs(plan)
        except TrainConfigError:
            raise
        except (TypeError, ValueError) as err:
            raise TrainConfigError(f"env_kwargs={plan.env_kwargs!r}: {err}") from err
        resumed = plan.resume_step is not None
        if not resumed:
            run.mkdir(parents=True, exist_ok=True)
            import yaml

            config = {"algo": "ppo", "env_id": plan.env_id,
                      "physics": physics_of(plan.env_kwargs), "timesteps": plan.timesteps,
                      "seed": plan.seed, "n_envs": hp["n_envs"], "env_kwargs": plan.env_kwargs,
                      "hyperparams": hp,
                      "training_seeds": [plan.seed + i for i in range(hp["n_envs"])],
                      "eval_seeds": [EVAL_SEED_BASE + i for i in range(
                          min(hp["eval_episodes"], MAX_EVAL_ENVS))],
                      "created": time.strftime("%Y-%m-%dT%H:%M:%S"), "versions": _versions()}
            if plan.init_from is not None:
                config["init_from"] = {"model": str(plan.init_from[0]),
                                       "normalize": str(plan.init_from[1])}
            (run / _CONFIG).write_text(yaml.safe_dump(config, sort_keys=False))
            with (run / "command.txt").open("w") as f:
                f.write(command + "\n")
            norm = hp["normalize"]
            venv = VecNormalize(train_env, training=True, gamma=hp["gamma"], **norm)
            model = PPO(env=venv, seed=plan.seed, verbose=0, **_ppo_kwargs(hp))
            if plan.init_from is not None:  # fine-tuning: another run's policy and statistics
                src_model, src_stats = plan.init_from
                model.policy.load_state_dict(
                    PPO.load(src_model, device=hp["device"]).policy.state_dict())
                stats = VecNormalize.load(str(src_stats), train_env)
                venv.obs_rms, venv.ret_rms = stats.obs_rms, stats.ret_rms
            env_space = train_env.unwrapped.env_action_space
            # stored in the model file, read by load_policy (actions in the env's units; a
            # residual policy's are corrections, mapped by agents.residual.ResidualPolicy)
            residual = _residual_info(hp)
            model.jamgym_env_action_space = env_space if hp["rescale_actions"] and \
                residual is None else None
            model.jamgym_residual = residual
            # how the run's evaluations act, and so jamgym evaluate's default for the model
            model.jamgym_deterministic = bool(hp["eval_deterministic"])
            model.jamgym_expected = bool(hp["eval_expected"])
            remaining, suffix = plan.timesteps, ""
        else:
            step = plan.resume_step
            import yaml

            # load and check the checkpoint before touching any file of the run
            try:
                venv = VecNormalize.load(str(_ckpt_stats(run, step)), train_env)
                venv.training = True
                model = PPO.load(_ckpt_model(run, step), env=venv, device=hp["device"])
                if model.num_timesteps != step:
                    raise ValueError(f"the model holds num_timesteps={model.num_timesteps}")
            except Exception as err:  # noqa: BLE001 - any damage: a message that leads on
                names = ", ".join(p.name for p in (_ckpt_model(run, step), _ckpt_stats(
                    run, step), run / _CHECKPOINTS / f"state_{step}_steps.json"))
                raise TrainConfigError(
                    f"resume={str(run)!r}: the checkpoint at {step} steps cannot be loaded "
                    f"({type(err).__name__}: {err}); nothing was changed. Delete its files "
                    f"({names}) in {run / _CHECKPOINTS} to resume from the checkpoint "
                    "before it") from err
            if plan.timesteps != int(plan.config["timesteps"]):
                plan.config["timesteps"] = plan.timesteps
                plan.config["hyperparams"]["n_timesteps"] = plan.timesteps
                (run / _CONFIG).write_text(yaml.safe_dump(plan.config, sort_keys=False))
            with (run / "command.txt").open("a") as f:
                f.write(f"# resumed from checkpoint at {step} steps "
                        f"(target {plan.timesteps}):\n{command}\n")
            _truncate_logs(run, step)
            # new episodes after the interruption: seeds disjoint from every earlier reset
            rs = RESUME_SEED_BASE * (plan.seed + 1) + step
            set_random_seed(rs % (2**32 - 1))
            model.action_space.seed(rs % (2**32 - 1))
            venv.seed(rs)
            remaining, suffix = plan.timesteps - step, f"_resume_{step}"
        model.set_logger(_logger(run, suffix, verbose))
        cb = _run_callback_class()(plan, eval_env, progress, verbose)
        cbs = [cb] + ([] if callback is None else
                      list(callback) if isinstance(callback, Sequence) else [callback])
        try:
            model.learn(total_timesteps=remaining, callback=CallbackList(cbs),
                        reset_num_timesteps=not resumed, log_interval=1, progress_bar=False)
        except KeyboardInterrupt:
            # save where the run stands (the model as of its last update, the statistics
            # and the logs up to now) so that --resume goes on from here
            if cb.bar is not None:
                cb.bar.close()
                cb.bar = None
            if getattr(cb, "model", None) is None:  # interrupted before learn set it up
                cb.init_callback(model)
            cb.num_timesteps = model.num_timesteps
            if cb.last_ckpt != cb.num_timesteps:
                cb.checkpoint()
            if verbose:
                print(f"interrupted: checkpoint at {cb.num_timesteps} steps saved", flush=True)
            raise
        # the end: a last evaluation and checkpoint at the final step, the final files
        t = model.num_timesteps
        cb.num_timesteps = t
        if eval_env is not None and cb.last_eval != t:
            cb.evaluate()
        if cb.last_ckpt != t:
            cb.checkpoint()
        model.save(run / "last_model.zip")
        model.get_vec_normalize_env().save(str(run / "vecnormalize.pkl"))
        plot_learning_curve(run)
        if verbose:
            print(f"trained {t} steps; run directory: {run}", flush=True)
        return run
    finally:
        for env in (train_env, eval_env):
            if env is not None:
                env.close()
        torch.set_num_threads(threads)


def train(timesteps: int | None = None, n_envs: int | None = None, seed: int | None = None,
          out_dir: str | os.PathLike | None = None, resume: str | os.PathLike | None = None,
          env_kwargs: Mapping[str, Any] | str | None = None,
          hyperparams: Mapping[str, Any] | str | os.PathLike | None = None,
          eval_freq: int | None = None, eval_episodes: int | None = None,
          checkpoint_freq: int | None = None, *, progress: bool = False, verbose: int = 0,
          callback: Any = None, command: str | None = None,
          env_id: str | None = None, residual: str | None = None,
          physics: str | None = None, init_from: str | os.PathLike | None = None) -> Path:
    """Train PPO on ``env_id`` (``"JamSegment-v0"``, the default, or ``"JamSegment3D-v0"``;
    its section of ``agents/ppo.yaml``); returns the run directory.

    ``timesteps``: total env steps (default: the YAML's ``n_timesteps``); ``n_envs``,
    ``eval_freq``, ``eval_episodes``, ``checkpoint_freq`` override the YAML; ``seed``
    (default 0); ``out_dir``: the run directory (default ``out/runs/ppo_<env>_seed<S>_<time>``,
    must be new or empty); ``env_kwargs``: the env's arguments (a mapping or a JSON
    string; ``config`` as a dict of ``SegmentConfig`` fields); ``hyperparams``: overrides
    (mapping or YAML file). ``resume``: a run directory to continue from its last
    checkpoint, with its own settings (only ``timesteps`` may change the target).
    ``callback``: extra SB3 callback(s); ``command``: the line written to ``command.txt``.
    ``residual``: a controller name to train a residual policy on (:mod:`agents.residual`),
    or ``"none"`` for a plain policy, overriding the hyperparameter ``residual``.
    ``physics``: ``"dem"`` (default) or ``"reduced"`` (the planar envs' ``model``: the
    reduced-order segment), recorded in the run's ``env_kwargs`` (so a resumed run keeps it)
    and as ``physics`` in its ``config.yaml``.
    ``init_from``: a run directory or shipped model to start from (fine-tuning): its
    policy's weights and its observation and return statistics (the model
    :func:`load_policy` loads: best, else last, else the latest checkpoint);
    it must have been trained on ``env_id`` with the same policy hyperparameters
    (:data:`_POLICY_KEYS`), on either physics. Recorded in ``config.yaml``.
    Raises :class:`TrainConfigError` (a ``ValueError``) on bad input.
    """
    given = {"n_envs": n_envs, "seed": seed, "out_dir": out_dir, "env_kwargs": env_kwargs,
             "hyperparams": hyperparams, "eval_freq": eval_freq,
             "eval_episodes": eval_episodes, "checkpoint_freq": checkpoint_freq,
             "env_id": env_id, "residual": residual, "physics": physics,
             "init_from": init_from}
    try:
        if resume is not None:
            plan = _plan_resume(resume, timesteps, given)
        else:
            plan = _plan_new(timesteps, n_envs, seed, out_dir, env_kwargs, hyperparams,
                             eval_freq, eval_episodes, checkpoint_freq,
                             ENV_ID if env_id is None else env_id, residual, physics,
                             init_from)
    except TrainConfigError:
        raise
    except (TypeError, ValueError, FileNotFoundError) as err:
        raise TrainConfigError(str(err)) from err
    if plan.resume_step is not None and plan.resume_step >= plan.timesteps:
        run, step = plan.run_dir, plan.resume_step
        if not (run / "last_model.zip").is_file():  # stopped after its final checkpoint
            shutil.copyfile(_ckpt_model(run, step), run / "last_model.zip")
            shutil.copyfile(_ckpt_stats(run, step), run / "vecnormalize.pkl")
            plot_learning_curve(run)
        if verbose:
            print(f"{run}: already trained {step} >= {plan.timesteps} steps; nothing to do",
                  flush=True)
        return run
    if command is None:
        args = {k: v for k, v in dict(timesteps=timesteps, resume=resume, **given).items()
                if v is not None}
        command = "agents.train.train(" + ", ".join(f"{k}={v!r}" for k, v in args.items()) + ")"
    try:
        return _run(plan, command, progress, verbose, callback)
    except KeyboardInterrupt as err:
        if isinstance(err, TrainInterrupted):
            raise
        run = plan.run_dir
        ckpts = _checkpoints(run) if run.is_dir() else []
        raise TrainInterrupted(run, ckpts[-1][0] if ckpts else None) from None


# ====================================================================== loading a policy
def run_config(path: str | os.PathLike) -> dict[str, Any] | None:
    """The resolved ``config.yaml`` of the run that ``path`` (a run directory, a model .zip
    in it or in its ``checkpoints/``) belongs to; ``None`` if there is none."""
    p = Path(path)
    for d in ([p] if p.is_dir() else []) + [p.parent, p.parent.parent]:
        if (d / _CONFIG).is_file():
            return _load_yaml(d / _CONFIG)
    return None


def env_kwargs_of(path: str | os.PathLike) -> dict[str, Any]:
    """The env arguments a run was trained with (``config`` as a ``SegmentConfig``; its env
    id is the config's ``env_id``), ready for ``gymnasium.make`` / ``make_vector_env``;
    ``{}`` if ``path`` belongs to no run."""
    cfg = run_config(path)
    return parse_env_kwargs(cfg.get("env_kwargs") or {}, cfg.get("env_id", ENV_ID)) \
        if cfg else {}


class PolicyPredictor:
    """A trained PPO policy with its frozen observation statistics.

    :meth:`predict` has SB3's signature and returns actions in the env's units.
    Attributes: ``model`` (SB3 PPO), ``vec_normalize`` (the statistics, never updated),
    ``observation_space`` and ``action_space`` (the env's), ``model_path``, ``stats_path``,
    ``config`` (the run's resolved config, or ``None``) and ``env_kwargs`` (the env
    arguments of its training, ``{}`` if unknown: see :func:`env_kwargs_of`).
    """

    def __init__(self, model: Any, vec_normalize: Any, model_path: Path,
                 stats_path: Path) -> None:
        self.model = model
        self.vec_normalize = vec_normalize
        self.vec_normalize.training = False
        self.model_path = model_path
        self.stats_path = stats_path
        self.config = run_config(model_path)
        self.env_kwargs = env_kwargs_of(model_path)
        self.observation_space = model.observation_space
        self._env_space = getattr(model, "jamgym_env_action_space", None)
        self.action_space = self._env_space if self._env_space is not None \
            else model.action_space
        #: how ``jamgym evaluate`` runs this policy: the mean action (True) or samples of
        #: the Gaussian it was trained as (the run's hyperparameter ``eval_deterministic``)
        self.deterministic = bool(getattr(model, "jamgym_deterministic", True))
        #: with ``deterministic``: act with ``E[clip(a)]``, the mean of the clipped Gaussian
        #: (:func:`agents.residual.clipped_gaussian_mean`; what the trained, sampled policy
        #: applies on average) instead of ``clip(mean)``, SB3's deterministic action
        self.expected = bool(getattr(model, "jamgym_expected", False))
        self._rngs: list[np.random.Generator] | None = None

    def seed_episodes(self, seeds: Sequence[int]) -> None:
        """Seed the action noise of a stochastic rollout, one stream per env (row) from its
        episode's reset seed, so a stochastic evaluation does not depend on the batching."""
        self._rngs = [np.random.default_rng([int(s), NOISE_STREAM]) for s in seeds]

    def _sample(self, batch: np.ndarray) -> np.ndarray:
        """Actions ``(rows, action_dim)`` for a batch of normalised observations, drawn
        from the policy's Gaussian with the per-env streams and clipped to the model's
        action space as SB3's ``predict`` does."""
        mean, std = _gaussian(self.model, batch)
        space = self.model.action_space
        return _sample(mean, std, self._rngs, space.low, space.high)

    def normalize(self, observation: np.ndarray) -> np.ndarray:
        """Observations normalised with the saved statistics (no update)."""
        return self.vec_normalize.normalize_obs(np.asarray(observation, dtype=np.float32))

    def gaussian(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation of the policy's Gaussian (before any clipping, in
        the model's action units) for one observation or a batch (env observations)."""
        x = self.normalize(observation)
        single = x.ndim == len(self.model.observation_space.shape)
        mean, std = _gaussian(self.model, x[None] if single else x)
        return (mean[0], std[0]) if single else (mean, std)

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Action(s) for one observation or a batch (SB3's ``predict``), in env units.

        Every action comes from :mod:`agents.actor` (numpy): a row's action is a pure
        function of the weights and that row (for any batch size, thread count and x86-64
        CPU). ``deterministic=True``: SB3's deterministic action, the mean clipped to the
        model's action space, or with :attr:`expected` the clipped Gaussian's mean.
        ``deterministic=False`` after :meth:`seed_episodes` (for as many envs as rows)
        draws the noise from those streams; otherwise from torch's global RNG (as SB3)."""
        x = self.normalize(observation)
        single = x.ndim == len(self.model.observation_space.shape)
        batch = x[None] if single else x
        space = self.model.action_space
        if deterministic and self.expected:
            from agents.residual import clipped_gaussian_mean

            mean, std = _gaussian(self.model, batch)
            action = clipped_gaussian_mean(mean, std, space.low, space.high).astype(np.float32)
        elif deterministic:
            from agents.actor import actor_of

            action = actor_of(self.model).deterministic_action(batch)
        elif self._rngs is not None and len(self._rngs) == len(batch):
            action = self._sample(batch)
        else:
            import torch

            mean, std = _gaussian(self.model, batch)
            z = torch.randn(mean.shape, dtype=torch.float32).numpy()
            action = np.clip(mean + std * z, space.low, space.high).astype(np.float32)
        action = action[0] if single else action
        if self._env_space is not None:
            from agents.sb3_vec import to_env_action

            action = to_env_action(action, self._env_space.low.astype(np.float64),
                                   self._env_space.high.astype(np.float64))
        return action, state

    def __repr__(self) -> str:
        return f"PolicyPredictor({str(self.model_path)!r})"


def _stats_for(model_path: Path) -> Path:
    """The VecNormalize statistics saved with ``model_path``."""
    stem = model_path.stem
    candidates = []
    if "model" in stem:
        candidates.append(model_path.with_name(stem.replace("model", "vecnormalize", 1)
                                               + ".pkl"))
    candidates += [model_path.with_name("vecnormalize.pkl"),
                   model_path.parent.parent / "vecnormalize.pkl"]
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(f"no VecNormalize statistics for {str(model_path)!r}: looked for "
                            + ", ".join(repr(str(c)) for c in candidates))


def load_policy(path: str | os.PathLike, device: str = "cpu", env: Any = None) -> Any:
    """A trained policy from a run directory (its ``best_model.zip``, else
    ``last_model.zip``, else its latest checkpoint) or a model ``.zip`` (statistics: the
    matching ``*vecnormalize*.pkl`` beside it, ``vecnormalize.pkl`` beside it or in the
    run directory above).

    Returns a :class:`PolicyPredictor`, or for a residual run (hyperparameter
    ``residual``) an :class:`agents.residual.ResidualPolicy` over it, whose controller is
    built for ``env`` (the env or vector env it will run on: required then)."""
    from stable_baselines3 import PPO

    model_path = _model_file(path)
    stats_path = _stats_for(model_path)
    with stats_path.open("rb") as f:
        vec_normalize = pickle.load(f)
    model = PPO.load(model_path, device=device)
    policy = PolicyPredictor(model, vec_normalize, model_path, stats_path)
    residual = getattr(model, "jamgym_residual", None)
    if residual is None:
        return policy
    if env is None:
        raise ValueError(f"{str(model_path)!r} is a residual policy on the "
                         f"{residual['controller']!r} controller: load_policy needs env= (the "
                         "env or vector env it runs on) to build that controller")
    from agents.controllers import make_controller
    from agents.residual import ResidualPolicy

    space = getattr(env, "single_action_space", None) or env.action_space
    controller = make_controller(residual["controller"], env, **residual["params"])
    return ResidualPolicy(policy, controller, residual["scale"], space)


def _model_file(path: str | os.PathLike) -> Path:
    """The model .zip that :func:`load_policy` loads for ``path``."""
    p = Path(path)
    if p.is_dir():
        found = [p / "best_model.zip", p / "last_model.zip"]
        ckpts = _checkpoints(p)
        if ckpts:
            found.append(_ckpt_model(p, ckpts[-1][0]))
        model_path = next((f for f in found if f.is_file()), None)
        if model_path is None:
            raise FileNotFoundError(f"{str(p)!r} holds no best_model.zip, last_model.zip or "
                                    "checkpoint: not a (started) training run directory")
    elif p.is_file() and p.suffix == ".zip":
        model_path = p
    else:
        raise FileNotFoundError(f"path={str(p)!r} is neither a run directory nor a model .zip")
    return model_path


def policy_spaces(path: str | os.PathLike) -> tuple[Any, Any]:
    """(observation space, action space in the env's units) of the policy that
    :func:`load_policy` loads for ``path``, read from the model file alone."""
    from stable_baselines3.common.save_util import load_from_zip_file

    data, _, _ = load_from_zip_file(_model_file(path), device="cpu", load_data=True)
    act = data.get("jamgym_env_action_space") or data["action_space"]
    return env_spaces_of(data["observation_space"], act,
                         data.get("jamgym_residual") is not None)


def env_spaces_of(observation_space: Any, action_space: Any, residual: bool
                  ) -> tuple[Any, Any]:
    """The env (observation, action) spaces a policy with these spaces runs on: a residual
    policy observes the env's observation followed by its controller's action."""
    if not residual:
        return observation_space, action_space
    from gymnasium import spaces

    k = observation_space.shape[0] - action_space.shape[0]
    return spaces.Box(observation_space.low[:k], observation_space.high[:k],
                      dtype=observation_space.dtype), action_space


def space_mismatch(policy: tuple[Any, Any], env: tuple[Any, Any]) -> str | None:
    """What differs between a policy's (observation, action) spaces and an env's, or
    ``None``: shapes (and dtypes) of each."""
    out = []
    for what, a, b in zip(("observation", "action"), policy, env, strict=True):
        if a.shape != b.shape or a.dtype != b.dtype:
            out.append(f"{what} space: the policy's has shape {a.shape} ({a.dtype}), the "
                       f"env's {b.shape} ({b.dtype})")
    return "; ".join(out) or None


# ====================================================================== command line
_CLI_OPTIONS = (("--env", "env"), ("--timesteps", "timesteps"), ("--n-envs", "n_envs"),
                ("--seed", "seed"),
                ("--resume", "resume"), ("--out", "out"), ("--env-kwargs", "env_kwargs"),
                ("--eval-freq", "eval_freq"), ("--eval-episodes", "eval_episodes"),
                ("--checkpoint-freq", "checkpoint_freq"), ("--hyperparams", "hyperparams"),
                ("--residual", "residual"), ("--physics", "physics"),
                ("--init-from", "init_from"))


def _command_line(args: argparse.Namespace) -> str:
    """The ``jamgym train ppo`` command line of parsed ``args`` (every option given)."""
    parts = ["jamgym", "train", "ppo"]
    for opt, attr in _CLI_OPTIONS:
        value = getattr(args, attr)
        if value is not None:
            parts += [opt, str(value)]
    parts += ["--no-progress"] * bool(args.no_progress) + ["--quiet"] * bool(args.quiet)
    parts += ["-v"] * args.verbose
    return shlex.join(parts)


def _cmd_ppo(args: argparse.Namespace) -> int:
    command = _command_line(args)
    try:
        run = train(timesteps=args.timesteps, n_envs=args.n_envs, seed=args.seed,
                    out_dir=args.out, resume=args.resume, env_kwargs=args.env_kwargs,
                    hyperparams=args.hyperparams, eval_freq=args.eval_freq,
                    eval_episodes=args.eval_episodes, checkpoint_freq=args.checkpoint_freq,
                    progress=not args.no_progress, verbose=0 if args.quiet else 1 + args.verbose,
                    command=command, env_id=args.env, residual=args.residual,
                    physics=args.physics, init_from=args.init_from)
    except TrainConfigError as err:
        print(f"jamgym train ppo: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        msg = str(err) if isinstance(err, TrainInterrupted) else \
            "interrupted before the run started: nothing was saved; start it again"
        print(f"\njamgym train ppo: {msg}", file=sys.stderr)
        return 130
    print(run)
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``train`` subcommand (``train ppo``)."""
    p = sub.add_parser("train", help="train a policy (PPO, Stable-Baselines3)",
                       description="Train a policy on JamSegment-v0 or JamSegment3D-v0.")
    algos = p.add_subparsers(dest="algo", required=True)
    q = algos.add_parser(
        "ppo", help="PPO on the batched JamSegment-v0 (or --env) vector env",
        description="PPO (Stable-Baselines3) on the batched JamSegment-v0 or "
                    "JamSegment3D-v0 vector env, with VecNormalize, periodic evaluation on "
                    "held-out seeds, checkpoints and resume. Defaults come from "
                    "agents/ppo.yaml (its section of the env id).")
    q.add_argument("--env", choices=list(ENV_IDS), default=None,
                   help="environment id (default JamSegment-v0; with --resume: the run's)")
    q.add_argument("--timesteps", type=int, default=None, metavar="T",
                   help="total env steps (default: the YAML's n_timesteps; with --resume: a "
                        "new target)")
    q.add_argument("--n-envs", type=int, default=None, metavar="N",
                   help="parallel envs (default: YAML)")
    q.add_argument("--seed", type=int, default=None, metavar="S", help="seed (default 0)")
    q.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue this run from its last checkpoint, with its settings")
    q.add_argument("--out", metavar="DIR", default=None,
                   help="new run directory (default out/runs/ppo_<env>_seed<S>_<time>)")
    q.add_argument("--env-kwargs", metavar="JSON", default=None,
                   help='the env\'s arguments as JSON, e.g. \'{"episode_length": 50}\'; '
                        '"config" takes a dict of SegmentConfig fields')
    q.add_argument("--eval-freq", type=int, default=None, metavar="STEPS",
                   help="env steps between evaluations, 0: none (default: YAML)")
    q.add_argument("--eval-episodes", type=int, default=None, metavar="N",
                   help="held-out episodes per evaluation (default: YAML)")
    q.add_argument("--checkpoint-freq", type=int, default=None, metavar="STEPS",
                   help="env steps between checkpoints, 0: only the final one (default: YAML)")
    q.add_argument("--hyperparams", metavar="YAML", default=None,
                   help="YAML file of hyperparameter overrides (flat, or keyed by default / "
                        "env id like agents/ppo.yaml)")
    q.add_argument("--residual", metavar="CONTROLLER", default=None,
                   help="train a residual policy on this controller (pid, bang-bang, ...), "
                        "or 'none' for a plain policy (default: the YAML's residual; "
                        "JamSegment-v0: pid)")
    q.add_argument("--physics", choices=list(PHYSICS), default=None,
                   help="the segment model: dem (the DEM, default) or reduced (the fast "
                        "reduced-order segment, planar and 3D; fitted to the DEM); recorded "
                        "in the run (with --resume: the run's)")
    q.add_argument("--init-from", metavar="RUN_DIR", default=None,
                   help="start from this run's (or shipped model's) policy and statistics: "
                        "fine-tune, e.g. a reduced-trained policy on the DEM")
    q.add_argument("--no-progress", action="store_true", help="no progress bar")
    q.add_argument("--quiet", action="store_true", help="print only the run directory")
    q.add_argument("-v", "--verbose", action="count", default=0,
                   help="more output (SB3's training table)")
    q.set_defaults(func=_cmd_ppo)
