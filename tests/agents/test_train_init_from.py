"""``jamgym train ppo --init-from``: a new run starts from another run's policy (fine-tuning,
e.g. a policy trained on the reduced model, on the DEM).

Tiny runs on the reduced ``JamSegment-v1``: when the new run starts learning, its policy's
weights are the source's picked model's, bit for bit (a fresh run's are not), and its
observation statistics the source's; the source is recorded, and a policy that would mean
something else (another residual base, another env) is refused by name.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from agents.train import TrainConfigError, train

HP = {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "policy_kwargs": {"net_arch": [8]},
      "residual": None}
KW = {"episode_length": 10}


class _AtStart(BaseCallback):
    """Records the policy's weights and the observation statistics when learning starts."""

    def _on_training_start(self) -> None:
        self.weights = {k: v.clone() for k, v in self.model.policy.state_dict().items()}
        self.count = float(self.model.get_vec_normalize_env().obs_rms.count)
        self.mean = self.model.get_vec_normalize_env().obs_rms.mean.copy()

    def _on_step(self) -> bool:
        return True


def _run(tmp_path, name, **kw):
    args = dict(timesteps=64, n_envs=2, seed=1, out_dir=tmp_path / name, env_kwargs=KW,
                hyperparams=HP, eval_freq=64, eval_episodes=2, checkpoint_freq=64,
                env_id="JamSegment-v1", physics="reduced")
    args.update(kw)
    return train(**args)


def test_a_run_starts_from_another_runs_policy(tmp_path):
    src = _run(tmp_path, "src")
    want = PPO.load(src / "best_model.zip").policy.state_dict()
    with (src / "best_vecnormalize.pkl").open("rb") as f:
        stats = pickle.load(f)  # VecNormalize, without its env
    at = _AtStart()
    new = _run(tmp_path, "new", seed=2, init_from=src, callback=at)
    cfg = yaml.safe_load((new / "config.yaml").read_text())
    assert cfg["init_from"]["model"] == str(src / "best_model.zip")
    assert set(at.weights) == set(want)
    assert all(torch.equal(at.weights[k], want[k]) for k in want)
    # the statistics are the source's, plus SB3's first reset of the new envs (2 obs)
    assert at.count == pytest.approx(stats.obs_rms.count + 2)
    assert np.abs(at.mean - stats.obs_rms.mean).max() < 0.5 * np.abs(stats.obs_rms.mean).max()
    fresh = _AtStart()
    _run(tmp_path, "fresh", seed=2, callback=fresh)
    assert not all(torch.equal(fresh.weights[k], want[k]) for k in want)
    # refused: a policy that would mean something else, a folder that is no run, a resume
    with pytest.raises(TrainConfigError, match="residual"):
        _run(tmp_path, "a", init_from=src, hyperparams={**HP, "residual": "bang-bang"})
    with pytest.raises(TrainConfigError, match="not a run directory"):
        _run(tmp_path, "b", init_from=tmp_path)
    with pytest.raises(TrainConfigError, match="init_from cannot be given with resume"):
        train(resume=src, timesteps=128, init_from=src)


def test_value_warmup_trains_the_value_function_only(tmp_path):
    """``value_warmup_steps``: the updates of the first steps leave the actor (its layers,
    ``action_net`` and ``log_std``) exactly as the source had it and train the value
    function; after the warm-up both learn."""
    src = _run(tmp_path, "src", eval_freq=0)
    want = PPO.load(src / "last_model.zip").policy.state_dict()

    def trained(name, warmup, timesteps):
        run = _run(tmp_path, name, seed=2, init_from=src, eval_freq=0, timesteps=timesteps,
                   hyperparams={**HP, "value_warmup_steps": warmup})
        return PPO.load(run / "last_model.zip").policy.state_dict()

    def changed(got):
        return {k for k in want if not torch.equal(got[k], want[k])}

    value = {k for k in want if k.startswith(("mlp_extractor.value_net.", "value_net."))}
    assert value and "log_std" in want
    assert changed(trained("warm", 64, 64)) == value  # one update (64 steps), value only
    assert changed(trained("cold", 0, 64)) == set(want)  # without: everything moves
    assert changed(trained("after", 64, 128)) == set(want)  # the second update: the actor too
    with pytest.raises(TrainConfigError, match=r"value_warmup_steps=-1 is outside"):
        _run(tmp_path, "bad", hyperparams={**HP, "value_warmup_steps": -1})
