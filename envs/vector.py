"""The native vector environments of ``JamSegment-v0`` and ``JamSegment3D-v0``: N segments
stepped in one call.

``gymnasium.make_vec("JamSegment-v0", num_envs=N, **kwargs)`` returns a
:class:`JamSegmentVectorEnv` (the registered ``vector_entry_point``;
``"JamSegment3D-v0"``: a :class:`JamSegment3DVectorEnv`, the same over
:class:`envs.jam_segment3d.JamSegment3DEnv`). Each control step it
runs the physics of all N segments in one compiled call (:func:`jamgym.world.step_worlds`;
with ``model="reduced"``: :func:`jamgym.step_reduced`, one call per vacuum sub-interval),
one segment per thread, in parallel over the cores Numba uses (``numba.set_num_threads``
or ``NUMBA_NUM_THREADS``). Each sub-environment is a full :class:`JamSegmentEnv` whose
physics is advanced by the batch instead of by its own ``step``, so the vector env returns
exactly (bit for bit) what N single environments, or Gymnasium's ``SyncVectorEnv`` over
them, return: same observations, rewards, terminations, truncations and infos, with
Gymnasium's autoreset semantics (``autoreset_mode``: ``NEXT_STEP`` by default, or
``SAME_STEP``, or ``DISABLED``).

:func:`make_vector_env` is the one entry point the agents use.
"""

from __future__ import annotations

from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array, iterate

from jamgym import SimulationError, step_reduced
from jamgym._checks import check_int
from jamgym.world import step_worlds

from .jam_segment import JamSegmentEnv
from .jam_segment3d import JamSegment3DEnv

__all__ = ["JamSegmentVectorEnv", "JamSegment3DVectorEnv", "ENV_IDS", "make_vector_env"]


class JamSegmentVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`envs.jam_segment.JamSegmentEnv` (same arguments).

    Arguments: ``num_envs`` (>= 1), ``autoreset_mode`` (a Gymnasium ``AutoresetMode`` or its
    value), ``max_episode_steps`` (an extra time limit, applied as Gymnasium's
    ``TimeLimit`` wrapper would: truncation once a sub-environment has taken that many
    steps; ``None``, the default and what the registered ids pass: only the env's own
    ``episode_length``), ``copy`` (return copies of
    the observation batch), and every :class:`JamSegmentEnv` keyword argument.

    ``reset(seed=s)`` seeds sub-environment ``i`` with ``s + i`` (a list gives one seed
    each); ``options`` go to every sub-environment, except ``reset_mask`` (a boolean
    array): only those sub-environments are reset. ``info`` is Gymnasium's dict of arrays
    with ``_key`` masks; ``SAME_STEP`` adds ``final_obs`` and ``final_info``.
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    #: the class of the sub-environments
    env_class: type[JamSegmentEnv] = JamSegmentEnv

    def __init__(self, num_envs: int = 1, *,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 max_episode_steps: int | None = None, copy: bool = True,
                 **env_kwargs: Any) -> None:
        self.num_envs = check_int("num_envs", num_envs, 1, None)
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode={autoreset_mode!r} is not one of "
                             f"{[m.value for m in AutoresetMode]}") from None
        self.max_episode_steps = None if max_episode_steps is None else \
            check_int("max_episode_steps", max_episode_steps, 1, None)
        self.copy = bool(copy)
        first = self.env_class(**env_kwargs)
        self.envs = [first] + [self.env_class(**env_kwargs) for _ in range(self.num_envs - 1)]
        self.render_mode = first.render_mode
        self.observation_structure = dict(first.observation_structure)
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {**first.metadata, "autoreset_mode": self.autoreset_mode}
        self._observations = create_empty_array(self.single_observation_space,
                                                n=self.num_envs, fn=np.zeros)
        self._env_obs: list[Any] = [None] * self.num_envs
        self._rewards = np.zeros(self.num_envs, dtype=np.float64)
        self._terminations = np.zeros(self.num_envs, dtype=np.bool_)
        self._truncations = np.zeros(self.num_envs, dtype=np.bool_)
        self._autoreset_envs = np.zeros(self.num_envs, dtype=np.bool_)
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)
        cfg = first.config
        #: the sub-environments' physics, ``"dem"`` or ``"reduced"`` (their ``model``)
        self.model = first.model
        # the pressure jamming model only changes the world's pressure within a step: the
        # whole control step then runs as one batched call with a pressure schedule (the
        # reduced segment's law depends on the vacuum: one call per chunk, as "stiffness")
        self._pressure_model = cfg.jamming_model == "pressure" and self.model == "dem"
        self._p_max = cfg.p_max if cfg.sleeve else 0.0

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed: a list of seeds must have num_envs={self.num_envs} "
                                 f"entries, got {len(seeds)}")
        opts = dict(options or {})
        mask = opts.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=np.bool_)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError("options['reset_mask'] must be a boolean array of shape "
                                 f"({self.num_envs},) with at least one True, got {mask!r}")
        infos: dict[str, Any] = {}
        for i in np.flatnonzero(mask):
            self._env_obs[i], info = self._reset_one(i, seeds[i], opts or None)
            infos = self._add_info(infos, info, i)
        self._terminations[mask] = False
        self._truncations[mask] = False
        self._autoreset_envs[mask] = False
        self._observations = concatenate(self.single_observation_space, self._env_obs,
                                         self._observations)
        return (deepcopy(self._observations) if self.copy else self._observations), infos

    def _reset_one(self, i: int, seed: int | None = None,
                   options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        self._elapsed[i] = 0
        return self.envs[i].reset(seed=seed, options=options)

    # ------------------------------------------------------------------ step
    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                     dict[str, Any]]:
        shape = np.shape(actions)
        if shape != self.action_space.shape:
            raise ValueError(f"actions must have shape {self.action_space.shape} (num_envs="
                             f"{self.num_envs} actions of shape "
                             f"{self.single_action_space.shape}), got shape {shape}")
        acts = list(iterate(self.action_space, np.asarray(actions)))
        mode = self.autoreset_mode
        if mode == AutoresetMode.DISABLED and self._autoreset_envs.any():
            raise RuntimeError("autoreset_mode=DISABLED: reset the finished sub-environments "
                               f"{np.flatnonzero(self._autoreset_envs).tolist()} (reset with "
                               "options={'reset_mask': ...}) before stepping")
        stepping = [i for i in range(self.num_envs)
                    if not (mode == AutoresetMode.NEXT_STEP and self._autoreset_envs[i])]
        results = self._step_physics(stepping, acts)
        infos: dict[str, Any] = {}
        for i in range(self.num_envs):
            if i not in results:  # NEXT_STEP: the env finished last step, reset it now
                self._env_obs[i], info = self._reset_one(i)
                self._rewards[i] = 0.0
                self._terminations[i] = False
                self._truncations[i] = False
            else:
                obs, reward, term, trunc, info = results[i]
                self._elapsed[i] += 1
                if self.max_episode_steps is not None and \
                        self._elapsed[i] >= self.max_episode_steps:
                    trunc = True
                self._env_obs[i] = obs
                self._rewards[i] = reward
                self._terminations[i] = term
                self._truncations[i] = trunc
                if mode == AutoresetMode.SAME_STEP and (term or trunc):
                    infos = self._add_info(infos, {"final_obs": obs, "final_info": info}, i)
                    self._env_obs[i], info = self._reset_one(i)
            infos = self._add_info(infos, info, i)
        self._observations = concatenate(self.single_observation_space, self._env_obs,
                                         self._observations)
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return (deepcopy(self._observations) if self.copy else self._observations,
                np.copy(self._rewards), np.copy(self._terminations),
                np.copy(self._truncations), infos)

    def _step_physics(self, idx: list[int], acts: list) -> dict[int, tuple]:
        """Step sub-environments ``idx`` with their actions: one batched physics call."""
        if not idx:
            return {}
        envs = [self.envs[i] for i in idx]
        ua = [e._begin_step(acts[i]) for i, e in zip(idx, envs, strict=True)]
        plans = [e._vacuum_plan(u) for e, (u, _) in zip(envs, ua, strict=True)]
        chunks = [n for n, _, _ in plans[0]]
        worlds = [e.segment.world for e in envs] if self.model == "dem" else []
        errors: list[SimulationError | None]
        # pressure model: the chunk each env stopped in (len(chunks): none)
        reached = [len(chunks)] * len(envs)
        if self._pressure_model:
            pressure = np.array([[m * self._p_max for _, m, _ in p] for p in plans])
            steps0 = [w.steps for w in worlds]
            errors = step_worlds(worlds, chunks, pressure)
            ends = np.cumsum(chunks)
            for k, err in enumerate(errors):
                if err is not None:
                    reached[k] = int(np.searchsorted(ends, worlds[k].steps - steps0[k],
                                                     side="right"))
        else:  # the stiffness model and the reduced segment: one call per chunk
            errors = [None] * len(envs)
            for c in range(len(chunks)):
                live = [k for k in range(len(envs)) if errors[k] is None]
                for k in live:
                    envs[k].segment.set_vacuum(plans[k][c][1])
                if self.model == "reduced":
                    errs = step_reduced([envs[k].segment for k in live], chunks[c])
                else:
                    errs = step_worlds([worlds[k] for k in live], [chunks[c]])
                for k, err in zip(live, errs, strict=True):
                    if err is not None:
                        errors[k] = err
                    else:
                        envs[k]._vacuum = plans[k][c][2]
        out = {}
        for k, (i, e) in enumerate(zip(idx, envs, strict=True)):
            plan = plans[k]
            c = reached[k]
            if self._pressure_model:
                # as the single env leaves it: the level held over the last chunk run (or
                # the one that failed), the lag state at the end of the last good chunk
                e.segment.set_vacuum(plan[min(c, len(plan) - 1)][1])
                if c > 0:
                    e._vacuum = plan[c - 1][2]
            out[i] = e._fail(errors[k]) if errors[k] is not None else e._finish_step(ua[k][1])
        return out

    # ------------------------------------------------------------------ the rest of the API
    def render(self) -> tuple[np.ndarray | None, ...] | None:
        """A tuple with each sub-environment's frame (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn(f"{type(self).__name__}.render() without a render_mode: pass "
                            "render_mode='rgb_array'")
            return None
        return tuple(e.render() for e in self.envs)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Call (or read) ``name`` on every sub-environment."""
        out = []
        for e in self.envs:
            f = getattr(e, name)
            out.append(f(*args, **kwargs) if callable(f) else f)
        return tuple(out)

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """Attribute ``name`` of every sub-environment."""
        return tuple(getattr(e, name) for e in self.envs)

    def set_attr(self, name: str, values: list[Any] | tuple[Any, ...] | Any) -> None:
        """Set attribute ``name`` on every sub-environment (one value each, or the same)."""
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"set_attr: {len(values)} values for num_envs={self.num_envs}")
        for e, v in zip(self.envs, values, strict=True):
            setattr(e, name, v)

    def close_extras(self, **kwargs: Any) -> None:
        for e in self.envs:
            e.close()


class JamSegment3DVectorEnv(JamSegmentVectorEnv):
    """``num_envs`` copies of :class:`envs.jam_segment3d.JamSegment3DEnv` (same arguments),
    batched exactly as :class:`JamSegmentVectorEnv` batches ``JamSegment-v0``."""

    env_class = JamSegment3DEnv


#: the env ids with a native vector env
ENV_IDS = ("JamSegment-v0", "JamSegment-v1", "JamSegment3D-v0")


def make_vector_env(num_envs: int, *, autoreset_mode: str | AutoresetMode =
                    AutoresetMode.NEXT_STEP, env_id: str = "JamSegment-v0",
                    **env_kwargs: Any) -> gym.vector.VectorEnv:
    """``num_envs`` copies of ``env_id`` (``"JamSegment-v0"`` or ``"JamSegment3D-v0"``; same
    kwargs), the native batched vector env (as ``gymnasium.make_vec``; episodes end after
    ``episode_length`` steps, the ids register no other time limit).

    ``autoreset_mode``: Gymnasium's ``AutoresetMode`` (``NEXT_STEP`` default, or
    ``SAME_STEP``: the returned observation of a finished env is the first of its next
    episode and the final one is in ``info["final_obs"]``).
    """
    import jamgym  # noqa: F401  (registers the ids)

    if env_id not in ENV_IDS:
        raise ValueError(f"env_id={env_id!r} is not one of {', '.join(map(repr, ENV_IDS))}")
    return gym.make_vec(env_id, num_envs=num_envs,
                        autoreset_mode=AutoresetMode(autoreset_mode), **env_kwargs)
