"""``model="reduced"``: the planar env over the reduced-order segment is the DEM env's task.

Same spaces, targets and random draws per seed as the DEM env (one DEM ``JamSegment-v1``
env for the module, built from its shipped start state); the reduced episodes run to
truncation with finite rewards, pickling, deep copies and ``get_state``/``set_state``
continue bit for bit, the native vector env equals single envs, bad arguments are refused
clearly, and ``jamgym evaluate --physics reduced`` runs. The reduced model's parameters are
calibrated on the DEM default (docs/reduced.md); nothing here compares its episodes with the DEM's.
"""

from __future__ import annotations

import copy
import json
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from rollouts import assert_same, rollout

import jamgym  # noqa: F401  (registers the ids)
from envs import fidelity, jam_segment
from envs.jam_segment import MODELS, JamSegmentEnv
from envs.vector import JamSegmentVectorEnv
from jamgym import ReducedSegment, Segment, SegmentConfig
from jamgym.calibrate import calibrated_config
from jamgym.reduced import estimate_segment_mass

#: short reduced episodes: a payload and a lateral load hung at step 2 (of 8) by OPTIONS
KW = dict(control_period=0.02, episode_length=8, target_actuations=(0.7,), model="reduced")
OPTIONS = {"target_index": 0, "payload_mass": 0.03, "payload_fraction": 0.25,
           "lateral_load": 0.1, "lateral_angle": math.pi}
WEIGHTED = ("reward_shape", "reward_payload", "reward_actuation", "reward_vacuum",
            "reward_unstable")
#: what reset draws (and reports in info)
DRAWN = ("target_index", "payload_mass", "payload_step", "lateral_load", "lateral_angle")


@pytest.fixture(scope="module")
def dem_v1():
    """The DEM ``JamSegment-v1`` (default arguments: its start and targets ship)."""
    e = gym.make("JamSegment-v1").unwrapped
    yield e
    e.close()


@pytest.fixture(scope="module")
def red_v1():
    e = gym.make("JamSegment-v1", model="reduced").unwrapped
    yield e
    e.close()


def _draw_schedule(env, seed: int) -> tuple[dict, dict, np.ndarray]:
    obs, info = env.reset(seed=seed)
    return ({k: info[k] for k in DRAWN}, env.np_random.bit_generator.state,
            obs[env.observation_structure["target"]])


# ------------------------------------------------------------------ the same task
def test_spaces_and_structure_are_the_dem_envs(dem_v1, red_v1):
    assert red_v1.model == "reduced" and dem_v1.model == "dem"
    assert isinstance(red_v1.segment, ReducedSegment) and isinstance(dem_v1.segment, Segment)
    assert red_v1.observation_space == dem_v1.observation_space
    assert red_v1.action_space == dem_v1.action_space
    assert red_v1.observation_structure == dem_v1.observation_structure
    assert red_v1.episode_length == dem_v1.episode_length
    assert red_v1.metadata["render_fps"] == dem_v1.metadata["render_fps"]
    assert red_v1._c_max == dem_v1._c_max
    for kw in ({}, {"observe_payload": True}):  # spaces_for takes (and ignores) model
        assert JamSegmentEnv.spaces_for(model="reduced", **kw) == JamSegmentEnv.spaces_for(**kw)


def test_same_targets_and_random_draws_per_seed(dem_v1, red_v1):
    for j in range(len(dem_v1.target_actuations)):  # the DEM's shipped targets
        assert np.array_equal(red_v1._target_shape(j), dem_v1._target_shape(j))
    for seed in range(12):
        d, r = _draw_schedule(dem_v1, seed), _draw_schedule(red_v1, seed)
        assert d[0] == r[0] and d[1] == r[1]
        assert np.array_equal(d[2], r[2])
    # unseeded resets continue the same generator
    dem_v1.reset(seed=3)
    red_v1.reset(seed=3)
    for _ in range(3):
        di, ri = dem_v1.reset()[1], red_v1.reset()[1]
        assert {k: di[k] for k in DRAWN} == {k: ri[k] for k in DRAWN}


def test_the_reduced_env_builds_no_dem_segment_and_settles_its_own_start():
    e = JamSegmentEnv(**KW)
    assert not hasattr(e.segment, "world")  # no DEM segment built
    rc = e.reduced_config
    cfg = SegmentConfig()
    assert (rc.length, rc.n_nodes, rc.axis, rc.dt) == (cfg.length, cfg.n_core, cfg.axis, 1e-3)
    # the registered config runs the DEM-calibrated parameters (their mass is the built
    # DEM segment's moving mass, which the config-only estimate matches within 1 %): the
    # static calibration with the env-path fit over it
    assert e.reduced_calibrated
    assert rc == calibrated_config(2, segment_config=cfg).with_(**fidelity.env_params())
    assert fidelity.env_params() and rc != calibrated_config(2, segment_config=cfg)
    assert rc.mass == pytest.approx(estimate_segment_mass(cfg), rel=1e-2)
    assert e._n_sub == 20 and e._period == pytest.approx(0.02, rel=1e-12)
    start = e._start_state
    assert not start["v"].any() and start["vacuum"] == 0.0 and start["payload"] == 0.0
    # settled: the hanging segment below its base, at rest under gravity
    x = start["x"]
    assert x[-1, 1] < -0.9 * cfg.length and abs(x[-1, 0]) < 1e-3 * cfg.length
    assert jam_segment._START_CACHE[e._start_key] is start
    # a conditioning cycle (v1) is a different start, made by the same protocol
    e1 = JamSegmentEnv(**{**KW, "conditioning_cycles": 1})
    assert e1._start_key != e._start_key and not e1._start_state["v"].any()
    # its own time step
    e2 = JamSegmentEnv(**KW, reduced_params={"dt": 2e-3})
    assert e2.segment.dt == 2e-3 and e2._n_sub == 10


def test_mass_estimate_is_within_one_percent_of_the_dem_segment(dem_v1):
    """The reduced env's mass formula against the built DEM segments' moving mass (the
    packed default, and the proposal's annulus)."""
    seg = dem_v1.segment
    free = ~np.asarray(seg.world.fixed, dtype=bool)
    m = float(seg._true_mass[free].sum())
    assert estimate_segment_mass(dem_v1.config) == pytest.approx(m, rel=0.01)
    prop = SegmentConfig.proposal()
    sp = Segment(prop, seed=0, relax=False)
    free = ~np.asarray(sp.world.fixed, dtype=bool)
    assert estimate_segment_mass(prop) == pytest.approx(float(sp._true_mass[free].sum()),
                                                        rel=0.01)
    assert estimate_segment_mass(SegmentConfig(sleeve=False, membrane=False)) == \
        pytest.approx(1070.0 * math.pi * 0.005**2 * 0.15 * 19.5 / 20, rel=1e-12)
    with pytest.raises(ValueError, match="planar"):
        estimate_segment_mass(SegmentConfig(dim=3, sleeve=False))


# ------------------------------------------------------------------ episodes
def test_check_env_passes():
    check_env(gym.make("JamSegment-v1", model="reduced", render_mode="rgb_array",
                       episode_length=5).unwrapped)


def test_v1_episode_runs_to_truncation_with_finite_rewards(red_v1):
    rng = np.random.default_rng(0)
    obs, info = red_v1.reset(seed=20000)
    assert obs in red_v1.observation_space
    total = 0.0
    for k in range(red_v1.episode_length):
        obs, reward, terminated, truncated, info = red_v1.step(rng.random(2).astype(np.float32))
        assert obs in red_v1.observation_space and np.isfinite(obs).all()
        assert math.isfinite(reward) and not terminated and not info["unstable"]
        assert truncated == (k == red_v1.episode_length - 1)
        assert reward == pytest.approx(sum(info[n] for n in WEIGHTED), abs=1e-12)
        total += reward
    assert info["payload_hung"] and info["lateral_load"] > 0
    assert np.array_equal(red_v1.segment._tip_force, red_v1._side_force)  # the lateral load
    assert red_v1.segment._payload == info["payload_mass"]
    assert math.isfinite(total) and total < 0
    with pytest.raises(RuntimeError, match="reset"):
        red_v1.step(np.zeros(2, np.float32))


def test_vacuum_lag_tendon_and_tip_force_act_on_the_reduced_segment():
    e = JamSegmentEnv(**KW)
    e.reset(seed=0)
    _, _, _, _, info = e.step(np.array([1.0, 0.0], np.float32))
    assert info["vacuum"] == pytest.approx(1 - math.exp(-e._period / 0.15), rel=1e-9)
    assert 0.0 < e.segment.vacuum < info["vacuum"]  # the mean of the lag's last chunk
    e.reset(seed=0)
    for _ in range(5):
        _, _, _, _, info = e.step(np.array([0.0, 1.0], np.float32))
    assert info["tip_deflection"] > 2e-3 and e.segment.tendon_tensions[0] == 1.5
    t = JamSegmentEnv(**KW, actuation="tip_force")
    t.reset(seed=0)
    for _ in range(5):
        _, _, _, _, info = t.step(np.array([0.0, 1.0], np.float32))
    assert info["tip_deflection"] > 2e-3
    assert np.allclose(t.segment._tip_force, 0.2 * t.segment.normal)


def test_unstable_step_terminates_with_a_finite_observation():
    e = JamSegmentEnv(**KW)
    obs0, _ = e.reset(seed=0)
    e.max_actuation = 1e5  # a 100 kN tendon
    obs, reward, terminated, truncated, info = e.step(np.array([0.0, 1.0], np.float32))
    assert terminated and not truncated and info["unstable"]
    assert "reduced segment diverged" in info["error"]
    assert np.array_equal(obs, obs0) and np.isfinite(obs).all()
    assert reward == pytest.approx(-e._c_max * e.episode_length)
    with pytest.raises(RuntimeError, match="reset"):
        e.step(np.zeros(2, np.float32))
    e.max_actuation = 1.5
    assert np.array_equal(e.reset(seed=0)[0], obs0)


def test_render_draws_the_centreline_and_the_sleeve():
    e = JamSegmentEnv(**KW, render_mode="rgb_array")
    e.reset(seed=0)
    e.step(np.array([0.5, 0.8], np.float32))
    frame = e.render()
    assert frame.dtype == np.uint8 and frame.shape == (400, 400, 3) and frame.std() > 10
    grey = (np.abs(frame.astype(int) - frame[..., :1]).max(axis=2) < 4) & \
        (frame[..., 0] < 240) & (frame[..., 0] > 100)
    assert grey.mean() > 0.01  # the sleeve band
    e.close()


# ------------------------------------------------------------------ state
@pytest.mark.parametrize("kwargs", [
    dict(),
    dict(actuation="tip_force"),
    dict(observe_payload=True, lateral_load_range=(0.05, 0.15), actuation_weight=0.2),
], ids=["tendon", "tip_force", "payload_lateral"])
def test_pickle_deepcopy_and_segment_state_continue_bit_for_bit(kwargs):
    env = JamSegmentEnv(**KW, **kwargs)
    rng = np.random.default_rng(5)
    env.reset(seed=3, options=OPTIONS)
    for _ in range(3):  # past the hang (step 2): payload and lateral load on
        env.step(rng.random(2).astype(np.float32))
    assert env._hung and env._side_force.any()
    clones = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    state = env.segment.get_state()
    actions = rng.random((5, 2)).astype(np.float32)
    ref = [env.step(a) for a in actions] + [env.reset()]
    for c in clones:
        assert_same(ref, [c.step(a) for a in actions] + [c.reset()])
    # the segment's own state: restored into a fresh segment, it continues the same way
    seg = env.segment
    seg.set_state(state)
    seg.set_vacuum(0.4)
    other = ReducedSegment(seg.config)
    other.set_state(seg.get_state())
    seg.step(50)
    other.step(50)
    assert np.array_equal(seg.core_positions(), other.core_positions())
    assert np.array_equal(seg.plastic_curvature(), other.plastic_curvature())


def test_two_envs_same_seed_same_rollout_and_a_fresh_pickle():
    actions = np.random.default_rng(1).random((8, 2)).astype(np.float32)
    a, b = JamSegmentEnv(**KW), JamSegmentEnv(**KW)
    assert_same(rollout(a, 11, actions), rollout(b, 11, actions))
    fresh = pickle.loads(pickle.dumps(JamSegmentEnv(**KW)))
    assert_same(rollout(fresh, 11, actions), rollout(a, 11, actions))


# ------------------------------------------------------------------ the vector env
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_equals_single_envs_bit_for_bit(mode):
    """Three sub-envs through two episodes (autoresets), one of them diverging."""
    n = 3
    vec = gym.make_vec("JamSegment-v1", num_envs=n, autoreset_mode=mode, **KW)
    assert isinstance(vec, JamSegmentVectorEnv) and vec.model == "reduced"
    singles = [gym.make("JamSegment-v1", **KW).unwrapped for _ in range(n)]
    sync = gym.vector.SyncVectorEnv([(lambda e=e: e) for e in singles], autoreset_mode=mode)
    rng = np.random.default_rng(2)
    actions = rng.random((2 * KW["episode_length"] + 2, n, 2)).astype(np.float32)
    o1, i1 = vec.reset(seed=7)
    o2, i2 = sync.reset(seed=7)
    assert np.array_equal(o1, o2)
    for k, a in enumerate(actions):
        if k == 3:  # sub-env 1 diverges on its next step (in both)
            vec.envs[1].max_actuation = singles[1].max_actuation = 1e5
        if k == 5:
            vec.envs[1].max_actuation = singles[1].max_actuation = 1.5
        r1, r2 = vec.step(a), sync.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            assert np.array_equal(x, y), k
        for key in ("unstable", "payload_hung", "shape_error", "vacuum", "tip_deflection"):
            if key in r2[4]:
                assert np.array_equal(r1[4][key], r2[4][key]), (k, key)
        if k == 3:
            assert r1[2].tolist() == [False, True, False]
    vec.close()
    sync.close()


def test_vector_env_pickle_continues_bit_for_bit():
    vec = JamSegmentVectorEnv(2, **KW)
    vec.reset(seed=[4, 5], options=OPTIONS)
    rng = np.random.default_rng(9)
    for _ in range(3):
        vec.step(rng.random((2, 2)).astype(np.float32))
    clone = pickle.loads(pickle.dumps(vec))
    for a in rng.random((KW["episode_length"] + 2, 2, 2)).astype(np.float32):
        r, c = vec.step(a), clone.step(a)
        for x, y in zip(r[:4], c[:4], strict=True):
            assert np.array_equal(x, y)


# ------------------------------------------------------------------ arguments
@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(model="fem"), ValueError, r"model='fem' is not one of 'dem', 'reduced'"),
    (dict(model=None), ValueError, r"model=None is not one of 'dem', 'reduced'"),
    (dict(reduced_params={"dt": 2e-3}), ValueError,
     r"reduced_params=\{'dt': 0.002\} is only for model='reduced' \(model='dem'\)"),
    (dict(model="reduced", reduced_params=[("dt", 1e-3)]), TypeError,
     "reduced_params must be a mapping"),
    (dict(model="reduced", reduced_params={"dtt": 1e-3}), ValueError,
     r"reduced_params keys \['dtt'\] are not ReducedConfig fields \(valid: .*dt"),
    (dict(model="reduced", reduced_params={"n_nodes": 11}), ValueError,
     r"reduced_params may not set \['n_nodes'\]"),
    (dict(model="reduced", reduced_params={"dt": -1.0}), ValueError,
     r"reduced_params: ReducedConfig.dt=-1.0 is outside the valid range"),
    (dict(model="reduced", control_period=1e-4), ValueError,
     r"control_period=0.0001 is outside the valid range \[0.001, inf\)"),
])
def test_bad_model_arguments_are_refused_clearly(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        JamSegmentEnv(**kwargs)


def test_models_and_the_trainers_physics_agree():
    from agents.train import PHYSICS, REDUCED_ENV_IDS, with_physics

    assert PHYSICS == MODELS
    assert REDUCED_ENV_IDS == ("JamSegment-v0", "JamSegment-v1", "JamSegment3D-v0")
    assert with_physics({}, "reduced", "JamSegment-v1") == {"model": "reduced"}
    assert with_physics({"model": "reduced"}, None, "JamSegment-v0") == {"model": "reduced"}
    assert with_physics({}, "reduced", "JamSegment3D-v0") == {"model": "reduced"}
    with pytest.raises(ValueError, match="reduced-order model is only for"):
        with_physics({}, "reduced", "CartPole-v1")
    with pytest.raises(ValueError, match="contradicts env_kwargs model='reduced'"):
        with_physics({"model": "reduced"}, "dem", "JamSegment-v0")
    with pytest.raises(ValueError, match=r"physics='fem' is not one of 'dem', 'reduced'"):
        with_physics({}, "fem", "JamSegment-v0")


# ------------------------------------------------------------------ command line
def test_evaluate_command_runs_a_baseline_on_the_reduced_physics(tmp_path, capsys):
    from agents.cli import main

    out = tmp_path / "eval"
    argv = ["evaluate", "--env", "JamSegment-v1", "--physics", "reduced", "--agent",
            "bang-bang", "--episodes", "1", "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "JamSegment-v1: 1 episodes per agent" in printed
    assert "physics: reduced-order segment (calibrated on the DEM default" in printed
    res = json.loads((out / "results.json").read_text())["bang-bang"]
    assert res["physics"] == "reduced" and res["env_kwargs"]["model"] == "reduced"
    assert res["episodes"] == 1 and math.isfinite(res["mean_return"])
    assert main(["evaluate", "--env", "JamSegment3D-v0", "--physics", "reduced", "--agent",
                 "pid", "--episodes", "1", "--no-progress", "--out", str(tmp_path / "e3")]) == 0
    res = json.loads((tmp_path / "e3" / "results.json").read_text())["pid"]
    assert res["physics"] == "reduced" and math.isfinite(res["mean_return"])
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["evaluate", "--physics", "fem", "--agent", "pid"])
    assert "invalid choice: 'fem'" in capsys.readouterr().err


def test_train_records_the_physics_and_resume_and_evaluate_keep_it(tmp_path, capsys):
    """A tiny PPO run on the reduced v1: ``physics`` in config.yaml and in its env_kwargs;
    a resume keeps it (and refuses another); ``jamgym evaluate --model RUN`` defaults to
    the run's physics, ``--physics dem`` evaluates the same policy on the DEM."""
    import yaml

    from agents.cli import main
    from agents.train import TrainConfigError, _plan_resume, train

    hp = {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "policy_kwargs": {"net_arch": [8]},
          "residual": None}
    run = train(timesteps=64, n_envs=2, seed=1, out_dir=tmp_path / "run",
                env_kwargs={"episode_length": 10}, hyperparams=hp, eval_freq=64,
                eval_episodes=2, checkpoint_freq=64, env_id="JamSegment-v1",
                physics="reduced")
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["physics"] == "reduced" and cfg["env_kwargs"]["model"] == "reduced"
    assert _plan_resume(run, 128, {}).env_kwargs["model"] == "reduced"
    with pytest.raises(TrainConfigError, match="physics cannot be given with resume"):
        train(resume=run, timesteps=128, physics="dem")
    with pytest.raises(TrainConfigError, match="contradicts env_kwargs model='dem'"):
        train(timesteps=64, out_dir=tmp_path / "x", env_kwargs={"model": "dem"},
              physics="reduced")
    base = ["evaluate", "--model", str(run), "--agent", "ppo", "--episodes", "1",
            "--no-progress", "--env-kwargs", '{"episode_length": 3}']
    assert main([*base, "--out", str(tmp_path / "e1")]) == 0
    res = json.loads((tmp_path / "e1" / "results.json").read_text())["ppo"]
    assert res["physics"] == "reduced" and res["env_id"] == "JamSegment-v1"
    assert main([*base, "--physics", "dem", "--out", str(tmp_path / "e2")]) == 0
    res = json.loads((tmp_path / "e2" / "results.json").read_text())["ppo"]
    assert res["physics"] == "dem" and math.isfinite(res["mean_return"])
    assert res["trained_physics"] == "reduced"
    assert "physics: DEM (the --model policy was trained on: reduced-order segment" in \
        capsys.readouterr().out


def test_a_dem_env_pickled_before_the_model_argument_still_loads(dem_v1):
    """A version-2 pickle without the attributes this change added reads as a DEM env."""
    state = dem_v1.__getstate__()
    for key in ("model", "reduced_config", "_start_key"):
        del state[key]
    old = JamSegmentEnv.__new__(JamSegmentEnv)
    old.__setstate__(state)
    assert old.model == "dem" and old.reduced_config is None
    assert old._start_key == dem_v1._segment_key


def test_the_3d_env_refuses_an_unknown_model_clearly():
    from envs.jam_segment3d import JamSegment3DEnv

    with pytest.raises(ValueError, match=r"model='fem' is not one of 'dem', 'reduced'"):
        JamSegment3DEnv(model="fem")
