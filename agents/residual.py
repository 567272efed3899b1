"""Residual PPO: a learned correction on top of a baseline controller.

Residual policy learning (Silver et al. 2018, arXiv:1812.06298; Johannink et al., ICRA
2019) trains the policy to add a bounded correction to a fixed controller's action instead
of producing the whole action. The policy starts where the controller is (its action mean
starts at zero) and only has to learn what the controller gets wrong, which takes far
fewer samples than learning to track a shape from scratch: the DEM physics gives
``JamSegment-v0`` about 17 env steps per second on two cores, so a run has tens of
thousands of samples, not millions.

With the controller ``C`` (one of :data:`agents.controllers.CONTROLLERS`, its memory carried
per env exactly as in ``jamgym evaluate``), the residual scale ``s`` and the policy's
output ``r`` in ``[-1, 1]``, the env gets

    ``a = clip(C(o) + s * r, low, high)``

and the policy observes ``o`` followed by ``C(o)`` (so it sees what it corrects). Both the
training env (:class:`ResidualVecEnv`, an SB3 ``VecEnvWrapper``) and a loaded policy
(:class:`ResidualPolicy`, SB3's ``predict`` interface) apply this same rule.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvStepReturn, VecEnvWrapper

__all__ = ["ResidualVecEnv", "ResidualPolicy", "residual_action", "augment_space",
           "augment_observation", "clipped_gaussian_mean", "expected_action"]

_erf = np.vectorize(math.erf, otypes=[np.float64])


def clipped_gaussian_mean(mean: Any, std: Any, low: Any, high: Any) -> np.ndarray:
    """``E[clip(X, low, high)]`` for ``X ~ N(mean, std^2)``, elementwise (closed form; the
    arguments broadcast; ``std = 0`` gives ``clip(mean, low, high)``).

    The deterministic action of a policy whose Gaussian samples are clipped: the action
    the sampled policy applies on average, which ``clip(mean)`` is not once the mean sits
    near a bound (where the clip removes one side of the noise)."""
    args = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64)
                                 for x in (mean, std, low, high)))
    shape = args[0].shape
    m, sd, lo, hi = (np.atleast_1d(x).astype(np.float64) for x in args)
    out = np.clip(m, lo, hi)
    pos = sd > 0
    if np.any(pos):
        m, sd, lo, hi = m[pos], sd[pos], lo[pos], hi[pos]
        a, b = (lo - m) / sd, (hi - m) / sd
        cdf_a, cdf_b = (0.5 * (1.0 + _erf(x / math.sqrt(2.0))) for x in (a, b))
        pdf_a, pdf_b = (np.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi) for x in (a, b))
        e = lo * cdf_a + hi * (1.0 - cdf_b) + m * (cdf_b - cdf_a) + sd * (pdf_a - pdf_b)
        out[pos] = np.clip(e, lo, hi)
    return out.reshape(shape)


def residual_action(base: np.ndarray, residual: np.ndarray, scale: np.ndarray,
                    low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """``clip(base + scale * clip(residual, -1, 1), low, high)`` as float32."""
    r = np.clip(np.asarray(residual, dtype=np.float64), -1.0, 1.0)
    a = np.asarray(base, dtype=np.float64) + scale * r
    return np.clip(a, low, high).astype(np.float32)


def expected_action(base: np.ndarray, mean: np.ndarray, std: np.ndarray, scale: np.ndarray,
                    space: spaces.Box) -> np.ndarray:
    """``E[residual_action(base, X, scale, low, high)]`` for a residual ``X ~ N(mean,
    std^2)``: the env applies ``clip(base + s clip(X, -1, 1), low, high)``, one clip of
    ``base + s X`` to ``[max(low, base - s), min(high, base + s)]``, whose mean is
    :func:`clipped_gaussian_mean` (float64, the env's units)."""
    b = np.asarray(base, dtype=np.float64)
    lo = np.maximum(space.low.astype(np.float64), b - scale)
    hi = np.minimum(space.high.astype(np.float64), b + scale)
    return clipped_gaussian_mean(b + scale * np.asarray(mean), scale * np.asarray(std), lo, hi)


def augment_space(observation_space: spaces.Box, action_space: spaces.Box) -> spaces.Box:
    """The observation space followed by the controller's action (its bounds)."""
    low = np.concatenate([observation_space.low.ravel(), action_space.low.ravel()])
    high = np.concatenate([observation_space.high.ravel(), action_space.high.ravel()])
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


def augment_observation(obs: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Observation(s) followed by the controller's action(s), float32 (what the policy
    sees)."""
    return np.concatenate([obs, base], axis=-1).astype(np.float32)


def _limits(space: spaces.Box, scale: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The action bounds of ``space`` and the residual scale per component (checked)."""
    s = np.broadcast_to(np.asarray(scale, dtype=np.float64), (int(np.prod(space.shape)),))
    if not np.all(np.isfinite(s)) or np.any(s <= 0.0):
        raise ValueError(f"residual_scale={scale!r} must be positive and finite")
    return space.low.astype(np.float64), space.high.astype(np.float64), s.copy()


class ResidualVecEnv(VecEnvWrapper):
    """An SB3 ``VecEnv`` whose actions are residuals on ``controller``'s actions.

    ``venv``: an SB3 ``VecEnv`` with the env's own ``Box`` actions (not rescaled);
    ``controller``: a :class:`agents.controllers.Controller` built for that env;
    ``scale``: the residual's largest magnitude per action component, in the env's action
    units (a scalar or one value per component). Actions are ``Box(-1, 1)`` of the env's
    action shape; observations are the env's followed by the controller's action (see the
    module docstring). The controller's memory is reset where an episode starts (at
    :meth:`reset` and after each finished episode), as in ``jamgym evaluate``.
    """

    def __init__(self, venv: VecEnv, controller: Any, scale: Any) -> None:
        env_space = venv.action_space
        if not isinstance(env_space, spaces.Box):
            raise TypeError(f"ResidualVecEnv needs a Box action space, got {env_space}")
        self.controller = controller
        self.env_action_space = env_space
        self._low, self._high, self.scale = _limits(env_space, scale)
        super().__init__(venv, observation_space=augment_space(venv.observation_space,
                                                               env_space),
                         action_space=spaces.Box(-1.0, 1.0, env_space.shape, dtype=np.float32))
        self._state: np.ndarray | None = None
        self._base: np.ndarray | None = None

    def _control(self, obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        """The controller's actions for ``obs`` (advancing its memory) and the augmented
        observations."""
        self._base, self._state = self.controller.predict(obs, state=self._state,
                                                          episode_start=starts)
        return augment_observation(obs, self._base)

    def reset(self) -> np.ndarray:
        obs = np.asarray(self.venv.reset())
        self._state = None
        return self._control(obs, np.ones(self.num_envs, dtype=bool))

    def step_async(self, actions: np.ndarray) -> None:
        if self._base is None:
            raise RuntimeError("ResidualVecEnv.step_async called before reset")
        self.venv.step_async(residual_action(self._base, actions, self.scale, self._low,
                                             self._high))

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        obs = np.asarray(obs)
        for i in np.flatnonzero(dones):
            final = infos[i].get("terminal_observation")
            if final is not None:  # what the controller would have done next, memory kept
                base, _ = self.controller.predict(np.asarray(final), state=self._state[i])
                infos[i]["terminal_observation"] = augment_observation(final, base)
        return self._control(obs, np.asarray(dones, dtype=bool)), rewards, dones, infos


class ResidualPolicy:
    """A trained residual policy: ``controller`` plus ``scale`` times ``policy``'s output.

    ``policy``: a :class:`agents.train.PolicyPredictor` whose model acts in ``[-1, 1]`` on
    the augmented observation; ``controller``: the controller it was trained on, built for
    the env it runs on; ``scale``: as in :class:`ResidualVecEnv`. :meth:`predict` has SB3's
    signature, takes the env's observations and returns the env's actions; its ``state``
    is the controller's memory (reset by ``episode_start``), so ``jamgym evaluate`` and SB3's
    ``evaluate_policy`` run it as they run the controllers.
    """

    def __init__(self, policy: Any, controller: Any, scale: Any, action_space: spaces.Box
                 ) -> None:
        self.policy = policy
        self.controller = controller
        self.action_space = action_space
        self._low, self._high, self.scale = _limits(action_space, scale)
        self.model = policy.model
        self.model_path = policy.model_path
        self.config = policy.config
        self.env_kwargs = policy.env_kwargs

    @property
    def deterministic(self) -> bool:
        """How ``jamgym evaluate`` runs it (the policy's; see ``PolicyPredictor``)."""
        return self.policy.deterministic

    @deterministic.setter
    def deterministic(self, value: bool) -> None:
        self.policy.deterministic = bool(value)

    @property
    def expected(self) -> bool:
        """With ``deterministic``: act with the mean of the clipped action distribution
        instead of the clipped mean action (see ``PolicyPredictor.expected``)."""
        return self.policy.expected

    @expected.setter
    def expected(self, value: bool) -> None:
        self.policy.expected = bool(value)

    def seed_episodes(self, seeds: Any) -> None:
        """Seed the policy's action noise per env (``PolicyPredictor.seed_episodes``)."""
        self.policy.seed_episodes(seeds)

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Action(s) for one observation or a batch, in env units; ``state``: the
        controller's memory."""
        obs = np.asarray(observation, dtype=np.float32)
        base, state = self.controller.predict(obs, state=state, episode_start=episode_start)
        aug = augment_observation(obs, base)
        if deterministic and self.expected:
            mean, std = self.policy.gaussian(aug)
            a = expected_action(base, mean, std, self.scale, self.action_space)
            return a.astype(np.float32), state
        r, _ = self.policy.predict(aug, deterministic=deterministic)
        return residual_action(base, r, self.scale, self._low, self._high), state

    def __repr__(self) -> str:
        return (f"ResidualPolicy({str(self.model_path)!r}, "
                f"controller={type(self.controller).__name__})")
