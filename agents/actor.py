"""A trained PPO policy's actor in numpy: the same bits for any batch, thread count and CPU.

torch's CPU kernels round differently with the shape of the call and the machine: a
batched ``Linear`` is a GEMM whose blocking (and so its summation order) depends on the
number of rows, the thread count and the instruction set (AVX2, AVX-512, MKL or oneDNN
kernels), and its ``tanh``/``exp`` are SIMD approximations chosen per CPU. The DEM
episodes are chaotic, so a last-bit difference in one action becomes another episode: a
policy evaluated alone and inside a batch, or on two machines, gave different returns.

:class:`Actor` recomputes the actor of Stable-Baselines3's ``MlpPolicy`` (PPO, ``Box``
actions, no gSDE): ``FlattenExtractor`` (the observation as float32, flattened),
``mlp_extractor.policy_net`` (``Linear`` layers, each followed by its activation: tanh,
relu, elu or leaky_relu), ``action_net`` (``Linear``: the Gaussian's mean) and ``log_std``
(its standard deviation ``exp(log_std)``, the same for every observation). With
``share_features_extractor`` true or false the actor reads ``pi_features_extractor``,
which SB3's ``get_distribution`` uses too, a parameterless flatten either way.

Every step is a fixed sequence of float32 IEEE operations per row, as torch computes in
float32: output ``j`` of a ``Linear`` is ``b[j] + (x[0] w[j, 0] + x[1] w[j, 1] + ...)``,
the sum taken in ascending input order with one rounding per product and per addition
(elementwise numpy over the batch and output axes: no ``@``, BLAS or reduction that numpy
may reorder or fuse), and the transcendental functions go through the C library's scalar
``tanh``/``exp``/``expm1`` in float64 (:mod:`jamgym.detmath`), rounded once to float32. A
row's action is therefore a pure function of the weights and that row; it stays within a
few float32 ulps of torch's (the tests check ``1e-5`` relative).

Only evaluation acts through it (``PolicyPredictor``, the trainer's periodic
evaluations); training (rollouts and updates) stays torch.
"""

from __future__ import annotations

import dataclasses
import weakref
from typing import Any

import numpy as np

from jamgym import detmath

__all__ = ["Actor", "actor_of", "linear"]

#: torch activation module class name -> the name :class:`Actor` knows it by
_TORCH_ACTIVATIONS = {"Tanh": "tanh", "ReLU": "relu", "ELU": "elu", "LeakyReLU": "leaky_relu"}


def linear(x: np.ndarray, w_t: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``x @ w_t + b`` in float32 with a fixed order: for each output ``j``,
    ``b[j] + sum_i x[:, i] w_t[i, j]`` summed over ``i`` ascending, one rounding per
    product and per addition. ``x``: ``(rows, n_in)``; ``w_t``: ``(n_in, n_out)`` (torch's
    weight transposed); ``b``: ``(n_out,)``; all float32."""
    acc = x[:, 0, None] * w_t[0]
    for i in range(1, w_t.shape[0]):
        acc = acc + x[:, i, None] * w_t[i]
    return b + acc


def _activate(name: str, param: np.float32, x: np.ndarray) -> np.ndarray:
    """The activation ``name`` elementwise on float32 ``x`` (``param``: elu's alpha,
    leaky_relu's negative slope)."""
    zero = np.float32(0.0)
    if name == "tanh":
        return detmath.tanh(x).astype(np.float32)
    if name == "relu":
        return np.where(x > zero, x, zero)
    if name == "elu":  # torch: alpha * expm1(x) for x <= 0
        return np.where(x > zero, x, detmath.expm1(x).astype(np.float32) * param)
    if name == "leaky_relu":
        return np.where(x > zero, x, x * param)
    raise ValueError(f"activation {name!r} is not one of tanh, relu, elu, leaky_relu")


@dataclasses.dataclass(frozen=True, eq=False)
class Actor:
    """The actor of a PPO ``MlpPolicy`` as float32 numpy arrays (see the module docstring).

    ``hidden``: one ``(w_t, b, activation, param)`` per layer of ``policy_net`` (``w_t``:
    the weight transposed, ``(n_in, n_out)``); ``action``: ``(w_t, b)`` of ``action_net``;
    ``log_std`` and ``std = exp(log_std)``: ``(action_dim,)``; ``obs_shape``: the policy's
    observation shape; ``low``, ``high``: its action space's bounds (float32).
    Build one with :meth:`from_model` (or :func:`actor_of`, cached per model)."""

    hidden: tuple[tuple[np.ndarray, np.ndarray, str, np.float32], ...]
    action: tuple[np.ndarray, np.ndarray]
    log_std: np.ndarray
    std: np.ndarray
    obs_shape: tuple[int, ...]
    low: np.ndarray
    high: np.ndarray

    @classmethod
    def from_model(cls, model: Any) -> Actor:
        """The actor of an SB3 ``PPO`` (or its ``ActorCriticPolicy``); ``ValueError`` for a
        policy this module does not reproduce (another features extractor, gSDE, squashed
        or non-Box actions, layers other than ``Linear`` and the four activations)."""
        from gymnasium import spaces
        from stable_baselines3.common.distributions import DiagGaussianDistribution
        from stable_baselines3.common.preprocessing import is_image_space
        from stable_baselines3.common.torch_layers import FlattenExtractor
        from torch import nn

        policy = getattr(model, "policy", model)
        name = type(policy).__name__
        if not isinstance(policy.action_space, spaces.Box) or getattr(
                policy, "squash_output", False) or getattr(policy, "use_sde", False) or \
                not isinstance(getattr(policy, "action_dist", None), DiagGaussianDistribution):
            raise ValueError(f"{name}: the numpy actor reproduces a diagonal Gaussian policy "
                             "over a Box action space (no gSDE, no squashing)")
        extractor = getattr(policy, "pi_features_extractor", None)
        space = policy.observation_space
        if type(extractor) is not FlattenExtractor or not isinstance(space, spaces.Box) or (
                policy.normalize_images and is_image_space(space)):
            raise ValueError(f"{name}: the numpy actor needs a FlattenExtractor over a Box "
                             f"observation space (not images), got {type(extractor).__name__} "
                             f"over {space}")

        def params(layer: Any) -> tuple[np.ndarray, np.ndarray]:
            w = layer.weight.detach().cpu().numpy().astype(np.float32)
            if layer.bias is None:
                b = np.zeros(w.shape[0], np.float32)
            else:
                b = layer.bias.detach().cpu().numpy().astype(np.float32)
            return np.ascontiguousarray(w.T), b

        hidden: list[tuple[np.ndarray, np.ndarray, str, np.float32]] = []
        pending: tuple[np.ndarray, np.ndarray] | None = None
        for layer in policy.mlp_extractor.policy_net:
            kind = type(layer).__name__
            if isinstance(layer, nn.Linear):
                if pending is not None:
                    raise ValueError(f"{name}: two Linear layers without an activation")
                pending = params(layer)
            elif kind in _TORCH_ACTIVATIONS and pending is not None:
                act = _TORCH_ACTIVATIONS[kind]
                param = np.float32(layer.alpha if act == "elu" else
                                   layer.negative_slope if act == "leaky_relu" else 0.0)
                hidden.append((*pending, act, param))
                pending = None
            else:
                raise ValueError(f"{name}: policy_net layer {kind} is not reproduced (valid: "
                                 "Linear, each followed by Tanh, ReLU, ELU or LeakyReLU)")
        if pending is not None:
            raise ValueError(f"{name}: policy_net ends with a Linear layer without activation")
        if not isinstance(policy.action_net, nn.Linear):
            raise ValueError(f"{name}: action_net must be a Linear layer")
        log_std = policy.log_std.detach().cpu().numpy().astype(np.float32).reshape(-1)
        std = detmath.exp(log_std).astype(np.float32)
        box = policy.action_space
        return cls(hidden=tuple(hidden), action=params(policy.action_net), log_std=log_std,
                   std=std, obs_shape=tuple(space.shape),
                   low=box.low.astype(np.float32), high=box.high.astype(np.float32))

    def _rows(self, obs: Any) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.shape[1:] != self.obs_shape:
            raise ValueError(f"observations of shape {x.shape}: the actor takes a batch of "
                             f"shape (rows, {', '.join(map(str, self.obs_shape))})")
        return x.reshape(len(x), -1)

    def mean(self, obs: Any) -> np.ndarray:
        """The Gaussian's mean ``(rows, action_dim)`` (float32, before any clipping) for a
        batch of normalised observations ``(rows, *obs_shape)``."""
        x = self._rows(obs)
        for w_t, b, act, param in self.hidden:
            x = _activate(act, param, linear(x, w_t, b))
        return linear(x, *self.action)

    def gaussian(self, obs: Any) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation ``(rows, action_dim)`` (float32) of the Gaussian for a
        batch of normalised observations."""
        mean = self.mean(obs)
        return mean, np.broadcast_to(self.std, mean.shape).copy()

    def deterministic_action(self, obs: Any) -> np.ndarray:
        """SB3's deterministic action: the mean clipped to the action space (float32)."""
        return np.clip(self.mean(obs), self.low, self.high)


#: policy module -> (parameter identities and versions, its Actor)
_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def actor_of(model: Any) -> Actor:
    """:meth:`Actor.from_model`, cached per policy until one of its parameters changes
    (torch counts the in-place changes of a tensor: an optimiser step or
    ``load_state_dict`` makes a new actor, so a model evaluated during training is
    always read as it stands)."""
    policy = getattr(model, "policy", model)
    key = tuple((id(p), getattr(p, "_version", None)) for p in policy.parameters())
    hit = _CACHE.get(policy)
    if hit is not None and hit[0] == key and all(v is not None for _, v in key):
        return hit[1]
    actor = Actor.from_model(policy)
    _CACHE[policy] = (key, actor)
    return actor
