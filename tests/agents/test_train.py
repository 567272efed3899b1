"""``jamgym train ppo``: the SB3 adapter, training runs, resume, determinism, loading, CLI.

Every run uses a cheap segment (no sleeve, no membrane: ~100 env steps/s), 10-step
episodes and tiny PPO rollouts, so that the whole module takes well under a minute.
"""

from __future__ import annotations

import csv
import json
import pickle
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.cli import main  # noqa: E402
from agents.sb3_vec import GymVecEnvAdapter, make_sb3_vec_env, to_env_action  # noqa: E402
from agents.train import (  # noqa: E402
    TrainConfigError,
    TrainInterrupted,
    load_policy,
    resolve_hyperparams,
    train,
)
from envs.vector import make_vector_env  # noqa: E402
from jamgym import SegmentConfig  # noqa: E402

TINY = {"config": {"sleeve": False, "membrane": False}, "control_period": 0.005,
        "episode_length": 10}
#: the same, as env arguments
TINY_ENV = {**TINY, "config": SegmentConfig(**TINY["config"])}
HP = {"n_steps": 32, "batch_size": 32, "n_epochs": 2,
      "policy_kwargs": {"net_arch": [16]}, "residual": None}  # a plain policy (see test_residual)
#: a rollout is n_steps * n_envs = 64 steps
RUN = dict(n_envs=2, env_kwargs=TINY, hyperparams=HP, eval_freq=64, eval_episodes=2,
           checkpoint_freq=128)


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _params(path: Path) -> dict[str, np.ndarray]:
    from stable_baselines3 import PPO

    model = PPO.load(path, device="cpu")
    return {k: v.detach().cpu().numpy() for k, v in model.policy.state_dict().items()}


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory) -> Path:
    """A 256-step run: evaluations at 0, 64, ..., 256, checkpoints at 128 and 256."""
    return train(timesteps=256, seed=3, out_dir=tmp_path_factory.mktemp("smoke") / "run",
                 **RUN)


# ---------------------------------------------------------------------- the adapter
def test_adapter_matches_the_gymnasium_vector_env():
    same = gym.vector.AutoresetMode.SAME_STEP
    ref = make_vector_env(2, autoreset_mode=same, **TINY_ENV)
    ad = make_sb3_vec_env(2, **TINY_ENV)
    assert ad.num_envs == 2 and ad.observation_space == ref.single_observation_space
    ad.seed(7)
    obs = ad.reset()
    ref_obs, ref_info = ref.reset(seed=[7, 8])
    np.testing.assert_array_equal(obs, ref_obs)
    assert ad.reset_infos[1]["target_index"] == ref_info["target_index"][1]
    rng = np.random.default_rng(0)
    ends = 0
    for step in range(1, 24):
        act = rng.uniform(0, 1, (2, 2)).astype(np.float32)
        obs, rew, done, infos = ad.step(act)
        r_obs, r_rew, r_term, r_trunc, r_info = ref.step(act)
        np.testing.assert_array_equal(obs, r_obs)
        np.testing.assert_array_equal(rew, r_rew.astype(np.float32))
        np.testing.assert_array_equal(done, r_term | r_trunc)
        assert done.tolist() == [step % 10 == 0] * 2  # 10-step episodes
        for i in range(2):
            info = infos[i]
            assert isinstance(info["shape_error"], float)
            assert isinstance(info["unstable"], bool)
            assert info["TimeLimit.truncated"] == bool(r_trunc[i] and not r_term[i])
            if done[i]:
                ends += 1
                np.testing.assert_array_equal(info["terminal_observation"],
                                              r_info["final_obs"][i])
                # the finished step's info, not the reset's
                assert info["shape_error"] == r_info["final_info"]["shape_error"][i]
                assert ad.reset_infos[i]["payload_mass"] == r_info["payload_mass"][i]
            else:
                assert "terminal_observation" not in info
                assert info["shape_error"] == r_info["shape_error"][i]
    assert ends == 4
    ad.close()
    ref.close()


def test_adapter_rescales_actions_and_refuses_next_step_mode():
    low, high = np.zeros(2), np.array([1.0, 2.0])
    np.testing.assert_allclose(to_env_action([[-1, 1], [0, 3]], low, high),
                               [[0, 2], [0.5, 2]])
    venv = make_vector_env(1, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP, **TINY_ENV)
    with pytest.raises(ValueError, match="SAME_STEP"):
        GymVecEnvAdapter(venv)
    venv.close()
    ad = make_sb3_vec_env(1, rescale_actions=True, **TINY_ENV)
    assert ad.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert ad.env_action_space == gym.spaces.Box(0.0, 1.0, (2,), np.float32)
    assert ad.get_attr("episode_length") == [10]
    ad.close()


def test_adapter_over_gymnasium_sync_vector_env():
    from gymnasium.wrappers import OrderEnforcing

    same = gym.vector.AutoresetMode.SAME_STEP
    sync = gym.vector.SyncVectorEnv([lambda: gym.make("JamSegment-v0", **TINY_ENV)] * 2,
                                    autoreset_mode=same)
    ad = GymVecEnvAdapter(sync)
    native = make_sb3_vec_env(2, **TINY_ENV)
    assert ad.env_is_wrapped(OrderEnforcing) == [True, True]
    ad.seed(3)
    native.seed(3)
    np.testing.assert_array_equal(ad.reset(), native.reset())
    for _ in range(10):
        act = np.full((2, 2), 0.3, np.float32)
        obs, rew, done, infos = ad.step(act)
        n_obs, n_rew, n_done, n_infos = native.step(act)
        np.testing.assert_array_equal(obs, n_obs)
        np.testing.assert_array_equal(rew, n_rew)
    assert done.all() and n_done.all()
    np.testing.assert_array_equal(infos[0]["terminal_observation"],
                                  n_infos[0]["terminal_observation"])
    assert infos[1]["TimeLimit.truncated"] and infos[1].keys() == n_infos[1].keys()
    ad.close()
    native.close()


# ---------------------------------------------------------------------- hyperparameters
def test_yaml_defaults_fit_the_sample_budget():
    hp = resolve_hyperparams()
    assert 50_000 <= hp["n_timesteps"] <= 100_000
    rollout = hp["n_steps"] * hp["n_envs"]
    assert 40 <= hp["n_timesteps"] // rollout <= 200  # PPO updates in the budget
    assert rollout % hp["batch_size"] == 0
    assert hp["n_steps"] >= 100  # at least one whole default episode per env
    flat = resolve_hyperparams({"gamma": 0.98, "policy_kwargs": {"log_std_init": -2.0}},
                               n_envs=3)
    assert flat["gamma"] == 0.98 and flat["n_envs"] == 3
    assert flat["policy_kwargs"]["log_std_init"] == -2.0
    assert flat["policy_kwargs"]["net_arch"] == hp["policy_kwargs"]["net_arch"]
    keyed = resolve_hyperparams({"default": {"gamma": 0.9}, "JamSegment-v0": {"gamma": 0.95}})
    assert keyed["gamma"] == 0.95


def test_v1_takes_the_v0_budget_with_a_bang_bang_residual():
    v0, v1 = resolve_hyperparams(), resolve_hyperparams(env_id="JamSegment-v1")
    assert v0["residual"] == "pid" and v1["residual"] == "bang-bang"
    # the base vents on a new target only; the selection takes twice v0's episodes
    # and its hold is retuned for v1
    assert v0["residual_params"] == {}
    assert v1["residual_params"] == {"vent_on": "target", "mean_time": 1.0, "relax_delay": 0.0}
    assert (v0["eval_episodes"], v1["eval_episodes"]) == (8, 16)
    # v1 evaluates with the mean of the clipped Gaussian
    assert v0["eval_deterministic"] is True and v1["eval_deterministic"] is True
    assert v0["eval_expected"] is False and v1["eval_expected"] is True
    own = ("residual", "residual_params", "eval_episodes", "eval_expected")
    assert {k: x for k, x in v1.items() if k not in own} == \
        {k: x for k, x in v0.items() if k not in own}


# ---------------------------------------------------------------------- a training run
def test_smoke_run_writes_the_run_directory(smoke_run):
    run = smoke_run
    for name in ("config.yaml", "command.txt", "last_model.zip", "vecnormalize.pkl",
                 "best_model.zip", "best_vecnormalize.pkl", "evaluations.csv",
                 "evaluations.npz", "episodes.csv", "learning_curve.png", "logs/progress.csv"):
        assert (run / name).is_file(), name
    evals = _rows(run / "evaluations.csv")
    assert [int(r["timesteps"]) for r in evals] == [0, 64, 128, 192, 256]
    assert all(r["n_episodes"] == "2" and float(r["mean_length"]) == 10 for r in evals)
    npz = np.load(run / "evaluations.npz")
    assert npz["results"].shape == (5, 2)
    assert sorted(int(p.name.split("_")[1]) for p in (run / "checkpoints").glob("model_*")) \
        == [128, 256]
    state = json.loads((run / "checkpoints" / "state_256_steps.json").read_text())
    assert state["num_timesteps"] == 256
    eps = _rows(run / "episodes.csv")
    assert len(eps) == 2 * (128 // 10) and all(r["length"] == "10" for r in eps)
    import yaml

    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["timesteps"] == 256 and cfg["seed"] == 3 and cfg["env_kwargs"] == TINY
    assert cfg["hyperparams"]["n_steps"] == 32 and cfg["eval_seeds"] == [10_000, 10_001]
    assert cfg["training_seeds"] == [3, 4]
    assert (run / "command.txt").read_text().startswith("agents.train.train(")


def test_load_policy_normalises_with_the_saved_statistics(smoke_run):
    from stable_baselines3 import PPO

    pol = load_policy(smoke_run)
    assert pol.model_path.name == "best_model.zip"
    assert pol.stats_path.name == "best_vecnormalize.pkl"
    ad = make_sb3_vec_env(2, **TINY_ENV)
    ad.seed(10_000)
    obs = ad.reset()
    for _ in range(3):
        obs, *_ = ad.step(np.full((2, 2), 0.5, np.float32))
    ad.close()
    mean0 = pol.vec_normalize.obs_rms.mean.copy()
    action, state = pol.predict(obs)
    assert state is None and action.shape == (2, 2)
    assert pol.action_space.contains(action[0]) and pol.action_space.contains(action[1])
    single, _ = pol.predict(obs[0])
    np.testing.assert_allclose(single, action[0], rtol=1e-6)
    np.testing.assert_array_equal(pol.vec_normalize.obs_rms.mean, mean0)  # never updated
    # the same as the SB3 model on observations normalised by the saved statistics
    with (smoke_run / "best_vecnormalize.pkl").open("rb") as f:
        vn = pickle.load(f)
    model = PPO.load(smoke_run / "best_model.zip", device="cpu")
    raw, _ = model.predict(vn.normalize_obs(obs), deterministic=True)
    np.testing.assert_allclose(action, to_env_action(raw, np.zeros(2), np.ones(2)), rtol=1e-6)
    assert not np.allclose(vn.normalize_obs(obs), obs)  # the statistics do something
    # a checkpoint .zip takes its own statistics; the last model takes vecnormalize.pkl
    ck = load_policy(smoke_run / "checkpoints" / "model_128_steps.zip")
    assert ck.stats_path.name == "vecnormalize_128_steps.pkl"
    # the run's env arguments travel with the policy (for evaluation on the same env)
    assert ck.config["seed"] == 3 and ck.env_kwargs == TINY_ENV == pol.env_kwargs
    assert load_policy(smoke_run / "last_model.zip").stats_path.name == "vecnormalize.pkl"


def test_same_seed_gives_identical_policy_parameters(smoke_run, tmp_path):
    again = train(timesteps=256, seed=3, out_dir=tmp_path / "again", **RUN)
    a, b = _params(smoke_run / "last_model.zip"), _params(again / "last_model.zip")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert _rows(smoke_run / "evaluations.csv")[-1]["returns"] == \
        _rows(again / "evaluations.csv")[-1]["returns"]
    first = _params(smoke_run / "checkpoints" / "model_128_steps.zip")
    assert any(not np.array_equal(first[k], a[k]) for k in a)  # it did train


# ---------------------------------------------------------------------- resume
def test_resume_continues_an_interrupted_run(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_rollout_start(self) -> None:
            if self.num_timesteps >= 192:
                raise KeyboardInterrupt

        def _on_step(self) -> bool:
            return True

    class Record(BaseCallback):
        seen: dict = {}

        def _on_training_start(self) -> None:
            rms = self.model.get_vec_normalize_env().obs_rms
            Record.seen.update(t=self.model.num_timesteps, mean=rms.mean.copy(),
                               var=rms.var.copy(), count=rms.count,
                               reset_obs=self.model._last_original_obs.copy())

        def _on_step(self) -> bool:
            return True

    run = tmp_path / "run"
    with pytest.raises(TrainInterrupted, match=f"checkpoint at 192 steps .* --resume {run}"):
        train(timesteps=256, seed=5, out_dir=run, callback=Interrupt(), **RUN)
    assert not (run / "last_model.zip").exists()
    assert [int(r["timesteps"]) for r in _rows(run / "evaluations.csv")] == [0, 64, 128, 192]
    # the interrupt saved a checkpoint where the run stood
    with (run / "checkpoints" / "vecnormalize_192_steps.pkl").open("rb") as f:
        saved = pickle.load(f).obs_rms
    before = [r for r in _rows(run / "episodes.csv") if int(r["timesteps"]) <= 192]

    out = train(resume=run, callback=Record())
    assert out == run
    seen = Record.seen
    assert seen["t"] == 192  # the interrupt's checkpoint
    # the checkpoint's statistics, updated (as at every reset) by the new episodes' first
    # observations only
    saved.update(seen["reset_obs"])
    np.testing.assert_array_equal(seen["mean"], saved.mean)
    np.testing.assert_array_equal(seen["var"], saved.var)
    assert seen["count"] == saved.count
    assert PPO.load(run / "last_model.zip").num_timesteps == 256  # the config's target
    # the evaluation after the checkpoint is redone once: the files continue, no duplicates
    assert [int(r["timesteps"]) for r in _rows(run / "evaluations.csv")] == \
        [0, 64, 128, 192, 256]
    assert np.load(run / "evaluations.npz")["timesteps"].tolist() == [0, 64, 128, 192, 256]
    # episodes up to the checkpoint kept, then the resumed envs' new episodes (from 192)
    eps = _rows(run / "episodes.csv")
    assert eps[:len(before)] == before
    assert [int(r["timesteps"]) for r in eps[len(before):]] == \
        [t for t in range(212, 257, 20) for _ in range(2)]
    assert sorted(p.name for p in (run / "checkpoints").glob("state_*")) == \
        ["state_128_steps.json", "state_192_steps.json", "state_256_steps.json"]
    lines = (run / "command.txt").read_text().splitlines()
    assert len(lines) == 3 and "resumed from checkpoint at 192 steps" in lines[1]
    assert "resume=" in lines[2]

    # a finished run resumes to nothing; a new target extends it
    assert train(resume=run) == run
    train(resume=run, timesteps=320)
    assert PPO.load(run / "last_model.zip").num_timesteps == 320
    import yaml

    assert yaml.safe_load((run / "config.yaml").read_text())["timesteps"] == 320


def test_interrupt_before_the_first_checkpoint_saves_one_to_resume_from(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_rollout_start(self) -> None:
            if self.num_timesteps >= 64:
                raise KeyboardInterrupt

        def _on_step(self) -> bool:
            return True

    run = tmp_path / "run"
    with pytest.raises(TrainInterrupted) as info:
        train(timesteps=192, seed=5, out_dir=run, callback=Interrupt(), **RUN)
    assert info.value.step == 64 and info.value.run_dir == run  # checkpoint_freq is 128
    for name in ("model_64_steps.zip", "vecnormalize_64_steps.pkl", "state_64_steps.json"):
        assert (run / "checkpoints" / name).is_file(), name
    # a new run into it points to --resume, which goes on from the interrupt
    with pytest.raises(TrainConfigError, match=f"resume it with --resume {run}"):
        train(timesteps=64, out_dir=run, **RUN)
    assert train(resume=run) == run
    assert PPO.load(run / "last_model.zip").num_timesteps == 192
    assert [int(r["timesteps"]) for r in _rows(run / "evaluations.csv")] == [0, 64, 128, 192]


def test_failed_resume_changes_no_file_of_the_run(tmp_path):
    run = tmp_path / "run"
    train(timesteps=128, seed=2, out_dir=run, **RUN)
    # checkpoints at 128 only (checkpoint_freq 128); damage its model file
    (run / "checkpoints" / "model_128_steps.zip").write_bytes(b"not a zip")
    files = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    with pytest.raises(TrainConfigError, match=r"checkpoint at 128 steps cannot be loaded .*"
                                               r"nothing was changed. Delete its files"):
        train(resume=run, timesteps=192)
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == files


def test_cli_interrupt_message_leads_to_a_resume_that_works(tmp_path, capsys, monkeypatch):
    from stable_baselines3 import PPO

    def interrupted_update(self, *a, **k):
        raise KeyboardInterrupt  # Ctrl-C during the first PPO update

    run = tmp_path / "run"
    argv = ["train", "ppo", "--timesteps", "128", "--n-envs", "2", "--out", str(run),
            "--env-kwargs", json.dumps(TINY), "--eval-freq", "0", "--checkpoint-freq", "0",
            "--residual", "none", "--quiet", "--no-progress"]
    hp = tmp_path / "hp.yaml"
    hp.write_text("n_steps: 32\nbatch_size: 32\nn_epochs: 1\npolicy_kwargs: {net_arch: [8]}\n")
    argv += ["--hyperparams", str(hp)]
    with monkeypatch.context() as m:
        m.setattr(PPO, "train", interrupted_update)
        assert main(argv) == 130
    err = capsys.readouterr().err
    assert f"checkpoint at 64 steps in {run}: continue with --resume {run}" in err
    assert main(["train", "ppo", "--resume", str(run), "--quiet", "--no-progress"]) == 0
    assert PPO.load(run / "last_model.zip").num_timesteps == 128


def test_unwritable_out_dir_is_refused_before_training(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(TrainConfigError, match="cannot be written"):
        train(timesteps=64, out_dir=blocker / "run", **RUN)
    with pytest.raises(TrainConfigError, match="cannot be written"):
        train(timesteps=64, out_dir="/proc/jamgym_run", **RUN)


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kwargs, message", [
    (dict(timesteps=0), r"timesteps=0 is outside the valid range \[1, inf\]"),
    (dict(n_envs=0), r"n_envs=0 is outside the valid range \[1, inf\]"),
    (dict(seed=9999, n_envs=2), r"seed=9999 is outside the valid range \[0, 9998\]"),
    (dict(eval_episodes=0), r"eval_episodes=0 is outside the valid range"),
    (dict(hyperparams={"n_step": 8}), r"unknown hyperparameter 'n_step'.*valid: .*n_steps"),
    (dict(hyperparams={"policy_kwargs": {"layers": [8]}}),
     r"unknown hyperparameter policy_kwargs.layers"),
    (dict(hyperparams={"gamma": 1.5}), r"gamma=1.5 is outside the valid range \[0, 1\]"),
    (dict(hyperparams={"learning_rate": "lin_x"}), r"learning_rate='lin_x' is not valid"),
    (dict(hyperparams={"batch_size": 512, "n_steps": 8}, n_envs=2),
     r"batch_size=512 is outside the valid range \[2, n_steps \* n_envs = 16\]"),
    (dict(env_kwargs={"episode_len": 5}), r"env_kwargs key 'episode_len' is not"),
    (dict(env_kwargs="{bad json"), r"is not valid JSON"),
    (dict(env_kwargs={"config": {"n_cores": 5}}), r"config keys \['n_cores'\]"),
    (dict(env_kwargs={"control_period": -1.0}), r"control_period=-1.0 is outside"),
])
def test_bad_input_names_the_field_and_range(tmp_path, kwargs, message):
    out = tmp_path / "run"
    args = {**RUN, "timesteps": 64, "out_dir": out, **kwargs}
    with pytest.raises(TrainConfigError, match=message):
        train(**args)
    assert not (out / "config.yaml").exists()


def test_bad_resume_and_out_dirs(smoke_run, tmp_path):
    with pytest.raises(TrainConfigError, match="not a run directory"):
        train(resume=tmp_path)
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "config.yaml").write_text((smoke_run / "config.yaml").read_text())
    with pytest.raises(TrainConfigError, match="has no checkpoint in .*nothing to resume"):
        train(resume=bare)
    with pytest.raises(TrainConfigError, match="seed cannot be given with resume"):
        train(resume=smoke_run, seed=1)
    with pytest.raises(TrainConfigError, match=r"timesteps=100 is outside the valid range "
                                               r"\[257, inf\]"):
        train(resume=smoke_run, timesteps=100)
    with pytest.raises(TrainConfigError, match="already holds a run"):
        train(timesteps=64, out_dir=smoke_run, **{k: v for k, v in RUN.items()})
    with pytest.raises(FileNotFoundError, match="neither a run directory nor a model"):
        load_policy(tmp_path / "missing.zip")


# ---------------------------------------------------------------------- command line
def test_cli_train_ppo_writes_the_run_files(tmp_path, capsys):
    hp = tmp_path / "hp.yaml"
    hp.write_text("JamSegment-v0:\n  n_steps: 32\n  batch_size: 32\n  n_epochs: 1\n"
                  "  policy_kwargs: {net_arch: [8]}\n")
    run = tmp_path / "cli_run"
    argv = ["train", "ppo", "--timesteps", "128", "--n-envs", "2", "--seed", "1",
            "--out", str(run), "--env-kwargs", json.dumps(TINY), "--hyperparams", str(hp),
            "--eval-freq", "64", "--eval-episodes", "2", "--checkpoint-freq", "64", "--quiet"]
    assert main(argv) == 0
    assert capsys.readouterr().out.strip() == str(run)
    for name in ("command.txt", "config.yaml", "last_model.zip", "vecnormalize.pkl",
                 "best_model.zip", "evaluations.csv"):
        assert (run / name).is_file(), name
    assert (run / "learning_curve.png").stat().st_size > 10_000
    cmd = (run / "command.txt").read_text()
    assert cmd.startswith("jamgym train ppo --timesteps 128 --n-envs 2 --seed 1")
    import yaml

    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["hyperparams"]["n_epochs"] == 1 and cfg["hyperparams"]["checkpoint_freq"] == 64
    # the YAML's default for JamSegment-v0: a residual policy on the PID, which needs its env
    assert cfg["hyperparams"]["residual"] == "pid"
    with pytest.raises(ValueError, match="needs env="):
        load_policy(run)
    venv = make_vector_env(1, **TINY_ENV)
    assert load_policy(run, env=venv).predict(np.zeros(124, np.float32))[0].shape == (2,)
    venv.close()

    assert main(["train", "ppo", "--timesteps", "0", "--out", str(tmp_path / "x")]) == 2
    assert "timesteps=0 is outside the valid range" in capsys.readouterr().err
    assert main(["train", "ppo", "--resume", str(run), "--n-envs", "4"]) == 2
    assert "n_envs cannot be given with resume" in capsys.readouterr().err


def test_help_does_not_import_torch():
    code = ("import sys\nfrom agents.cli import main\ntry:\n    main(['train', 'ppo', '--help'])\n"
            "except SystemExit:\n    pass\nprint('TORCH' if 'torch' in sys.modules else 'OK')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[2])
    assert "--resume RUN_DIR" in res.stdout
    assert res.stdout.strip().endswith("OK")


def test_evaluate_command_runs_a_trained_policy(smoke_run, tmp_path, capsys):
    """``jamgym evaluate --agent ppo`` reports the returns that the reloaded policy earns
    when stepped by hand in a single env on the same reset seeds (5 and 6)."""
    out = tmp_path / "eval"
    argv = ["evaluate", "--agent", "ppo", "--model", str(smoke_run), "--episodes", "2",
            "--seed", "5", "--env-kwargs", json.dumps(TINY), "--out", str(out),
            "--no-progress"]
    assert main(argv) == 0
    stdout = capsys.readouterr().out
    assert "JamSegment-v0: 2 episodes per agent, reset seeds 5..6" in stdout
    assert f"wrote {out / 'results.json'}" in stdout
    res = json.loads((out / "results.json").read_text())["ppo"]
    assert [e["seed"] for e in res["per_episode"]] == [5, 6]
    policy = load_policy(smoke_run)
    env = gym.make("JamSegment-v0", **TINY_ENV)
    for ep in res["per_episode"]:
        obs, _ = env.reset(seed=ep["seed"])
        total, steps, done = 0.0, 0, False
        while not done:
            obs, r, term, trunc, _ = env.step(policy.predict(obs, deterministic=True)[0])
            total += float(r)
            steps += 1
            done = term or trunc
        assert ep["length"] == steps == TINY["episode_length"]
        assert ep["return"] == pytest.approx(total, rel=1e-6, abs=1e-9)
    assert res["mean_return"] == pytest.approx(np.mean([e["return"]
                                                        for e in res["per_episode"]]))
    env.close()


def test_evaluate_ppo_returns_do_not_depend_on_the_batch_size(smoke_run):
    """jamgym evaluate of a PPO policy: every episode's metrics the same bits with 1, 2 or 3
    episodes at once, acting on the mean or sampling (agents.actor: a row's action does not
    depend on the rows beside it; torch's batched forward pass changed the last bits)."""
    from agents.evaluate import evaluate

    kw = dict(model=str(smoke_run), episodes=3, seed=10_000, env_kwargs=TINY_ENV,
              progress=False)
    for det in (True, False):
        runs = [evaluate("ppo", num_envs=n, deterministic=det, **kw) for n in (1, 2, 3)]
        assert runs[0]["deterministic"] is det
        for res in runs[1:]:
            assert res["returns"] == runs[0]["returns"]
            assert res["per_episode"] == runs[0]["per_episode"]



def test_trainer_env_ids_match_the_vector_envs():
    # agents.train keeps its own copy (it imports no env at module level, for a fast CLI)
    import agents.train as tr
    import envs.vector as vec

    assert tr.ENV_IDS == vec.ENV_IDS
    assert all(k in gym.registry for k in tr.ENV_IDS)
