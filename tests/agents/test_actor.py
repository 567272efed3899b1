"""The numpy actor (``agents/actor.py``): torch's Gaussian to float32 precision, and a row's
action a pure function of the weights and that row (any batch size, any thread count).

Fresh, untrained SB3 PPO models on a stand-in env with the spaces of ``JamSegment-v0``'s
residual policy (no physics): random weights are all the forward pass needs.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

pytest.importorskip("stable_baselines3")
import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

from agents.actor import Actor, actor_of  # noqa: E402
from agents.train import PolicyPredictor, _gaussian  # noqa: E402

N_OBS = 126


class _Spaces(gym.Env):
    """Spaces only: observations of ``N_OBS`` floats, two actions in [-1, 1]."""

    observation_space = spaces.Box(-np.inf, np.inf, (N_OBS,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(N_OBS, np.float32), {}

    def step(self, action):
        return np.zeros(N_OBS, np.float32), 0.0, False, False, {}


ACTIVATIONS = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "elu": torch.nn.ELU,
               "leaky_relu": torch.nn.LeakyReLU}


def _model(activation: str = "tanh", share: bool = True, net_arch=None, seed: int = 0):
    """An untrained PPO whose mean actions are of order one (SB3 initialises the action
    layer with gain 0.01: scaled up so that the comparison is not one of tiny numbers)."""
    kw = {"net_arch": net_arch or {"pi": [64, 64], "vf": [64, 64]},
          "activation_fn": ACTIVATIONS[activation], "log_std_init": -0.7,
          "share_features_extractor": share}
    model = PPO("MlpPolicy", _Spaces(), device="cpu", seed=seed, policy_kwargs=kw)
    with torch.no_grad():
        model.policy.action_net.weight.mul_(100.0)
    return model


def _observations(n: int, seed: int = 1) -> np.ndarray:
    return (3.0 * np.random.default_rng(seed).standard_normal((n, N_OBS))).astype(np.float32)


def _torch_gaussian(model, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with torch.no_grad():
        t, _ = model.policy.obs_to_tensor(obs)
        d = model.policy.get_distribution(t).distribution
        return d.mean.numpy(), d.stddev.numpy()


@pytest.mark.parametrize("activation", list(ACTIVATIONS))
@pytest.mark.parametrize("share", [True, False])
def test_numpy_actor_matches_torch_to_float32_precision(activation, share):
    model = _model(activation, share)
    obs = _observations(500)
    mean, std = actor_of(model).gaussian(obs)
    t_mean, t_std = _torch_gaussian(model, obs)
    assert mean.dtype == std.dtype == np.float32 and mean.shape == t_mean.shape == (500, 2)
    scale = np.abs(t_mean).max()
    assert 0.1 < scale < 100.0
    # float32 sums of 126 and 64 terms in another order (and torch's fused multiply-adds):
    # a few ulps of the output's scale
    assert np.abs(mean - t_mean).max() <= 1e-5 * scale
    np.testing.assert_allclose(std, t_std, rtol=1e-6)
    # the two hidden layers, each with its activation, then the action layer
    a = actor_of(model)
    assert [h[2] for h in a.hidden] == [activation] * 2 and a.action[0].shape == (64, 2)


def test_numpy_actor_follows_the_net_arch_and_predicts_as_sb3():
    model = _model("relu", net_arch={"pi": [8, 16, 4], "vf": [32]})
    a = actor_of(model)
    assert [h[0].shape for h in a.hidden] == [(N_OBS, 8), (8, 16), (16, 4)]
    obs = _observations(20)
    t_action, _ = model.predict(obs, deterministic=True)  # SB3: clip(mean) to the box
    action = a.deterministic_action(obs)
    assert np.any(np.abs(action) == 1.0) and np.any(np.abs(action) < 1.0)  # both regimes
    np.testing.assert_allclose(action, t_action, rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match=r"shape \(3, 5\)"):
        a.mean(np.zeros((3, 5), np.float32))


def _predictor(model) -> PolicyPredictor:
    stats = VecNormalize(DummyVecEnv([_Spaces]), training=False)
    return PolicyPredictor(model, stats, Path("no_run") / "model.zip",
                           Path("no_run") / "vecnormalize.pkl")


@pytest.mark.parametrize("threads", [1, 2])
def test_batched_actions_equal_the_single_row_actions_bit_for_bit(threads):
    """Deterministic (clip(mean)), expected (E[clip]) and seeded stochastic actions of a
    batch are those of each row alone; torch's batched forward pass is not (its GEMM kernel
    and summation order change with the number of rows)."""
    model = _model("tanh")
    pol = _predictor(model)
    obs = _observations(7, seed=threads)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(threads)
        for n in (1, 2, 7):
            batch = obs[:n]
            rows = [pol.predict(o)[0] for o in batch]
            np.testing.assert_array_equal(pol.predict(batch)[0], np.stack(rows))
            mean, std = _gaussian(model, batch)
            for i in range(n):
                m1, s1 = _gaussian(model, batch[i:i + 1])
                np.testing.assert_array_equal(mean[i:i + 1], m1)
                np.testing.assert_array_equal(std[i:i + 1], s1)
            pol.expected = True
            np.testing.assert_array_equal(pol.predict(batch)[0],
                                          np.stack([pol.predict(o)[0] for o in batch]))
            pol.expected = False
            seeds = list(range(100, 100 + n))
            pol.seed_episodes(seeds)
            sampled = np.concatenate([pol.predict(batch, deterministic=False)[0]
                                      for _ in range(3)])
            alone = []
            for i, s in enumerate(seeds):
                pol.seed_episodes([s])
                alone.append(np.stack([pol.predict(batch[i:i + 1], deterministic=False)[0][0]
                                       for _ in range(3)]))
            np.testing.assert_array_equal(sampled, np.stack(alone, axis=1).reshape(-1, 2))
    finally:
        torch.set_num_threads(before)


def test_actor_cache_follows_the_weights():
    model = _model("elu")
    a = actor_of(model)
    assert actor_of(model) is a  # cached
    obs = _observations(3)
    mean0 = a.mean(obs)
    with torch.no_grad():  # as an optimiser step changes the weights: in place
        model.policy.mlp_extractor.policy_net[0].bias.add_(0.5)
    b = actor_of(model)
    assert b is not a and not np.array_equal(b.mean(obs), mean0)
    np.testing.assert_array_equal(a.mean(obs), mean0)  # an actor is a snapshot
    other = _model("elu", seed=1)
    model.policy.load_state_dict(other.policy.state_dict())
    np.testing.assert_array_equal(actor_of(model).mean(obs), actor_of(other).mean(obs))
    assert isinstance(Actor.from_model(model), Actor)


def test_unsupported_policies_are_refused():
    model = _model("tanh")
    model.policy.mlp_extractor.policy_net.append(torch.nn.Sigmoid())
    with pytest.raises(ValueError, match="policy_net layer Sigmoid is not reproduced"):
        Actor.from_model(model)
    sde = PPO("MlpPolicy", _Spaces(), device="cpu", use_sde=True)
    with pytest.raises(ValueError, match="no gSDE"):
        Actor.from_model(sde)
