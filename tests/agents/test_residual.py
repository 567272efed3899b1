"""Residual PPO (``agents/residual.py``): the training wrapper and the loaded policy apply one
rule, a zero residual replays the controller exactly, and a run trains, resumes, reloads
and evaluates through the same paths as a plain policy.

Cheap segment (no sleeve, no membrane) and 10-step episodes, as in ``test_train.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.controllers import make_controller  # noqa: E402
from agents.residual import (  # noqa: E402
    ResidualPolicy,
    ResidualVecEnv,
    augment_observation,
    clipped_gaussian_mean,
    residual_action,
)
from agents.sb3_vec import make_sb3_vec_env  # noqa: E402
from agents.train import TrainConfigError, load_policy, train  # noqa: E402
from envs.vector import make_vector_env  # noqa: E402
from jamgym import SegmentConfig  # noqa: E402

TINY = {"config": {"sleeve": False, "membrane": False}, "control_period": 0.005,
        "episode_length": 10}
TINY_ENV = {**TINY, "config": SegmentConfig(**TINY["config"])}
HP = {"n_steps": 32, "batch_size": 32, "n_epochs": 2, "policy_kwargs": {"net_arch": [16]},
      "residual": "pid", "residual_scale": 0.3}
RUN = dict(n_envs=2, env_kwargs=TINY, hyperparams=HP, eval_freq=64, eval_episodes=2,
           checkpoint_freq=64)


@pytest.fixture(scope="module")
def residual_run(tmp_path_factory):
    return train(timesteps=128, seed=5, out_dir=tmp_path_factory.mktemp("res") / "run", **RUN)


def _controller_rollout(n_steps: int, seeds: list[int]):
    """The PID alone on the Gymnasium vector env: observations, rewards, actions."""
    import gymnasium as gym

    venv = make_vector_env(len(seeds), autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
                           **TINY_ENV)  # as the SB3 adapter: the next episode's first obs
    pid = make_controller("pid", venv)
    obs, _ = venv.reset(seed=seeds)
    state, start = None, np.ones(len(seeds), dtype=bool)
    out = []
    for _ in range(n_steps):
        act, state = pid.predict(obs, state=state, episode_start=start)
        obs, rew, term, trunc, _ = venv.step(act)
        start = term | trunc
        out.append((obs.copy(), rew.copy(), act.copy()))
    venv.close()
    return out


def test_zero_residual_replays_the_controller_across_episode_ends():
    seeds = [7, 8]
    ref = _controller_rollout(14, seeds)  # 10-step episodes: one autoreset inside
    base = make_sb3_vec_env(2, **TINY_ENV)
    env = ResidualVecEnv(base, make_controller("pid", base.venv), 0.3)
    env.seed(seeds[0])
    obs = env.reset()
    n_obs = base.observation_space.shape[0]
    assert env.observation_space.shape == (n_obs + 2,)
    assert env.action_space.low.tolist() == [-1, -1] and env.action_space.high.tolist() == [1, 1]
    for k, (ref_obs, ref_rew, ref_act) in enumerate(ref):
        # the augmented observation carries the action the controller is about to take
        np.testing.assert_array_equal(obs[:, n_obs:], ref_act)
        env.step_async(np.zeros((2, 2), np.float32))
        obs, rew, dones, infos = env.step_wait()
        np.testing.assert_array_equal(obs[:, :n_obs], ref_obs)
        np.testing.assert_array_equal(rew, ref_rew.astype(np.float32))
        assert dones.tolist() == [k == 9] * 2
        if k == 9:
            assert infos[0]["terminal_observation"].shape == (n_obs + 2,)
    env.close()


def test_residual_moves_the_action_by_scale_and_clips_it():
    base = make_sb3_vec_env(1, **TINY_ENV)
    pid = make_controller("pid", base.venv)
    env = ResidualVecEnv(base, pid, (0.2, 0.5))
    n_obs = base.observation_space.shape[0]
    obs = env.reset()
    a0 = obs[0, n_obs:].astype(np.float64)
    env.step_async(np.array([[1.0, -3.0]], np.float32))  # -3 is clipped to -1
    obs, *_ = env.step_wait()
    applied = obs[0, base.venv.observation_structure["last_action"]]
    want = np.clip(a0 + np.array([0.2, -0.5]), 0.0, 1.0)
    np.testing.assert_allclose(applied, want, atol=1e-7)
    np.testing.assert_allclose(residual_action([0.9, 0.1], [1.0, 1.0], 0.3, 0.0, 1.0),
                               [1.0, 0.4], atol=1e-7)
    with pytest.raises(ValueError, match="residual_scale"):
        ResidualVecEnv(base, pid, 0.0)
    env.close()


def test_residual_run_starts_at_the_controller_and_loads_with_its_env(residual_run):
    import csv

    from agents.evaluate import evaluate

    with (residual_run / "evaluations.csv").open() as f:
        first = next(csv.DictReader(f))
    pid = evaluate("pid", episodes=2, seed=10_000, env_kwargs=TINY_ENV, num_envs=2)
    # the fresh policy's mean residual is ~0 (SB3's 0.01 gain on the action layer)
    assert float(first["mean_return"]) == pytest.approx(pid["mean_return"], rel=2e-3)

    with pytest.raises(ValueError, match="residual policy on the 'pid' controller.*env="):
        load_policy(residual_run)
    venv = make_vector_env(2, **TINY_ENV)
    policy = load_policy(residual_run, env=venv)
    assert isinstance(policy, ResidualPolicy)
    obs, _ = venv.reset(seed=[1, 2])
    act, state = policy.predict(obs, episode_start=np.ones(2, bool))
    base, _ = make_controller("pid", venv).predict(obs, episode_start=np.ones(2, bool))
    assert act.shape == (2, 2) and np.all((act >= 0) & (act <= 1))
    assert np.all(np.abs(act - base) <= 0.3 + 1e-6)
    assert state.shape == (2, policy.controller.state_size)
    venv.close()


def test_loaded_policy_replays_the_training_time_evaluation(residual_run):
    """jamgym evaluate (ResidualPolicy on the Gymnasium vector env) and the run's own
    evaluation (the model on ResidualVecEnv under VecNormalize) give the same returns on
    the same held-out seeds."""
    import csv
    import json

    from agents.evaluate import evaluate

    best = json.loads((residual_run / "best.json").read_text())
    with (residual_run / "evaluations.csv").open() as f:
        row = next(r for r in csv.DictReader(f) if int(r["timesteps"]) == best["timesteps"])
    res = evaluate("ppo", model=str(residual_run), episodes=2, seed=10_000,
                   env_kwargs=TINY_ENV, num_envs=2)
    want = [float(x) for x in row["returns"].split()]
    np.testing.assert_allclose(sorted(res["returns"]), sorted(want), rtol=1e-5)


def test_stochastic_evaluation_is_seeded_per_episode(residual_run):
    """``deterministic=False`` samples the policy's Gaussian with noise drawn from each
    episode's seed: reproducible, independent of the batching, and not the mean action."""
    from agents.evaluate import evaluate

    kw = dict(model=str(residual_run), episodes=3, seed=7, env_kwargs=TINY_ENV,
              progress=False)
    det = evaluate("ppo", num_envs=3, **kw)
    assert det["deterministic"] is True  # the run's default (eval_deterministic: true)
    one = evaluate("ppo", num_envs=1, deterministic=False, **kw)
    three = evaluate("ppo", num_envs=3, deterministic=False, **kw)
    assert one["deterministic"] is False
    np.testing.assert_array_equal(one["returns"], three["returns"])
    assert not np.allclose(one["returns"], det["returns"], rtol=1e-6)


@pytest.mark.parametrize("mean,std,low,high", [
    (0.5, 0.2, 0.0, 1.0), (1.0, 0.11, 0.0, 1.0), (-0.3, 0.4, 0.0, 1.0),
    (0.95, 0.1, 0.7, 1.0), (2.0, 0.5, -1.0, 1.0), (0.0, 3.0, -1.0, 1.0)])
def test_clipped_gaussian_mean_matches_monte_carlo(mean, std, low, high):
    """The closed form of E[clip(X, low, high)] against 2e6 samples (4 standard errors)."""
    x = np.clip(np.random.default_rng(3).normal(mean, std, 2_000_000), low, high)
    got = clipped_gaussian_mean(mean, std, low, high)
    assert abs(float(got) - x.mean()) <= 4 * x.std() / np.sqrt(x.size) + 1e-12
    # no noise: the clipped mean; a mean at a bound gains half the one-sided noise
    assert clipped_gaussian_mean(mean, 0.0, low, high) == pytest.approx(
        np.clip(mean, low, high))
    np.testing.assert_allclose(clipped_gaussian_mean([1.0, 0.0], 0.1, 0.0, 1.0),
                               [1.0 - 0.1 / np.sqrt(2 * np.pi), 0.1 / np.sqrt(2 * np.pi)],
                               rtol=1e-12)


def test_expected_action_is_the_mean_of_the_sampled_actions(residual_run):
    """``expected``: the residual policy acts with the average of the actions its sampled
    Gaussian gives through the env's rule (clip of r, then of base + s r), not with the
    action of its mean; jamgym evaluate runs it deterministically and says so."""
    from agents.evaluate import evaluate

    venv = make_vector_env(2, **TINY_ENV)
    policy = load_policy(residual_run, env=venv)
    obs, _ = venv.reset(seed=[1, 2])
    start = np.ones(2, bool)
    base, _ = policy.controller.predict(obs, episode_start=start)
    mean_act, _ = policy.predict(obs, episode_start=start, deterministic=True)
    policy.expected = True
    got, _ = policy.predict(obs, episode_start=start, deterministic=True)
    mu, sd = policy.policy.gaussian(augment_observation(obs, base))
    z = np.random.default_rng(0).standard_normal((200_000,) + mu.shape)
    low, high = venv.single_action_space.low, venv.single_action_space.high
    samples = residual_action(np.broadcast_to(base, z.shape), mu + sd * z, policy.scale,
                              low, high).astype(np.float64)
    se = samples.std(axis=0) / np.sqrt(len(z))
    assert np.all(np.abs(got - samples.mean(axis=0)) <= 4 * se + 1e-6)
    # at the vented base's vacuum (0, a bound) the clip keeps only the noise's upper half:
    # the average is above the mean's action
    assert np.all(base[:, 0] == 0.0) and np.all(got[:, 0] > mean_act[:, 0] + 0.02)
    venv.close()

    kw = dict(model=str(residual_run), episodes=2, seed=7, env_kwargs=TINY_ENV, num_envs=2,
              progress=False)
    a, b = evaluate("ppo", expected=True, **kw), evaluate("ppo", expected=True, **kw)
    assert a["expected"] is True and a["deterministic"] is True
    np.testing.assert_array_equal(a["returns"], b["returns"])
    assert evaluate("ppo", **kw)["expected"] is False
    with pytest.raises(ValueError, match="expected=True.*deterministic=False"):
        evaluate("ppo", expected=True, deterministic=False, **kw)


def test_stochastic_run_evaluations_leave_the_training_unchanged(tmp_path):
    """``eval_deterministic: false``: the run's evaluations sample (and differ from the
    mean action's), the training is the same step for step, and the saved model keeps the
    choice as jamgym evaluate's default."""
    import csv

    import torch
    from stable_baselines3 import PPO

    runs = {}
    for det in (True, False):
        hp = {**HP, "eval_deterministic": det}
        runs[det] = train(timesteps=64, seed=4, out_dir=tmp_path / f"det{det}",
                          **{**RUN, "hyperparams": hp})
    models = {d: PPO.load(r / "last_model.zip", device="cpu") for d, r in runs.items()}
    for a, b in zip(models[True].policy.parameters(), models[False].policy.parameters(),
                    strict=True):
        assert torch.equal(a, b)
    evals = {}
    for d, r in runs.items():
        with (r / "evaluations.csv").open() as f:
            evals[d] = [float(row["mean_return"]) for row in csv.DictReader(f)]
    assert len(evals[True]) == len(evals[False]) == 2 and evals[True] != evals[False]
    assert models[False].jamgym_deterministic is False
    policy = load_policy(runs[False], env=make_vector_env(1, **TINY_ENV))
    assert policy.deterministic is False
    # jamgym evaluate samples the noise of episode i from the stream of its seed: on the
    # held-out seeds it replays the run's (sampled) evaluation of its best model
    import json

    from agents.evaluate import evaluate

    best = json.loads((runs[False] / "best.json").read_text())
    with (runs[False] / "evaluations.csv").open() as f:
        row = next(r for r in csv.DictReader(f) if int(r["timesteps"]) == best["timesteps"])
    res = evaluate("ppo", model=str(runs[False]), episodes=2, seed=10_000,
                   env_kwargs=TINY_ENV, num_envs=2, progress=False)
    assert res["deterministic"] is False
    # the trainer's returns are VecMonitor's float32 sums
    np.testing.assert_allclose(res["returns"], [float(x) for x in row["returns"].split()],
                               rtol=1e-5)


@pytest.mark.parametrize("residual", ["pid", None])
def test_expected_run_evaluations_replay_in_jamgym_evaluate(tmp_path, residual):
    """``eval_expected: true``: the trainer's evaluations (the model's r on ResidualVecEnv,
    inverted from the clipped Gaussian's mean; or, for a plain policy, that mean in
    [-1, 1]) give the returns that jamgym evaluate gets from the loaded policy (the closed
    form on the env's actions), which it runs that way by default; the training is that
    of a run evaluated on the mean action."""
    import csv
    import json

    import torch
    from stable_baselines3 import PPO

    from agents.evaluate import evaluate

    base = {**HP, "residual": residual}
    hp = {**base, "eval_expected": True}
    run = train(timesteps=64, seed=4, out_dir=tmp_path / "exp", **{**RUN, "hyperparams": hp})
    plain = train(timesteps=64, seed=4, out_dir=tmp_path / "plain",
                  **{**RUN, "hyperparams": base})
    a, b = (PPO.load(r / "last_model.zip", device="cpu") for r in (run, plain))
    for x, y in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert torch.equal(x, y)
    assert a.jamgym_expected is True and b.jamgym_expected is False
    best = json.loads((run / "best.json").read_text())
    with (run / "evaluations.csv").open() as f:
        row = next(r for r in csv.DictReader(f) if int(r["timesteps"]) == best["timesteps"])
    res = evaluate("ppo", model=str(run), episodes=2, seed=10_000, env_kwargs=TINY_ENV,
                   num_envs=2, progress=False)
    assert res["expected"] is True and res["deterministic"] is True
    want = [float(x) for x in row["returns"].split()]
    np.testing.assert_allclose(sorted(res["returns"]), sorted(want), rtol=1e-5)
    with (plain / "evaluations.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [float(r["mean_return"]) for r in rows] != [
        float(r["mean_return"]) for r in csv.DictReader((run / "evaluations.csv").open())]


def test_residual_run_resumes_at_its_step_count(tmp_path):
    """... with its controller's parameters (saved with the model, rebuilt on loading)."""
    hp = {**HP, "residual_params": {"vent_on": "target"}}
    run = train(timesteps=64, seed=2, out_dir=tmp_path / "run", **{**RUN, "hyperparams": hp})
    train(resume=run, timesteps=128)
    import json

    states = sorted((run / "checkpoints").glob("state_*_steps.json"))
    assert sorted(json.loads(p.read_text())["num_timesteps"] for p in states) == [64, 128]
    from stable_baselines3 import PPO

    model = PPO.load(run / "last_model.zip", device="cpu")
    assert model.num_timesteps == 128
    assert model.jamgym_residual == {"controller": "pid", "params": {"vent_on": "target"},
                                     "scale": 0.3}
    policy = load_policy(run / "last_model.zip", env=make_vector_env(1, **TINY_ENV))
    assert policy.controller.vent_on == "target"


def test_a_run_saved_before_eval_deterministic_resumes_deterministic(tmp_path):
    import yaml

    run = train(timesteps=64, seed=3, out_dir=tmp_path / "run", **RUN)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    del cfg["hyperparams"]["eval_deterministic"]  # as an older release wrote it
    (run / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    train(resume=run, timesteps=128)
    from stable_baselines3 import PPO

    model = PPO.load(run / "last_model.zip", device="cpu")
    assert model.num_timesteps == 128 and model.jamgym_deterministic is True


@pytest.mark.parametrize("hp, message", [
    ({"residual": "pdi"}, r"residual='pdi' is not one of 'pid', 'bang-bang'"),
    ({"residual_scale": 0.0}, r"residual_scale=0.0 is outside the valid range \(0, 1\]"),
    ({"residual_scale": 1.5}, r"residual_scale=1.5 is outside the valid range \(0, 1\]"),
    ({"residual_params": {"kp_typo": 1.0}}, r"residual_params=\{'kp_typo': 1.0\} for the 'pid'"),
    ({"residual_params": [1]}, r"residual_params must be a mapping"),
    ({"residual_params": {"vent_on": "load"}},
     r"for the 'pid' controller: vent_on='load' is not one of error, target"),
    ({"eval_expected": True, "eval_deterministic": False},
     r"eval_expected=True acts deterministically .* needs eval_deterministic=True"),
    ({"eval_expected": "yes"}, r"eval_expected"),
])
def test_bad_residual_hyperparameters_name_the_field(tmp_path, hp, message):
    with pytest.raises(TrainConfigError, match=message):
        train(timesteps=64, out_dir=tmp_path / "run", **{**RUN, "hyperparams": {**HP, **hp}})


def test_cli_residual_none_trains_a_plain_policy(tmp_path):
    run = train(timesteps=64, seed=1, out_dir=tmp_path / "plain", residual="none",
                **{**RUN, "hyperparams": {k: v for k, v in HP.items() if k != "residual"}})
    policy = load_policy(run)  # a plain policy needs no env
    assert not isinstance(policy, ResidualPolicy)
    with pytest.raises(TrainConfigError, match="residual='pdi' is not one of"):
        train(timesteps=64, out_dir=tmp_path / "bad", residual="pdi", **RUN)


def test_cli_residual_option(tmp_path, capsys):
    from agents.cli import main

    argv = ["train", "ppo", "--timesteps", "64", "--out", str(tmp_path / "x"), "--residual"]
    assert main(argv + ["pdi"]) == 2
    assert "residual='pdi' is not one of 'pid'" in capsys.readouterr().err
    assert main(["train", "ppo", "--resume", str(tmp_path), "--residual", "none"]) == 2
    assert "residual cannot be given with resume" in capsys.readouterr().err
