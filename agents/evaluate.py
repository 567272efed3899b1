"""``jamgym evaluate``: run controllers (or a trained PPO policy) on ``JamSegment-v0`` (or
``JamSegment3D-v0``: ``--env``).

Python: :func:`evaluate` (one agent) and :func:`evaluate_agents` (several, one table).
Episode ``i`` is reset with seed ``seed + i`` for every agent, so agents meet the same
targets and payloads. Episodes run in batches of ``num_envs`` through
:func:`envs.vector.make_vector_env`; each env is stepped until its episode ends (steps of
an env after its end are ignored), so the results do not depend on the batch size.

Per-episode metrics (the mean and the sample standard deviation over episodes are
reported):

- ``return``: sum of the rewards of the episode;
- ``final_shape_error``: ``info["shape_error"]`` at the last step (RMS centreline error,
  units of ``L``);
- ``payload_deflection``: the largest ``info["payload_deflection"]`` over the steps with
  the payload hung (tip displacement from where it was when hung, units of ``L``; 0 if
  the payload is never hung); ``final_payload_deflection``: its value at the last step;
- ``vacuum_duty``: the mean actual vacuum ``info["vacuum"]`` over the steps;
- ``actuation_energy``: ``sum a^2 * control_period`` over the steps (``a`` the applied
  actuation fraction, ``a^2 = info["actuation_cost"]``), in s;
- ``unstable``: the episode ended as unstable (``info["unstable"]``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["AGENTS", "evaluate", "evaluate_agents", "format_table", "make_agent",
           "paired_differences", "format_paired",
           "plot_episode", "record_video", "add_parser"]

#: the metrics of every episode (see the module docstring)
METRICS = ("return", "final_shape_error", "payload_deflection", "final_payload_deflection",
           "vacuum_duty", "actuation_energy", "length")


AGENTS: tuple[str, ...] = ("pid", "bang-bang", "never-jam", "always-jam", "open-loop", "ppo")
"""Agent names the command line accepts (besides ``all``): the keys of
:data:`agents.controllers.CONTROLLERS` and ``"ppo"`` (kept literal so that the command line
parser stays light)."""


def make_agent(agent: Any, env: Any, *, model: str | None = None,
               params: dict[str, Any] | None = None) -> Any:
    """A predictor (SB3 ``predict`` interface) for ``agent``: a controller name of
    :data:`agents.controllers.CONTROLLERS` (built for ``env`` with ``params``), ``"ppo"``
    (loaded from ``model`` through :func:`agents.train.load_policy`), or an object with a
    ``predict`` method (returned as is)."""
    if not isinstance(agent, str):
        if not hasattr(agent, "predict"):
            raise TypeError(f"agent must be a name or have a predict method, got {agent!r}")
        return agent
    if agent == "ppo":
        if model is None:
            raise ValueError("agent 'ppo' needs a model: a run directory or a model .zip")
        # torch is only needed here
        from agents.train import env_spaces_of, load_policy, space_mismatch

        policy = load_policy(model, env=env)
        env_spaces = (getattr(env, "single_observation_space", None) or env.observation_space,
                      getattr(env, "single_action_space", None) or env.action_space)
        inner = getattr(policy, "policy", policy)  # a residual policy's own PPO policy
        mine = env_spaces_of(inner.observation_space, inner.action_space, inner is not policy)
        differs = space_mismatch(mine, env_spaces)
        if differs:
            raise ValueError(f"model={str(model)!r} does not fit this env: {differs}")
        return policy
    from agents.controllers import make_controller

    return make_controller(agent, env, **(params or {}))


def _to_jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_to_jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    return repr(x)


def _info_value(info: dict[str, Any], key: str, i: int, default: float = 0.0) -> Any:
    """Entry ``i`` of a vector env's info key (Gymnasium dict of arrays with masks)."""
    if key not in info:
        return default
    mask = info.get("_" + key)
    if mask is not None and not mask[i]:
        return default
    return info[key][i]


def _set_deterministic(predictor: Any, deterministic: bool | None,
                       expected: bool = False) -> None:
    """Override a PPO predictor's acting mode (None: keep its own; controllers have none);
    ``expected``: act deterministically with the mean of the clipped Gaussian."""
    if expected and deterministic is False:
        raise ValueError("expected=True acts deterministically: it cannot be combined with "
                         "deterministic=False")
    if expected and hasattr(predictor, "expected"):
        predictor.expected = True
        deterministic = True
    if deterministic is not None and hasattr(predictor, "deterministic"):
        predictor.deterministic = bool(deterministic)


def _start_episodes(predictor: Any, seeds: list[int]) -> bool:
    """Whether ``predictor`` acts deterministically; if it samples, seed its noise per
    episode from ``seeds``."""
    deterministic = bool(getattr(predictor, "deterministic", True))
    if not deterministic and hasattr(predictor, "seed_episodes"):
        predictor.seed_episodes(seeds)
    return deterministic


def _run_batch(venv: Any, predictor: Any, seeds: list[int],
               record: bool) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """One episode per env of ``venv`` (reset with ``seeds``): per-episode metrics, and the
    trace of env 0 when ``record``."""
    k = len(seeds)
    obs, info = venv.reset(seed=list(seeds))
    deterministic = _start_episodes(predictor, seeds)
    structure = getattr(venv, "observation_structure", None)
    dim = 2
    if hasattr(venv, "get_attr"):
        try:
            dim = int(venv.get_attr("config")[0].dim)
        except (AttributeError, IndexError):
            dim = 2
    if structure is None and record:
        from agents.controllers import control_spec

        structure = control_spec(venv, feedforward=((0.0, 0.0), (1.0, 1.0))) \
            .observation_structure
    state = None
    episode_start = np.ones(k, dtype=bool)
    done = np.zeros(k, dtype=bool)
    ret = np.zeros(k)
    length = np.zeros(k, dtype=np.int64)
    vac_sum = np.zeros(k)
    act_sum = np.zeros(k)
    pay_max = np.zeros(k)
    last: list[dict[str, Any]] = [{} for _ in range(k)]
    unstable = np.zeros(k, dtype=bool)
    trace: dict[str, list] | None = None
    if record:
        trace = {"obs": [np.array(obs[0])], "action": [], "vacuum": [0.0], "shape_error":
                 [float(_info_value(info, "shape_error", 0, np.nan))],
                 "payload_deflection": [0.0], "payload_hung": [False], "time": [0.0]}
    while not done.all():
        actions, state = predictor.predict(obs, state=state, episode_start=episode_start,
                                           deterministic=deterministic)
        actions = np.asarray(actions, dtype=np.float32).reshape(k, -1)
        obs, reward, term, trunc, info = venv.step(actions)
        episode_start = np.zeros(k, dtype=bool)
        for i in np.flatnonzero(~done):
            ret[i] += float(reward[i])
            length[i] += 1
            vac_sum[i] += float(_info_value(info, "vacuum", i))
            act_sum[i] += float(_info_value(info, "actuation_cost", i))
            if bool(_info_value(info, "payload_hung", i, False)):
                pay_max[i] = max(pay_max[i], float(_info_value(info, "payload_deflection", i)))
            last[i] = {key: _info_value(info, key, i) for key in
                       ("shape_error", "payload_deflection", "time", "target_index",
                        "payload_mass", "payload_step")}
            if bool(_info_value(info, "unstable", i, False)):
                unstable[i] = True
            if trace is not None and i == 0:
                trace["obs"].append(np.array(obs[0]))
                trace["action"].append(np.clip(actions[0], 0.0, 1.0))
                for key in ("vacuum", "shape_error", "payload_deflection", "payload_hung",
                            "time"):
                    trace[key].append(_info_value(info, key, 0))
            if term[i] or trunc[i]:
                done[i] = True
    episodes = []
    for i in range(k):
        period = float(last[i]["time"]) / max(int(length[i]), 1)
        episodes.append({
            "seed": int(seeds[i]), "return": float(ret[i]), "length": int(length[i]),
            "final_shape_error": float(last[i]["shape_error"]),
            "payload_deflection": float(pay_max[i]),
            "final_payload_deflection": float(last[i]["payload_deflection"]),
            "vacuum_duty": float(vac_sum[i] / max(int(length[i]), 1)),
            "actuation_energy": float(act_sum[i] * period),
            "unstable": bool(unstable[i]),
            "target_index": int(last[i]["target_index"]),
            "payload_mass": float(last[i]["payload_mass"]),
            "payload_step": int(last[i]["payload_step"]),
        })
    out_trace = None
    if trace is not None:
        out_trace = {key: np.asarray(v) for key, v in trace.items()}
        out_trace["observation_structure"] = structure
        out_trace["dim"] = dim
        out_trace["seed"] = int(seeds[0])
        out_trace["payload_step"] = episodes[0]["payload_step"]
    return episodes, out_trace


def _summary(values: list[float]) -> tuple[float, float, float]:
    a = np.asarray(values, dtype=np.float64)
    n = len(a)
    std = float(a.std(ddof=1)) if n > 1 else 0.0
    return float(a.mean()), std, std / math.sqrt(n)


def evaluate(agent: Any, episodes: int, seed: int, env_kwargs: dict[str, Any] | None = None,
             num_envs: int = 1, progress: bool = True, *, model: str | None = None,
             params: dict[str, Any] | None = None, record: bool = False,
             name: str | None = None, env_id: str = "JamSegment-v0",
             deterministic: bool | None = None, expected: bool = False,
             backend: str | None = None, workers: int | None = None,
             address: str | None = None) -> dict[str, Any]:
    """Evaluate one agent on ``episodes`` episodes (episode ``i``: reset seed ``seed + i``).

    ``agent``: a controller name, ``"ppo"`` (with ``model``) or a predictor object (see
    :func:`make_agent`; ``params`` go to the controller). ``env_id``: ``"JamSegment-v0"``
    or ``"JamSegment3D-v0"``; ``env_kwargs``: its arguments. ``num_envs``: episodes per
    batch (results do not depend on it).
    ``deterministic``: for a PPO policy, act with the mean action (True) or with samples of
    its Gaussian (False; the noise of episode ``i`` drawn from its seed, so also
    independent of the batching); None: the run's own choice (hyperparameter
    ``eval_deterministic``, True for runs that predate it). Controllers are deterministic.
    ``expected``: for a PPO policy, act deterministically with the mean of its clipped
    Gaussian, ``E[clip(a)]`` (what the sampled policy applies on average; see
    :func:`agents.residual.clipped_gaussian_mean`) instead of ``clip(mean)``.
    ``record``: also return ``"trace"``, the step-by-step record of episode 0 (observations,
    actions, vacuum, errors) for :func:`plot_episode`.
    ``backend``: ``None`` (default: the batches run here, ``num_envs`` envs on the Numba
    threads), or ``"local"``, ``"ray"`` or ``"serial"``: the batches of ``num_envs``
    episodes are tasks of :mod:`jamgym.sweep`'s backends (``workers`` processes or CPUs,
    ``address`` a Ray cluster's), one Numba thread each; the results are the same as
    here, episode by episode (tested). The agent must then be a name, and a ``model``
    path must be readable where the tasks run.

    Returns a dict: ``agent``, ``episodes``, ``seeds``, ``env_id``, ``env_kwargs``,
    ``physics`` (``"dem"`` or ``"reduced"``: the env's ``model``), ``mean_return``,
    ``std_return`` (sample standard deviation), ``stderr_return``, ``returns``, for each
    metric of the module docstring ``mean_<metric>`` and ``std_<metric>``,
    ``unstable_count``, and ``per_episode`` (one dict per episode).
    """
    from tqdm.auto import tqdm

    from envs.vector import make_vector_env

    if isinstance(episodes, bool) or int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes={episodes!r} must be an integer >= 1")
    if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
        raise ValueError(f"num_envs={num_envs!r} must be an integer >= 1")
    episodes, num_envs = int(episodes), int(num_envs)
    kwargs = dict(env_kwargs or {})
    label = name if name is not None else (agent if isinstance(agent, str)
                                           else type(agent).__name__)
    k = min(num_envs, episodes)
    bar = tqdm(total=episodes, desc=f"evaluate {label}", unit="ep", disable=not progress,
               leave=False)
    if backend is not None:
        try:
            per_episode, trace, flags = _evaluate_on_backend(
                agent, episodes, seed, k, bar, backend, workers, address,
                dict(env_kwargs=kwargs, model=None if model is None else
                     str(Path(model).resolve()), params=params, record=record, name=label,
                     env_id=env_id, deterministic=deterministic, expected=expected))
        finally:
            bar.close()
    else:
        venvs: dict[int, Any] = {k: make_vector_env(k, env_id=env_id, **kwargs)}
        predictor = make_agent(agent, venvs[k], model=model, params=params)
        _set_deterministic(predictor, deterministic, expected)
        flags = {"deterministic": bool(getattr(predictor, "deterministic", True)),
                 "expected": bool(getattr(predictor, "expected", False))}
        per_episode: list[dict[str, Any]] = []
        trace = None
        try:
            for start in range(0, episodes, k):
                seeds = [seed + i for i in range(start, min(start + k, episodes))]
                n = len(seeds)
                if n not in venvs:
                    venvs[n] = make_vector_env(n, env_id=env_id, **kwargs)
                eps, tr = _run_batch(venvs[n], predictor, seeds, record and start == 0)
                per_episode += eps
                trace = tr if tr is not None else trace
                bar.update(n)
        finally:
            bar.close()
            for v in venvs.values():
                v.close()
    returns = [e["return"] for e in per_episode]
    mean, std, stderr = _summary(returns)
    result: dict[str, Any] = {
        "agent": label, "episodes": episodes, "seeds": [seed + i for i in range(episodes)],
        "env_id": env_id, "env_kwargs": _to_jsonable(kwargs),
        "physics": str(kwargs.get("model") or "dem"), "num_envs": num_envs,
        "mean_return": mean, "std_return": std, "stderr_return": stderr, "returns": returns,
    }
    if isinstance(agent, str) and agent != "ppo":
        result["params"] = _to_jsonable(params or {})
    if model is not None:
        result["model"] = str(model)
    result.update(flags)
    for m in METRICS[1:]:
        mu, sd, _ = _summary([e[m] for e in per_episode])
        result[f"mean_{m}"] = mu
        result[f"std_{m}"] = sd
    result["unstable_count"] = int(sum(e["unstable"] for e in per_episode))
    result["per_episode"] = per_episode
    if record:
        result["trace"] = trace
    return result


def evaluate_batch(agent: str, episodes: int, seed: int, **kwargs: Any) -> dict[str, Any]:
    """One task of an evaluation on a backend: :func:`evaluate` of episodes ``seed`` ..
    ``seed + episodes - 1`` in one vector env here (``kwargs``: :func:`evaluate`'s);
    returns their ``per_episode`` records, the ``trace`` (with ``record``) and the
    predictor's ``deterministic`` and ``expected``."""
    r = evaluate(agent, episodes, seed, num_envs=episodes, progress=False, **kwargs)
    return {"per_episode": r["per_episode"], "trace": r.get("trace"),
            "deterministic": r["deterministic"], "expected": r["expected"]}


def _evaluate_on_backend(agent: Any, episodes: int, seed: int, k: int, bar: Any,
                         backend: str, workers: int | None, address: str | None,
                         kwargs: dict[str, Any]) -> tuple[list, Any, dict[str, bool]]:
    """:func:`evaluate`'s batches of ``k`` episodes as tasks of a :mod:`jamgym.sweep`
    backend; (per-episode records in seed order, the trace of episode 0, the flags). A
    failed task raises (no episode is dropped silently)."""
    from jamgym.sweep import TaskFailed, map_functions

    if not isinstance(agent, str):
        raise TypeError(f"backend={backend!r} runs agents by name (a controller or 'ppo'), "
                        f"got a {type(agent).__name__} object")
    starts = list(range(0, episodes, k))
    payloads = [{"function": "agents.evaluate:evaluate_batch",
                 "kwargs": dict(kwargs, agent=agent, seed=seed + s,
                                episodes=min(k, episodes - s),
                                record=bool(kwargs["record"]) and s == 0)}
                for s in starts]
    parts: dict[int, dict[str, Any]] = {}
    try:
        for i, result in map_functions(payloads, backend, workers, address):
            parts[i] = result
            bar.update(payloads[i]["kwargs"]["episodes"])
    except TaskFailed as err:
        i, out = err.index, err.outcome
        raise RuntimeError(f"evaluate: the batch of seeds {seed + starts[i]}.."
                           f"{seed + starts[i] + payloads[i]['kwargs']['episodes'] - 1}"
                           f" failed on {backend!r}: {out['error']}\n"
                           f"{out.get('traceback', '')}") from None
    per_episode = [e for i in range(len(starts)) for e in parts[i]["per_episode"]]
    flags = {"deterministic": bool(parts[0]["deterministic"]),
             "expected": bool(parts[0]["expected"])}
    return per_episode, parts[0]["trace"], flags


def evaluate_agents(agents: list[Any], episodes: int, seed: int,
                    env_kwargs: dict[str, Any] | None = None, num_envs: int = 1,
                    progress: bool = True, *, model: str | None = None,
                    params: dict[str, dict[str, Any]] | None = None,
                    record: bool = False, env_id: str = "JamSegment-v0",
                    deterministic: bool | None = None, expected: bool = False,
                    backend: str | None = None, workers: int | None = None,
                    address: str | None = None) -> dict[str, dict[str, Any]]:
    """:func:`evaluate` each agent on the same seeds; ``{name: result}`` in order.
    ``params``: controller name -> its constructor parameters; ``deterministic`` and
    ``expected``: for ``ppo``; ``backend``, ``workers``, ``address``: where the batches
    run (see :func:`evaluate`)."""
    out: dict[str, dict[str, Any]] = {}
    for agent in agents:
        label = agent if isinstance(agent, str) else type(agent).__name__
        out[label] = evaluate(agent, episodes, seed, env_kwargs, num_envs, progress,
                              model=model, params=(params or {}).get(label), record=record,
                              name=label, env_id=env_id, deterministic=deterministic,
                              expected=expected, backend=backend, workers=workers,
                              address=address)
    return out


_COLUMNS = (("return", "return", "{:.3f}"), ("final shape err [L]", "final_shape_error",
                                              "{:.4f}"),
            ("max payload defl [L]", "payload_deflection", "{:.4f}"),
            ("vacuum duty", "vacuum_duty", "{:.3f}"),
            ("act. energy [s]", "actuation_energy", "{:.4f}"))


def format_table(results: dict[str, dict[str, Any]]) -> str:
    """A plain-text table, one row per agent: mean +- std of each metric, unstable count."""
    head = ["agent"] + [c[0] for c in _COLUMNS] + ["unstable"]
    rows = []
    for name, r in results.items():
        row = [name]
        for _, key, fmt in _COLUMNS:
            row.append(f"{fmt.format(r[f'mean_{key}'])} ± {fmt.format(r[f'std_{key}'])}")
        row.append(f"{r['unstable_count']}/{r['episodes']}")
        rows.append(row)
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows, strict=True)]
    line = "  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))
    out = [line, "-" * len(line)]
    out += ["  ".join(str(x).ljust(w) for x, w in zip(row, widths, strict=True))
            for row in rows]
    return "\n".join(out)


def paired_differences(results: dict[str, dict[str, Any]], reference: str | None = None
                       ) -> tuple[str, dict[str, dict[str, float]]]:
    """Each agent's return minus ``reference``'s, episode by episode (the same reset seeds):
    ``(reference, {agent: {"mean", "stderr", "wins", "episodes"}})``.

    ``stderr`` is the standard error of the mean paired difference (sample std / sqrt(n));
    ``wins`` counts the episodes the agent scored higher. ``reference`` defaults to the
    controller (not ``ppo``) with the best mean return. Pairing removes the spread that
    the episodes' different targets and payloads put into every agent alike, so it
    resolves far smaller differences than the agents' own standard errors.
    """
    names = list(results)
    if reference is None:
        pool = [n for n in names if not n.startswith("ppo")] or names
        reference = max(pool, key=lambda n: results[n]["mean_return"])
    if reference not in results:
        raise ValueError(f"reference={reference!r} is not one of {', '.join(map(repr, names))}")
    ref = results[reference]
    base = np.asarray(ref["returns"], dtype=float)
    out: dict[str, dict[str, float]] = {}
    for name in names:
        r = results[name]
        if list(r["seeds"]) != list(ref["seeds"]):
            raise ValueError(f"{name!r} and {reference!r} ran on different seeds: "
                             "paired differences need the same episodes")
        d = np.asarray(r["returns"], dtype=float) - base
        se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan
        out[name] = {"mean": float(d.mean()), "stderr": se, "wins": int((d > 0).sum()),
                     "episodes": len(d)}
    return reference, out


def format_paired(results: dict[str, dict[str, Any]], reference: str | None = None) -> str:
    """:func:`paired_differences` as text lines."""
    ref, diffs = paired_differences(results, reference)
    lines = [f"return minus {ref}'s, paired by episode (mean ± standard error, wins):"]
    for name, d in diffs.items():
        if name != ref:
            lines.append(f"  {name}: {d['mean']:+.3f} ± {d['stderr']:.3f} "
                         f"({d['wins']}/{d['episodes']})")
    return "\n".join(lines)


def write_results(results: dict[str, dict[str, Any]], out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``results.json`` (every field but the traces), ``results.csv`` (one row per
    agent: the summary fields) and ``episodes.csv`` (one row per agent and episode, floats
    to the last bit: :func:`write_episodes`) in ``out_dir``; returns the first two paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clean = {name: {k: v for k, v in r.items() if k != "trace"} for name, r in results.items()}
    jpath = out / "results.json"
    jpath.write_text(json.dumps(_to_jsonable(clean), indent=2) + "\n")
    fields = ["agent", "episodes", "seed", "mean_return", "std_return", "stderr_return"]
    for m in METRICS[1:]:
        fields += [f"mean_{m}", f"std_{m}"]
    fields.append("unstable_count")
    cpath = out / "results.csv"
    with cpath.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in clean.values():
            w.writerow({**{k: r[k] for k in fields if k in r}, "seed": r["seeds"][0]})
    write_episodes(clean, out / "episodes.csv")
    return jpath, cpath


def write_episodes(results: dict[str, dict[str, Any]], path: str | Path) -> Path:
    """Write one CSV row per agent and episode (``agent``, then every per-episode field:
    seed, return, length, metrics, target, payload) of ``results`` to ``path``: the table
    to compare with another run episode by episode."""
    rows = [{"agent": name, **ep} for name, r in results.items()
            for ep in r.get("per_episode", [])]
    fields = ["agent"] + list(dict.fromkeys(k for row in rows for k in row if k != "agent"))
    path = Path(path)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for row in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    return path


def plot_episode(trace: dict[str, Any], path: str | Path, title: str = "") -> Path:
    """PNG of one recorded episode (``evaluate(..., record=True)["trace"]``): target and
    actual centreline at a few times, the tip's lateral offset against its target, the shape
    error and payload deflection, and the vacuum (command, actual) and actuation. 3D
    (``trace["dim"] == 3``): the centreline's lateral offset along the target tip's
    direction, the tip's n1 and n2, and every tendon."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    s = trace["observation_structure"]
    dim = int(trace.get("dim", 2))
    obs = np.asarray(trace["obs"])
    n_steps = len(obs) - 1
    pos = obs[:, s["positions"]].reshape(len(obs), -1, dim)
    tgt = obs[0, s["target"]].reshape(-1, dim)
    t = np.asarray(trace["time"], dtype=float)
    act = np.asarray(trace["action"]).reshape(n_steps, -1)
    if dim == 3:  # (s, lateral offset along the target tip's direction)
        u = tgt[-1, 1:] / max(float(np.linalg.norm(tgt[-1, 1:])), 1e-12)
        pos = np.stack([pos[..., 0], pos[..., 1:] @ u], axis=-1)
        tips_3d, tgt_tip_3d = obs[:, s["positions"]].reshape(len(obs), -1, 3)[:, -1], tgt[-1]
        tgt = np.stack([tgt[:, 0], tgt[:, 1:] @ u], axis=-1)
    fig = Figure(figsize=(11, 7.5), dpi=100)
    FigureCanvasAgg(fig)
    axs = fig.subplots(2, 2)
    ax = axs[0, 0]
    ax.plot(np.r_[0.0, tgt[:, 0]], np.r_[0.0, tgt[:, 1]], "k--", lw=2, label="target")
    snaps = sorted({int(round(f * n_steps)) for f in (0.0, 0.1, 0.25, 0.5, 0.75, 1.0)})
    cmap = matplotlib.colormaps["viridis"]
    for j, k in enumerate(snaps):
        ax.plot(np.r_[0.0, pos[k, :, 0]], np.r_[0.0, pos[k, :, 1]], "-",
                color=cmap(j / max(len(snaps) - 1, 1)), label=f"t = {t[k]:.2f} s")
    ax.set_xlabel("axial s / L (from the base)")
    ax.set_ylabel("lateral n / L (scale exaggerated)" if dim == 2 else
                  "lateral / L along the target tip's direction")
    ax.set_title("centreline")
    ax.legend(fontsize=7, loc="upper left")
    pay_t = None
    hung = np.asarray(trace["payload_hung"], dtype=bool)
    if hung.any():
        pay_t = t[int(np.argmax(hung))]
    ax = axs[0, 1]
    if dim == 2:
        ax.plot(t, pos[:, -1, 1], label="tip n / L")
        ax.axhline(tgt[-1, 1], color="k", ls="--", lw=1, label="target tip n / L")
    else:
        for c, name in ((1, "n1"), (2, "n2")):
            line, = ax.plot(t, tips_3d[:, c], label=f"tip {name} / L")
            ax.axhline(tgt_tip_3d[c], color=line.get_color(), ls="--", lw=1,
                       label=f"target tip {name} / L")
    ax.plot(t, pos[:, -1, 0] - pos[0, -1, 0], label="tip s - s(0) / L")
    ax.set_title("tip trajectory")
    ax = axs[1, 0]
    ax.plot(t, trace["shape_error"], label="shape error / L")
    ax.plot(t, trace["payload_deflection"], label="payload deflection / L")
    ax.set_title("errors")
    ax = axs[1, 1]
    ta = t[1:]
    ax.step(ta, act[:, 0], where="post", label="vacuum command")
    ax.plot(t, trace["vacuum"], label="vacuum (actual)")
    if act.shape[1] == 2:
        ax.step(ta, act[:, 1], where="post", label="actuation")
    else:
        for k in range(1, act.shape[1]):
            ax.step(ta, act[:, k], where="post", label=f"tendon {k}")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title("inputs")
    for ax in (axs[0, 1], axs[1, 0], axs[1, 1]):
        if pay_t is not None:
            ax.axvline(pay_t, color="grey", ls=":", lw=1, label="payload hung")
        ax.set_xlabel("time [s]")
        ax.legend(fontsize=7)
    fig.suptitle(title or f"episode seed {trace['seed']}")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def record_video(agent: Any, seed: int, path: str | Path,
                 env_kwargs: dict[str, Any] | None = None, *, model: str | None = None,
                 params: dict[str, Any] | None = None, fps: int | None = None,
                 env_id: str = "JamSegment-v0", deterministic: bool | None = None,
                 expected: bool = False) -> Path:
    """GIF of one episode (reset seed ``seed``) from the env's ``rgb_array`` frames,
    written with matplotlib's ``PillowWriter``; ``deterministic`` and ``expected`` as in
    :func:`evaluate`."""
    import gymnasium
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    import jamgym  # noqa: F401  (registers the ids)

    env = gymnasium.make(env_id, render_mode="rgb_array", **(env_kwargs or {}))
    try:
        predictor = make_agent(agent, env, model=model, params=params)
        _set_deterministic(predictor, deterministic, expected)
        det = _start_episodes(predictor, [seed])
        obs, _ = env.reset(seed=seed)
        frames = [env.render()]
        state, start, done = None, True, False
        while not done:
            action, state = predictor.predict(obs, state=state,
                                              episode_start=np.array([start]),
                                              deterministic=det)
            start = False
            obs, _, term, trunc, _ = env.step(np.asarray(action, dtype=np.float32))
            frames.append(env.render())
            done = term or trunc
        fps = fps or int(env.metadata.get("render_fps", 50))
    finally:
        env.close()
    h, w = frames[0].shape[:2]
    fig = Figure(figsize=(w / 100, h / 100), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    im = ax.imshow(frames[0])

    def update(i: int):
        im.set_data(frames[i])
        return (im,)

    anim = FuncAnimation(fig, update, frames=len(frames), blit=True)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(str(path), writer=PillowWriter(fps=min(fps, 50)))
    return path


# ---------------------------------------------------------------------- command line
def _prepare(args: argparse.Namespace) -> dict[str, Any]:
    """Check every input and output of ``jamgym evaluate`` before any episode runs (raises
    one of :data:`agents._cliutil.INPUT_ERRORS`); what the run needs."""
    from agents._cliutil import UsageError, prepare_out
    from jamgym._checks import check_int

    agents: list[str] = []
    for a in args.agent:
        if a == "all":
            agents += [n for n in AGENTS if n != "ppo" or args.model is not None]
        else:
            agents.append(a)
    agents = list(dict.fromkeys(agents))
    if "ppo" in agents and args.model is None:
        raise UsageError("--agent ppo needs --model PATH (a run directory or a model .zip)")
    if args.model is not None and not Path(args.model).exists():
        raise UsageError(f"--model {args.model!r} does not exist (a run directory or a "
                         "model .zip)")
    check_int("--episodes", args.episodes, 1, None)
    check_int("--num-envs", args.num_envs, 1, None)
    check_int("--seed", args.seed, 0, None)
    if args.backend is None and (args.workers is not None or args.address is not None):
        raise UsageError("--workers and --address need --backend local|ray|serial")
    if args.address is not None and args.backend != "ray":
        raise UsageError(f"--address is for --backend ray, not {args.backend!r}")
    if args.backend is not None:
        from agents.studies import _check_workers

        _check_workers(args)
    # the training command's parsers (no torch)
    from agents.train import (
        ENV_ID,
        REDUCED_ENV_IDS,
        parse_env_kwargs,
        physics_of,
        run_config,
        with_physics,
    )

    cfg = run_config(args.model) if args.model is not None else None
    env_id = args.env
    if env_id is None:  # a trained policy's own env, else the default
        env_id = (cfg or {}).get("env_id", ENV_ID)
    try:
        env_kwargs = parse_env_kwargs(args.env_kwargs, env_id)
    except (TypeError, ValueError) as err:
        raise UsageError(f"--env-kwargs: {err}") from None
    physics = args.physics
    if physics is None and "model" not in env_kwargs and cfg and env_id in REDUCED_ENV_IDS:
        physics = physics_of(cfg.get("env_kwargs"))  # the --model run's own physics
    try:
        env_kwargs = with_physics(env_kwargs, physics, env_id)
    except ValueError as err:
        raise UsageError(f"--physics: {err}") from None
    if "ppo" in agents:  # before building any env (a 3D one takes a minute)
        _check_model_fits(args, env_id, env_kwargs, cfg)
    try:
        params = json.loads(args.params) if args.params else {}
    except json.JSONDecodeError as err:
        raise UsageError(f"--params {args.params!r} is not valid JSON: {err}") from None
    if not isinstance(params, dict) or not all(isinstance(v, dict) for v in params.values()):
        raise UsageError(f"--params {args.params!r} must be a JSON object "
                         "{agent: {parameter: value}}")
    unknown = [k for k in params if k not in agents]
    if unknown:
        raise UsageError(f"--params names {', '.join(map(repr, unknown))}, not an evaluated "
                         f"agent ({', '.join(map(repr, agents))})")
    files = ["results.json", "results.csv", "episodes.csv"]
    files += [f"episode_{n}.png" for n in agents] if args.plot else []
    files += [f"episode_{n}.gif" for n in agents] if args.video else []
    out = prepare_out(args.out, files, overwrite=args.overwrite)
    # the env and every agent once, so that a bad config or controller parameter is an
    # input error now, not a traceback after the other agents' episodes
    from envs.vector import make_vector_env

    try:
        venv = make_vector_env(1, env_id=env_id, **env_kwargs)
    except (TypeError, ValueError) as err:
        raise UsageError(f"--env-kwargs: {err}") from None
    try:
        for name in agents:
            try:
                make_agent(name, venv, model=args.model, params=params.get(name))
            except (TypeError, ValueError) as err:
                what = "--model" if name == "ppo" else f"--params for {name!r}"
                raise UsageError(f"{what}: {err}") from None
    finally:
        venv.close()
    trained = physics_of(cfg.get("env_kwargs")) if cfg and "ppo" in agents else None
    return {"agents": agents, "env_id": env_id, "env_kwargs": env_kwargs, "params": params,
            "out": out, "trained_physics": trained}


def _run(args: argparse.Namespace) -> int:
    from agents._cliutil import INPUT_ERRORS, usage_error

    try:
        plan = _prepare(args)
    except INPUT_ERRORS as err:
        return usage_error("evaluate", err)
    agents, env_id, env_kwargs, params = (plan[k] for k in ("agents", "env_id", "env_kwargs",
                                                            "params"))
    results = evaluate_agents(agents, args.episodes, args.seed, env_kwargs, args.num_envs,
                              progress=not args.no_progress, model=args.model, params=params,
                              record=args.plot, env_id=env_id,
                              deterministic=args.deterministic, expected=args.expected,
                              backend=args.backend, workers=args.workers,
                              address=args.address)
    print(f"{env_id}: {args.episodes} episodes per agent, reset seeds {args.seed}.."
          f"{args.seed + args.episodes - 1}; mean ± std over episodes")
    trained = plan["trained_physics"]
    if trained is not None:  # the physics the --model policy was trained on, in the results
        results["ppo"]["trained_physics"] = trained
    print(f"physics: {physics_label(env_kwargs)}" + (
        f" (the --model policy was trained on: {physics_label({'model': trained})})"
        if trained is not None else ""))
    print(format_table(results))
    if len(results) > 1:
        print(format_paired(results))
    jpath, cpath = write_results(results, plan["out"])
    print(f"wrote {jpath} and {cpath}")
    for name, r in results.items():
        if args.plot:
            p = plot_episode(r["trace"], plan["out"] / f"episode_{name}.png",
                             title=f"{name}, seed {args.seed}")
            print(f"wrote {p}")
        if args.video:
            p = record_video(name, args.seed, plan["out"] / f"episode_{name}.gif",
                             env_kwargs, model=args.model, params=params.get(name),
                             env_id=env_id, deterministic=args.deterministic,
                             expected=args.expected)
            print(f"wrote {p}")
    return 0


def physics_label(env_kwargs: dict[str, Any]) -> str:
    """What the env arguments simulate: the DEM, or the reduced-order segment."""
    if env_kwargs.get("model") == "reduced":
        from agents.train import _make_env_kwargs
        from envs.jam_segment import is_calibrated
        from jamgym import SegmentConfig

        calibrated = is_calibrated(_make_env_kwargs(env_kwargs).get("config")
                                   or SegmentConfig())
        return "reduced-order segment (" + ("calibrated on the DEM default, docs/reduced.md"
                                            if calibrated else "uncalibrated placeholders") + ")"
    return "DEM"


def _check_model_fits(args: argparse.Namespace, env_id: str, env_kwargs: dict[str, Any],
                      cfg: dict[str, Any] | None) -> None:
    """An argparse error (exit status 2) unless the --model policy's observation and action
    spaces are those of ``env_id`` with ``env_kwargs``: checked without building the env."""
    from agents.train import _env_class, policy_spaces, space_mismatch

    try:
        policy = policy_spaces(args.model)
    except (FileNotFoundError, KeyError, ValueError) as err:
        args._parser.error(f"--model {args.model}: {err}")
    differs = space_mismatch(policy, _env_class(env_id).spaces_for(**env_kwargs))
    if differs:
        trained = (cfg or {}).get("env_id")
        on = f" (trained on {trained}" + (f" with env_kwargs {cfg.get('env_kwargs')}"
                                           if cfg and cfg.get("env_kwargs") else "") + ")" \
            if trained else ""
        args._parser.error(f"--model {args.model}{on} does not fit --env {env_id}"
                           + (" with these --env-kwargs" if args.env_kwargs else "")
                           + f": {differs}")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``evaluate`` subcommand."""
    from agents.train import ENV_IDS

    p = sub.add_parser("evaluate", help="evaluate controllers or a PPO policy on JamSegment-v0 "
                       "(or --env)", description=__doc__.split("\n\n")[0])
    p.add_argument("--env", choices=list(ENV_IDS), default=None,
                   help="environment id (default: the --model run's, else JamSegment-v0)")
    p.add_argument("--agent", action="append", required=True,
                   choices=list(AGENTS) + ["all"],
                   help="agent to evaluate (repeat for several; 'all': every controller, and "
                        "ppo when --model is given)")
    p.add_argument("--model", default=None,
                   help="PPO run directory or model .zip (for --agent ppo)")
    p.add_argument("--physics", choices=["dem", "reduced"], default=None,
                   help="the segment model: dem (the DEM) or reduced (the fast reduced-order "
                        "segment, planar and 3D; fitted to the DEM default); default: "
                        "the --model run's, else dem")
    p.add_argument("--episodes", type=int, default=10, help="episodes per agent")
    p.add_argument("--seed", type=int, default=0, help="reset seed of episode 0 (i: seed+i)")
    p.add_argument("--num-envs", type=int, default=1,
                   help="episodes run in parallel (with --backend: episodes per task)")
    p.add_argument("--backend", choices=("local", "ray", "serial"), default=None,
                   help="spread the batches of --num-envs episodes over the sweep backends: "
                        "local processes, a Ray cluster, or this process (default: none, "
                        "the batches run here on the Numba threads); the same results")
    p.add_argument("--workers", type=int, default=None,
                   help="with --backend: worker processes (local) or CPUs of a local Ray "
                        "instance (default: all cores)")
    p.add_argument("--address", default=None,
                   help="with --backend ray: the cluster's address ('auto' or host:port)")
    p.add_argument("--out", default="out/evaluate",
                   help="output folder (results.json, results.csv, episodes.csv, plots)")
    p.add_argument("--env-kwargs", default=None,
                   help='the env\'s arguments as JSON, e.g. \'{"episode_length": 20}\'')
    p.add_argument("--params", default=None,
                   help='controller parameters as JSON, e.g. \'{"pid": {"kp": 2.0}}\'')
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--deterministic", dest="deterministic", action="store_const",
                      const=True, default=None,
                      help="ppo acts with its mean action (default: as the run evaluated)")
    mode.add_argument("--stochastic", dest="deterministic", action="store_const",
                      const=False, help="ppo samples its actions (noise seeded per episode)")
    mode.add_argument("--expected", action="store_true",
                      help="ppo acts with the mean of its clipped Gaussian, E[clip(a)], "
                           "deterministically (not clip(mean))")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the results of an earlier run in --out (default: refuse)")
    p.add_argument("--plot", action="store_true", help="PNG of the first episode per agent")
    p.add_argument("--video", action="store_true", help="GIF of the first episode per agent")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run, _parser=p)
