"""``agents.evaluate`` and ``jamgym evaluate``: determinism, batch size, metrics, files."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from agents.cli import main
from agents.evaluate import evaluate

#: tiny episodes: 10 control steps of 5 ms, one target (0.6 of the tendon maximum); the
#: payload is hung at step 4-6
KW = {"control_period": 0.005, "episode_length": 10, "target_actuations": [0.6]}


def test_evaluate_is_deterministic_and_independent_of_the_batch_size():
    a = evaluate("bang-bang", 3, 7, KW, num_envs=1, progress=False)
    b = evaluate("bang-bang", 3, 7, KW, num_envs=2, progress=False)  # a batch of 2, then 1
    c = evaluate("bang-bang", 3, 7, KW, num_envs=1, progress=False)
    assert a["per_episode"] == b["per_episode"] == c["per_episode"]
    assert a["seeds"] == [7, 8, 9] and [e["seed"] for e in a["per_episode"]] == [7, 8, 9]
    assert a["num_envs"] == 1 and b["num_envs"] == 2
    eps = a["per_episode"]
    assert len({e["payload_mass"] for e in eps}) == 3  # the seeds drive the episodes
    assert all(e["length"] == 10 and not e["unstable"] for e in eps)
    r = np.array(a["returns"])
    assert a["mean_return"] == pytest.approx(r.mean())
    assert a["std_return"] == pytest.approx(r.std(ddof=1))
    assert a["stderr_return"] == pytest.approx(r.std(ddof=1) / math.sqrt(3))
    assert a["env_kwargs"] == KW


def test_metrics_follow_their_definitions():
    never = evaluate("never-jam", 1, 0, KW, progress=False, record=True)
    always = evaluate("always-jam", 1, 0, KW, progress=False)
    (n,), (a,) = never["per_episode"], always["per_episode"]
    assert n["vacuum_duty"] == 0.0 and a["vacuum_duty"] > 0.1
    trace = never["trace"]
    period = trace["time"][-1] / 10  # the simulated control period, ~0.005 s
    assert period == pytest.approx(0.005, rel=1e-2)
    # a = 0.6 (the target's feed-forward) at every step: sum a^2 dt
    assert n["actuation_energy"] == pytest.approx(10 * 0.36 * period, rel=1e-6)
    assert n["payload_deflection"] >= n["final_payload_deflection"] > 0.0
    assert trace["obs"].shape == (11, 124) and trace["action"].shape == (10, 2)
    assert trace["shape_error"][-1] == pytest.approx(n["final_shape_error"])
    assert max(trace["payload_deflection"]) == pytest.approx(n["payload_deflection"])
    assert np.mean(trace["vacuum"][1:]) == pytest.approx(n["vacuum_duty"])


def test_cli_writes_results_and_plots(tmp_path, capsys):
    argv = ["evaluate", "--agent", "pid", "--agent", "open-loop", "--episodes", "2",
            "--seed", "1", "--out", str(tmp_path), "--plot", "--no-progress",
            "--env-kwargs", json.dumps(KW), "--params", '{"pid": {"kp": 3.0}}']
    assert main(argv) == 0
    out = capsys.readouterr().out
    results = json.loads((tmp_path / "results.json").read_text())
    assert list(results) == ["pid", "open-loop"]
    for name, r in results.items():
        assert name in out
        assert r["seeds"] == [1, 2] and len(r["returns"]) == 2
        assert r["mean_return"] == pytest.approx(np.mean(r["returns"]))
        assert r["env_kwargs"] == KW
        assert (tmp_path / f"episode_{name}.png").stat().st_size > 10_000
    assert results["pid"]["params"] == {"kp": 3.0}
    with (tmp_path / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["agent"] for r in rows] == ["pid", "open-loop"]
    for row in rows:
        assert float(row["mean_return"]) == pytest.approx(results[row["agent"]]["mean_return"])
        assert int(row["unstable_count"]) == 0
    # one row per episode, every float to its last bit (episode-by-episode comparison)
    with (tmp_path / "episodes.csv").open() as f:
        eps = list(csv.DictReader(f))
    assert [(r["agent"], int(r["seed"])) for r in eps] == [
        (n, s) for n in ("pid", "open-loop") for s in (1, 2)]
    for row, ep in zip(eps, [e for r in results.values() for e in r["per_episode"]],
                       strict=True):
        assert float(row["return"]) == ep["return"]
        assert float(row["final_shape_error"]) == ep["final_shape_error"]


def test_cli_all_agents_and_video(tmp_path, capsys):
    assert main(["evaluate", "--agent", "all", "--episodes", "1", "--out", str(tmp_path),
                 "--no-progress", "--env-kwargs", json.dumps(KW)]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert list(results) == ["pid", "bang-bang", "never-jam", "always-jam", "open-loop"]
    table = capsys.readouterr().out
    assert all(name in table for name in results)
    best = max(results, key=lambda n: results[n]["mean_return"])
    assert f"return minus {best}'s, paired by episode" in table
    # every agent met the same episode
    assert len({r["per_episode"][0]["payload_mass"] for r in results.values()}) == 1
    gif_dir = tmp_path / "gif"
    assert main(["evaluate", "--agent", "never-jam", "--episodes", "1", "--out", str(gif_dir),
                 "--no-progress", "--video", "--env-kwargs",
                 json.dumps(dict(KW, episode_length=4))]) == 0
    from PIL import Image

    with Image.open(gif_dir / "episode_never-jam.gif") as im:
        assert im.format == "GIF" and im.n_frames == 5  # the reset frame and 4 steps


def test_cli_rejects_ppo_without_a_model(tmp_path, capsys):
    assert main(["evaluate", "--agent", "ppo", "--out", str(tmp_path)]) == 2
    assert "jamgym evaluate: error: --agent ppo needs --model" in capsys.readouterr().err


def test_paired_differences_against_a_hand_computed_example():
    from agents.evaluate import format_paired, paired_differences

    seeds = [0, 1, 2, 3]
    res = {"pid": {"mean_return": -2.0, "returns": [-1.0, -3.0, -2.0, -2.0], "seeds": seeds},
           "bang-bang": {"mean_return": -4.0, "returns": [-3.0, -5.0, -4.0, -4.0],
                         "seeds": seeds},
           "ppo": {"mean_return": -1.0, "returns": [-0.5, -2.0, -1.5, 0.0], "seeds": seeds}}
    ref, d = paired_differences(res)
    assert ref == "pid"  # the best controller; ppo is never the default reference
    # ppo - pid = [0.5, 1.0, 0.5, 2.0]: mean 1.0, sample std sqrt(0.5), se sqrt(0.5)/2
    assert d["ppo"]["mean"] == pytest.approx(1.0)
    assert d["ppo"]["stderr"] == pytest.approx(np.sqrt(0.5) / 2)
    assert d["ppo"]["wins"] == 4 and d["bang-bang"]["wins"] == 0
    assert d["bang-bang"]["stderr"] == 0.0 and d["pid"]["mean"] == 0.0
    assert "ppo: +1.000 ± 0.354 (4/4)" in format_paired(res)
    with pytest.raises(ValueError, match="different seeds"):
        paired_differences({**res, "x": {"mean_return": 0.0, "returns": [0.0] * 4,
                                         "seeds": [9, 1, 2, 3]}})
    with pytest.raises(ValueError, match="reference='foo' is not one of"):
        paired_differences(res, "foo")


def _foreign_model(tmp_path, obs_size: int = 187, n_act: int = 5):
    """A PPO policy (untrained) for an env of other spaces (the default 3D env's), saved
    with its statistics as a training run saves them."""
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    class Other(gym.Env):
        observation_space = gym.spaces.Box(-2.0, 2.0, (obs_size,), np.float32)
        action_space = gym.spaces.Box(0.0, 1.0, (n_act,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(obs_size, np.float32), {}

        def step(self, action):
            return np.zeros(obs_size, np.float32), 0.0, False, True, {}

    venv = VecNormalize(DummyVecEnv([Other]))
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=8,
                policy_kwargs={"net_arch": [4]}, device="cpu")
    model.save(tmp_path / "model.zip")
    venv.save(tmp_path / "vecnormalize.pkl")
    return tmp_path / "model.zip"


def test_evaluate_ppo_refuses_a_model_of_another_env_before_building_it(tmp_path, capsys,
                                                                       monkeypatch):
    """The command line compares the model's spaces with the env's (from the arguments
    alone: no env is built) and fails as argparse does (exit status 2), naming both."""
    path = _foreign_model(tmp_path)
    import envs.vector

    def no_env(*args, **kwargs):
        raise AssertionError("an env was built")

    monkeypatch.setattr(envs.vector, "make_vector_env", no_env)
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--agent", "ppo", "--model", str(path), "--env", "JamSegment-v0",
              "--episodes", "1", "--no-progress", "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "usage:" in err and "does not fit --env JamSegment-v0" in err, err
    assert "observation space: the policy's has shape (187,) (float32), the env's (124,)" in err
    assert "action space: the policy's has shape (5,) (float32), the env's (2,)" in err
    monkeypatch.undo()
    # the library path checks too, before running an episode
    with pytest.raises(ValueError, match=r"does not fit this env: observation space: .*\(187,\)"):
        evaluate("ppo", 1, 0, KW, progress=False, model=str(path))


def test_env_spaces_for_match_the_built_envs():
    from envs.jam_segment import JamSegmentEnv
    from envs.jam_segment3d import JamSegment3DEnv
    from jamgym import SegmentConfig

    assert [s.shape for s in JamSegmentEnv.spaces_for()] == [(124,), (2,)]
    assert [s.shape for s in JamSegmentEnv.spaces_for(observe_payload=True)] == [(125,), (2,)]
    assert [s.shape for s in JamSegment3DEnv.spaces_for()] == [(187,), (5,)]
    cfg = SegmentConfig(sleeve=False, membrane=False, n_core=11)
    env = JamSegmentEnv(cfg, **KW)
    assert JamSegmentEnv.spaces_for(cfg, **KW) == (env.observation_space, env.action_space)
