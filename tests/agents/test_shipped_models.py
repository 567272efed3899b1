"""The trained models shipped under ``models/`` still are the models the README's rows were
measured with: their env id is registered, their hyperparameters are today's
``agents/ppo.yaml``, their spaces fit the env, and their first action on the first test
seed is the recorded one (a change of the env's start state, observation, the policy code
or the normalisation fails here). Each also runs a short episode."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")

from agents.shipped import check, shipped_models  # noqa: E402

MODELS = shipped_models()


def test_models_are_shipped():
    names = {d.name for d in MODELS}
    assert "ppo_v1" in names, f"models/ holds {sorted(names)}"
    for d in MODELS:
        meta = json.loads((d / "model.json").read_text())
        for key in ("env_id", "command", "code_commit", "machine", "evaluate_command",
                    "result", "fingerprint"):
            assert meta.get(key), f"{d.name}/model.json lacks {key!r}"
        assert (d / "best_model.zip").is_file() and (d / "best_vecnormalize.pkl").is_file()


@pytest.mark.parametrize("model_dir", MODELS, ids=[d.name for d in MODELS])
def test_shipped_model_matches_the_current_code(model_dir):
    assert check(model_dir) == []


@pytest.mark.parametrize("model_dir", MODELS, ids=[d.name for d in MODELS])
def test_shipped_model_runs_an_episode(model_dir):
    from agents.evaluate import make_agent
    from agents.train import env_kwargs_of, run_config
    from envs.vector import make_vector_env

    env_id = run_config(model_dir)["env_id"]
    venv = make_vector_env(1, env_id=env_id, **env_kwargs_of(model_dir))
    try:
        policy = make_agent("ppo", venv, model=str(model_dir))
        obs, _ = venv.reset(seed=[20001])
        start = np.ones(1, dtype=bool)
        total = 0.0
        for _ in range(5):
            action, _ = policy.predict(obs, None, start)
            assert venv.single_action_space.contains(action[0].astype(np.float32))
            obs, reward, term, trunc, _ = venv.step(action)
            start = term | trunc
            total += float(reward[0])
        assert np.isfinite(obs).all() and np.isfinite(total) and total < 0
    finally:
        venv.close()


def test_check_catches_a_changed_hyperparameter_and_fingerprint(tmp_path):
    src = MODELS[0]
    d = tmp_path / src.name
    shutil.copytree(src, d)
    cfg = yaml.safe_load((d / "config.yaml").read_text())
    cfg["hyperparams"]["gamma"] = 0.5
    (d / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert any("gamma" in p for p in check(d, fingerprint=False))

    shutil.rmtree(d)
    shutil.copytree(src, d)
    meta = json.loads((d / "model.json").read_text())
    meta["fingerprint"]["first_action"] = [a + 1e-3 for a in
                                           meta["fingerprint"]["first_action"]]
    (d / "model.json").write_text(json.dumps(meta))
    assert any("first action" in p for p in check(d))
