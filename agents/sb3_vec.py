"""A Stable-Baselines3 ``VecEnv`` over a Gymnasium vector env of ``JamSegment-v0`` or
``JamSegment3D-v0`` (any ``Box`` action shape).

:class:`GymVecEnvAdapter` steps a Gymnasium ``VectorEnv`` (``SAME_STEP`` autoreset, as
:func:`envs.vector.make_vector_env` makes it) in one call per step, without a Python process
per environment, and translates its results to SB3's conventions:

- ``done = terminated | truncated``; the returned observation of a finished env is already
  the first of its next episode, and its final observation (``info["final_obs"][i]``) is in
  ``infos[i]["terminal_observation"]``;
- ``infos[i]["TimeLimit.truncated"]`` is ``truncated and not terminated`` (SB3 bootstraps the
  value there);
- Gymnasium's dict of arrays (with ``_key`` masks) becomes SB3's list of dicts: each env's
  scalar info keys as Python scalars; for a finished env they are those of its last step
  (``final_info``), and the info of the reset that followed goes to ``reset_infos[i]``;
- seeds set with :meth:`seed` (``seed + i`` for env ``i``, SB3's rule) are passed to the next
  :meth:`reset` only.

With ``rescale_actions=True`` the adapter's action space is ``Box(-1, 1)`` of the env's
action shape, mapped affinely onto the env's bounds (so that a fresh Gaussian policy, whose
mean starts at 0, starts in the middle of the env's range instead of on its lower bound).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

__all__ = ["GymVecEnvAdapter", "make_sb3_vec_env", "to_env_action"]


def to_env_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map an action in ``[-1, 1]`` (clipped) affinely onto ``[low, high]``."""
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    return (low + 0.5 * (a + 1.0) * (high - low)).astype(np.float32)


def _scalar(value: Any) -> Any:
    """A NumPy scalar as a Python scalar; arrays are copied, other objects kept."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.copy()
    return value


def _env_info(infos: dict[str, Any], i: int, skip: Iterable[str] = ()) -> dict[str, Any]:
    """Env ``i``'s entries of a Gymnasium dict-of-arrays info (recursing into sub-dicts)."""
    out: dict[str, Any] = {}
    skipped = set(skip)
    for key, value in infos.items():
        if key.startswith("_") or key in skipped:
            continue
        mask = infos.get(f"_{key}")
        if mask is not None and not mask[i]:
            continue
        if isinstance(value, dict):
            out[key] = _env_info(value, i)
        else:
            out[key] = _scalar(value[i])
    return out


class GymVecEnvAdapter(VecEnv):
    """SB3 ``VecEnv`` view of a Gymnasium ``VectorEnv`` in ``SAME_STEP`` autoreset mode.

    ``venv``: the Gymnasium vector env (its ``metadata["autoreset_mode"]`` must be
    ``SAME_STEP``); ``rescale_actions``: expose ``Box(-1, 1)`` actions (see the module
    docstring). The adapter owns ``venv`` and closes it.
    """

    def __init__(self, venv: gym.vector.VectorEnv, *, rescale_actions: bool = False) -> None:
        mode = venv.metadata.get("autoreset_mode")
        if mode is not None and gym.vector.AutoresetMode(mode) != \
                gym.vector.AutoresetMode.SAME_STEP:
            raise ValueError(f"venv autoreset_mode={mode!r}: GymVecEnvAdapter needs "
                             "AutoresetMode.SAME_STEP (make_vector_env(..., autoreset_mode="
                             "gymnasium.vector.AutoresetMode.SAME_STEP))")
        self.venv = venv
        env_space = venv.single_action_space
        if not isinstance(env_space, spaces.Box):
            raise TypeError(f"GymVecEnvAdapter needs a Box action space, got {env_space}")
        self.env_action_space = env_space
        self.rescale_actions = bool(rescale_actions)
        action_space: spaces.Space = env_space
        if self.rescale_actions:
            action_space = spaces.Box(-1.0, 1.0, env_space.shape, dtype=np.float32)
        self._low = env_space.low.astype(np.float64)
        self._high = env_space.high.astype(np.float64)
        self._actions: np.ndarray | None = None
        super().__init__(venv.num_envs, venv.single_observation_space, action_space)

    # ------------------------------------------------------------------ stepping
    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = self._options[0] if self._options else {}
        if any(o != options for o in self._options):
            raise ValueError("GymVecEnvAdapter: the Gymnasium vector env takes one set of "
                             f"reset options for all envs, got different ones: {self._options}")
        obs, infos = self.venv.reset(seed=seeds, options=options or None)
        self.reset_infos = [_env_info(infos, i) for i in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return np.asarray(obs)

    def step_async(self, actions: np.ndarray) -> None:
        acts = np.asarray(actions)
        if self.rescale_actions:
            acts = to_env_action(acts, self._low, self._high)
        self._actions = acts

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("GymVecEnvAdapter.step_wait called without step_async")
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        self._actions = None
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        dones = terminated | truncated
        final_mask = infos.get("_final_obs", np.zeros(self.num_envs, dtype=bool))
        final_info = infos.get("final_info", {})
        out: list[dict[str, Any]] = []
        for i in range(self.num_envs):
            if dones[i]:
                if not final_mask[i]:
                    raise RuntimeError(f"env {i} finished without info['final_obs']: is the "
                                       "vector env in SAME_STEP autoreset mode?")
                info = _env_info(final_info, i)
                info["terminal_observation"] = np.asarray(infos["final_obs"][i]).copy()
                self.reset_infos[i] = _env_info(infos, i, skip=("final_obs", "final_info"))
            else:
                info = _env_info(infos, i, skip=("final_obs", "final_info"))
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            out.append(info)
        return (np.asarray(obs), np.asarray(rewards, dtype=np.float32), dones, out)

    def close(self) -> None:
        self.venv.close()

    # ------------------------------------------------------------------ attributes
    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        values = self.venv.get_attr(attr_name)
        return [values[i] for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        idx = self._indices(indices)
        if idx == list(range(self.num_envs)):
            self.venv.set_attr(attr_name, [value] * self.num_envs)
            return
        values = list(self.venv.get_attr(attr_name))
        for i in idx:
            values[i] = value
        self.venv.set_attr(attr_name, values)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        idx = self._indices(indices)
        if idx == list(range(self.num_envs)):
            return list(self.venv.call(method_name, *method_args, **method_kwargs))
        envs = getattr(self.venv, "envs", None)
        if envs is None:
            raise NotImplementedError(f"env_method({method_name!r}, indices={indices!r}): "
                                      "this vector env only calls all its envs at once")
        return [getattr(envs[i], method_name)(*method_args, **method_kwargs) for i in idx]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        envs = getattr(self.venv, "envs", None)
        idx = self._indices(indices)
        if envs is None:
            return [False] * len(idx)
        out = []
        for i in idx:
            env, wrapped = envs[i], False
            while isinstance(env, gym.Wrapper):
                wrapped = wrapped or isinstance(env, wrapper_class)
                env = env.env
            out.append(wrapped)
        return out

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render()
        return [None] * self.num_envs if frames is None else list(frames)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds ``seed + i`` for the next :meth:`reset` (any non-negative int, no cap)."""
        if seed is not None and (not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"seed={seed!r} must be a non-negative int or None")
        return super().seed(None if seed is None else int(seed))


def make_sb3_vec_env(n_envs: int, *, rescale_actions: bool = False,
                     env_id: str = "JamSegment-v0", **env_kwargs: Any) -> GymVecEnvAdapter:
    """``n_envs`` copies of ``env_id`` (``JamSegment-v0`` or ``JamSegment3D-v0``;
    ``env_kwargs``) as an SB3 ``VecEnv``, over :func:`envs.vector.make_vector_env` in
    ``SAME_STEP`` autoreset mode."""
    from envs.vector import make_vector_env

    venv = make_vector_env(n_envs, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
                           env_id=env_id, **env_kwargs)
    return GymVecEnvAdapter(venv, rescale_actions=rescale_actions)
