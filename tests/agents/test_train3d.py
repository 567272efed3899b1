"""PPO and the evaluation command on JamSegment3D-v0: a smoke run of a few hundred steps
that saves, reloads and evaluates its model, the SB3 adapter with the 3D action size, and
``jamgym evaluate --env JamSegment3D-v0`` with a controller.

The small 3D segment of ``tests/envs/test_jam_segment3d.py`` with 0.01 s control steps and
8-step episodes keeps the run to a few seconds of physics.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.cli import main  # noqa: E402
from agents.sb3_vec import make_sb3_vec_env  # noqa: E402
from agents.train import load_policy, parse_env_kwargs, resolve_hyperparams, train  # noqa: E402

ENV = "JamSegment3D-v0"
SMALL = {"dim": 3, "length": 0.06, "n_core": 7, "packing_fraction": 0.5}
TINY = {"config": SMALL, "control_period": 0.01, "episode_length": 8, "settle_time": 0.5,
        "target_actuations": [0.6], "target_directions": [1.5707963267948966]}
HP = {"n_steps": 32, "batch_size": 32, "n_epochs": 2, "policy_kwargs": {"net_arch": [16]}}


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A 128-step run on 2 envs: evaluations at 0, 64, 128; checkpoints at 64 and 128."""
    return train(timesteps=128, seed=1, out_dir=tmp_path_factory.mktemp("ppo3d") / "run",
                 n_envs=2, env_kwargs=TINY, hyperparams=HP, eval_freq=64, eval_episodes=2,
                 checkpoint_freq=64, env_id=ENV)


def test_yaml_has_a_3d_section():
    hp = resolve_hyperparams(env_id=ENV)
    rollout = hp["n_steps"] * hp["n_envs"]
    assert hp["n_timesteps"] < resolve_hyperparams()["n_timesteps"]  # dearer steps
    assert 40 <= hp["n_timesteps"] // rollout <= 200 and rollout % hp["batch_size"] == 0
    assert hp["n_steps"] >= 100  # at least one whole default episode per env


def test_adapter_takes_the_3d_action_size():
    venv = make_sb3_vec_env(2, rescale_actions=True, env_id=ENV,
                            **parse_env_kwargs(TINY, ENV))
    try:
        assert venv.action_space.shape == (5,) and venv.action_space.low.min() == -1.0
        venv.seed(0)
        obs = venv.reset()
        assert obs.shape == (2, venv.observation_space.shape[0])
        venv.step_async(np.zeros((2, 5), np.float32))  # -> the middle of [0, 1]
        obs, rew, done, infos = venv.step_wait()
        assert np.allclose(venv.venv.envs[0]._last_action, 0.5)
        assert rew.shape == (2,) and not done.any()
    finally:
        venv.close()


def test_smoke_run_saves_and_reloads_its_model(run):
    from agents.train import run_config

    cfg = run_config(run)
    assert cfg["env_id"] == ENV and cfg["env_kwargs"]["config"]["dim"] == 3
    for name in ("last_model.zip", "vecnormalize.pkl", "best_model.zip", "evaluations.csv",
                 "checkpoints/model_128_steps.zip"):
        assert (run / name).is_file(), name
    policy = load_policy(run)
    assert policy.env_kwargs["config"].dim == 3
    assert policy.action_space.shape == (5,)
    import gymnasium as gym

    env = gym.make(ENV, **policy.env_kwargs)
    obs, _ = env.reset(seed=0)
    a, _ = policy.predict(obs, deterministic=True)
    assert a.shape == (5,) and np.all(a >= 0) and np.all(a <= 1)
    # by hand from the saved files with SB3's own API: VecNormalize's documented
    # clip((obs - mean) / sqrt(var + eps)), the Gaussian's mean clipped to [-1, 1], mapped
    # linearly onto the env's [0, 1]
    for model, stats in (("best_model.zip", "best_vecnormalize.pkl"),
                         ("last_model.zip", "vecnormalize.pkl")):
        got, _ = load_policy(run / model).predict(obs, deterministic=True)
        assert np.allclose(got, _by_hand(run / model, run / stats, obs), atol=1e-6), model
    # the best model is the best evaluation's: the checkpoint saved at that step
    evals = np.genfromtxt(run / "evaluations.csv", delimiter=",", names=True,
                          usecols=(0, 1))
    best_step = int(evals["timesteps"][np.argmax(evals["mean_return"])])
    assert json.loads((run / "best.json").read_text())["timesteps"] == best_step
    ckpt = run / "checkpoints" / f"model_{best_step}_steps.zip"
    if ckpt.is_file():
        assert _same_weights(run / "best_model.zip", ckpt)
    assert not _same_weights(run / "best_model.zip",
                             run / "checkpoints" / "model_64_steps.zip") or best_step == 64
    _, reward, *_ = env.step(a)
    assert np.isfinite(reward)
    env.close()


def _by_hand(model_zip, stats_pkl, obs):
    import pickle

    import torch
    from stable_baselines3 import PPO

    model = PPO.load(model_zip, device="cpu")
    with open(stats_pkl, "rb") as f:
        vn = pickle.load(f)
    rms = vn.obs_rms
    x = np.clip((obs - rms.mean) / np.sqrt(rms.var + vn.epsilon), -vn.clip_obs, vn.clip_obs)
    with torch.no_grad():
        dist = model.policy.get_distribution(torch.as_tensor(x[None], dtype=torch.float32))
        mean = dist.distribution.mean.numpy()[0].astype(np.float64)
    return (np.clip(mean, -1.0, 1.0) + 1.0) / 2.0


def _same_weights(a, b) -> bool:
    import torch
    from stable_baselines3 import PPO

    pa = PPO.load(a, device="cpu").policy.state_dict()
    pb = PPO.load(b, device="cpu").policy.state_dict()
    return all(torch.equal(pa[k], pb[k]) for k in pa)


def test_evaluate_command_on_the_3d_env(run, tmp_path, capsys):
    # the PPO run's env comes from its config; the controller's from --env
    kw = json.dumps(TINY)
    assert main(["evaluate", "--agent", "ppo", "--model", str(run), "--episodes", "1",
                 "--env-kwargs", kw, "--out", str(tmp_path / "ppo"), "--no-progress"]) == 0
    assert main(["evaluate", "--env", ENV, "--agent", "pid", "--episodes", "2",
                 "--num-envs", "2", "--env-kwargs", kw, "--out", str(tmp_path / "pid"),
                 "--plot", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert out.count(f"{ENV}: ") == 2
    res = json.loads((tmp_path / "pid" / "results.json").read_text())["pid"]
    assert res["env_id"] == ENV and len(res["per_episode"]) == 2
    assert all(e["length"] == 8 for e in res["per_episode"])
    assert (tmp_path / "pid" / "episode_pid.png").is_file()
