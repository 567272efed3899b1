"""Trained PPO models shipped with the repository (``models/<name>/``).

Each folder is a trimmed training run (``jamgym train ppo``): the model the trainer picked
(``best_model.zip``, with ``best_vecnormalize.pkl``), the last model (``last_model.zip``,
``vecnormalize.pkl``), the run's ``config.yaml``, ``command.txt``, ``evaluations.csv``,
``episodes.csv`` and ``learning_curve.png``, and ``model.json``: the env id, the commit and
machine that trained it, the command that evaluates it, the row it scored, and a
fingerprint (its first action on the first test seed) that ties it to the current env and
code. ``jamgym evaluate --agent ppo --model models/<name>`` loads it as a run directory.

``python -m agents.shipped package RUN NAME`` makes such a folder from a run;
``python -m agents.shipped check`` lists what no longer matches the current code
(hyperparameters, env arguments, spaces, fingerprint). The test suite runs the check.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
MODELS_DIR = ROOT / "models"
META = "model.json"
#: the files of a run that a shipped model keeps (those that exist are copied)
RUN_FILES = ("best_model.zip", "best_vecnormalize.pkl", "best.json", "last_model.zip",
             "vecnormalize.pkl", "config.yaml", "command.txt", "evaluations.csv",
             "episodes.csv", "learning_curve.png")
#: the reset seed of the fingerprint (the first test seed)
FINGERPRINT_SEED = 20000
#: the fingerprint's tolerance: the first action is a smooth function of the shipped
#: start state and the weights (no chaotic dynamics before it), float32 arithmetic
FINGERPRINT_ATOL = 1e-5


def _git_commit(cwd: Path) -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True,
                             text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=cwd, capture_output=True, text=True, check=True)
        return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _machine() -> str:
    from envs.shipped import machine
    from jamgym.kernels import cpu_target_mode

    m = machine()
    return f"{m['cpu'] or m['arch']} (Numba target: {cpu_target_mode})"


def first_action(model_dir: str | Path, seed: int = FINGERPRINT_SEED) -> np.ndarray:
    """The action the model in ``model_dir`` takes at the reset of ``seed`` in its
    registered env (through the native vector env, as ``jamgym evaluate`` runs it)."""
    from agents.evaluate import make_agent
    from agents.train import env_kwargs_of, run_config
    from envs.vector import make_vector_env

    cfg = run_config(model_dir) or {}
    venv = make_vector_env(1, env_id=cfg["env_id"], **env_kwargs_of(model_dir))
    try:
        policy = make_agent("ppo", venv, model=str(model_dir))
        obs, _ = venv.reset(seed=[seed])
        action, _ = policy.predict(obs, None, np.ones(1, dtype=bool),
                                   deterministic=bool(getattr(policy, "deterministic", True)))
        return np.asarray(action, dtype=np.float64)[0]
    finally:
        venv.close()


def package(run_dir: str | Path, name: str, *, result: dict[str, Any] | None = None,
            evaluate_command: str | None = None, note: str = "",
            commit: str | None = None, models_dir: str | Path = MODELS_DIR,
            overwrite: bool = False) -> Path:
    """Copy the training run ``run_dir`` to ``models_dir/name`` and write its
    ``model.json`` (``result``: the row it scored; ``evaluate_command``: how to replay
    it; ``commit``: the code's commit when it trained, default the checkout's HEAD; the
    ``--hyperparams`` file of its command, a path in the repository, is recorded so that
    :func:`check` compares against it too). Refuses an existing folder unless
    ``overwrite``."""
    from agents.train import run_config

    run = Path(run_dir)
    cfg = run_config(run)
    if cfg is None:
        raise FileNotFoundError(f"run_dir={str(run)!r} holds no config.yaml: not a run")
    dest = Path(models_dir) / name
    if dest.exists() and not overwrite:
        raise FileExistsError(f"{str(dest)!r} exists: pass overwrite=True to replace it")
    dest.mkdir(parents=True, exist_ok=True)
    for f in RUN_FILES:
        if (run / f).is_file():
            shutil.copy2(run / f, dest / f)
    command = (run / "command.txt").read_text().strip() \
        if (run / "command.txt").is_file() else None
    words = (command or "").split()
    hp_file = words[words.index("--hyperparams") + 1] if "--hyperparams" in words[:-1] \
        else None
    meta = {
        "name": name,
        "env_id": cfg["env_id"],
        "physics": cfg.get("physics", "dem"),
        "hyperparams_file": hp_file,
        "timesteps": cfg.get("timesteps"),
        "seed": cfg.get("seed"),
        "command": command,
        "code_commit": commit or _git_commit(ROOT),
        "packaged_at_commit": _git_commit(ROOT),
        "machine": _machine(),
        "versions": cfg.get("versions"),
        "evaluate_command": evaluate_command
        or f"jamgym evaluate --env {cfg['env_id']} --agent ppo --model models/{name} "
           f"--episodes 50 --seed {FINGERPRINT_SEED} --num-envs 2",
        "result": result,
        "note": note,
        "fingerprint": {"seed": FINGERPRINT_SEED,
                        "first_action": first_action(dest).tolist()},
    }
    (dest / META).write_text(json.dumps(meta, indent=2) + "\n")
    return dest


def shipped_models(models_dir: str | Path = MODELS_DIR) -> list[Path]:
    """The shipped model folders (those with a ``model.json``), sorted by name."""
    d = Path(models_dir)
    return sorted(p.parent for p in d.glob(f"*/{META}")) if d.is_dir() else []


def check(model_dir: str | Path, *, fingerprint: bool = True) -> list[str]:
    """What about the shipped model in ``model_dir`` no longer matches the current code:
    its env id, its hyperparameters (against ``agents/ppo.yaml`` now), its env arguments,
    its spaces (against the env's now) and, with ``fingerprint``, its first action. An
    empty list: it still is the model the README's row was measured with."""
    import gymnasium

    import jamgym  # noqa: F401  (registers the env ids)
    from agents.train import (
        _ADDED_KEYS,
        env_kwargs_of,
        env_spaces_of,
        policy_spaces,
        resolve_hyperparams,
        run_config,
        space_mismatch,
    )

    d = Path(model_dir)
    meta = json.loads((d / META).read_text())
    cfg = run_config(d) or {}
    problems = []
    env_id = cfg.get("env_id")
    if env_id != meta.get("env_id"):
        problems.append(f"config.yaml's env_id {env_id!r} is not model.json's "
                        f"{meta.get('env_id')!r}")
    if env_id not in gymnasium.registry:
        return problems + [f"env id {env_id!r} is no longer registered"]
    hp_file = meta.get("hyperparams_file")
    source = "agents/ppo.yaml" + (f" with {hp_file}" if hp_file else "")
    now = resolve_hyperparams(ROOT / hp_file if hp_file else None, env_id=env_id)
    # keys added since the model was trained take the values that keep its behaviour
    trained = {**_ADDED_KEYS, **dict(cfg.get("hyperparams") or {})}
    for key in sorted(set(now) | set(trained)):
        if key in ("n_timesteps",):  # the budget, not the algorithm
            continue
        if now.get(key) != trained.get(key):
            problems.append(f"hyperparameter {key!r}: trained with {trained.get(key)!r}, "
                            f"{source} now gives {now.get(key)!r}")
    physics = cfg.get("physics", "dem")
    if physics != meta.get("physics", "dem"):
        problems.append(f"config.yaml's physics {physics!r} is not model.json's "
                        f"{meta.get('physics', 'dem')!r}")
    allowed = {"model": "reduced"} if physics == "reduced" else {}
    if dict(cfg.get("env_kwargs") or {}) != allowed:
        problems.append(f"trained with env arguments {cfg['env_kwargs']!r}: a shipped "
                        "model must use the registered env's defaults (and its physics)")
    env = gymnasium.make(env_id, **env_kwargs_of(d)).unwrapped
    try:
        differs = space_mismatch(policy_spaces(d), env_spaces_of(
            env.observation_space, env.action_space, False))
    finally:
        env.close()
    if differs:
        problems.append(differs)
    if fingerprint and not problems:
        fp = meta.get("fingerprint") or {}
        want = np.asarray(fp.get("first_action", []), dtype=np.float64)
        got = first_action(d, int(fp.get("seed", FINGERPRINT_SEED)))
        if want.shape != got.shape or not np.allclose(got, want, rtol=0,
                                                      atol=FINGERPRINT_ATOL):
            problems.append(f"first action on seed {fp.get('seed')}: {got.tolist()}, "
                            f"model.json records {want.tolist()} (atol "
                            f"{FINGERPRINT_ATOL}): the env or the policy code changed")
    return problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m agents.shipped", description=__doc__.split(
        "\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    pk = sub.add_parser("package", help="copy a training run to models/NAME")
    pk.add_argument("run")
    pk.add_argument("name")
    pk.add_argument("--result", help="the scored row as JSON (e.g. from results.json)")
    pk.add_argument("--note", default="")
    pk.add_argument("--commit", default=None, help="the code's commit when it trained")
    pk.add_argument("--overwrite", action="store_true")
    sub.add_parser("check", help="check every shipped model against the current code")
    args = p.parse_args(argv)
    if args.cmd == "package":
        result = json.loads(args.result) if args.result else None
        try:
            dest = package(args.run, args.name, result=result, note=args.note,
                           commit=args.commit, overwrite=args.overwrite)
        except (FileExistsError, FileNotFoundError) as e:
            p.error(str(e))
        print(dest)
        return 0
    bad = 0
    for d in shipped_models():
        problems = check(d)
        print(f"{d.name}: " + ("ok" if not problems else "; ".join(problems)))
        bad += bool(problems)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
