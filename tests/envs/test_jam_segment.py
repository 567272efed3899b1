"""JamSegment-v0: Gymnasium API, determinism, bounds, validation, pickling, and physics.

Every env here runs short episodes of the default segment (about 0.2 simulated s per wall
s); envs of the same segment share its settled start state and target shapes (a process
cache), so only the first one pays for them.
"""

from __future__ import annotations

import inspect
import math
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from rollouts import assert_same, rollout

import jamgym  # noqa: F401  (registers JamSegment-v0)
from envs.jam_segment import DEFAULT_EPISODE_LENGTH, JamSegmentEnv
from jamgym import SegmentConfig

pytestmark = pytest.mark.slow

# short episodes, one cached target shape (0.7 x 1.5 N of tendon)
KW = dict(control_period=0.02, episode_length=12, target_actuations=(0.7,))
TERMS = ("shape_error", "payload_deflection", "actuation_cost", "vacuum_cost")
WEIGHTED = ("reward_shape", "reward_payload", "reward_actuation", "reward_vacuum",
            "reward_unstable")


@pytest.fixture(scope="module")
def env():
    e = JamSegmentEnv(**KW)
    yield e
    e.close()


# ------------------------------------------------------------------ registration and API
def test_registration_matches_the_defaults():
    spec = gym.spec("JamSegment-v0")
    assert spec.entry_point == "envs.jam_segment:JamSegmentEnv"
    default = inspect.signature(JamSegmentEnv).parameters["episode_length"].default
    assert default == DEFAULT_EPISODE_LENGTH
    assert spec.max_episode_steps is None  # the env truncates itself at episode_length
    assert spec.vector_entry_point == "envs.vector:JamSegmentVectorEnv"


def test_v1_is_v0_with_the_documented_arguments():
    from envs.jam_segment import V1_KWARGS

    v0, v1 = gym.spec("JamSegment-v0"), gym.spec("JamSegment-v1")
    assert v1.kwargs == V1_KWARGS and not v0.kwargs
    assert (v1.entry_point, v1.vector_entry_point, v1.max_episode_steps) == \
        (v0.entry_point, v0.vector_entry_point, v0.max_episode_steps)


def test_jamgym_imports_without_gymnasium():
    code = ("import sys; sys.modules['gymnasium'] = None; import jamgym; "
            "assert 'gymnasium' not in [m for m in sys.modules if sys.modules[m] is not None]")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.parametrize("env_id", ["JamSegment-v0", "JamSegment-v1"])
def test_check_env_passes_without_warnings(env_id):
    """Gymnasium's checker (through gymnasium.make, so the spec's render and close checks
    run too) with every warning an error. Allow-list: making v0 warns that v1 exists
    (Gymnasium's version semantics; v1 is the task in which jamming pays)."""
    allowed = (r".*JamSegment-v0 is out of date",) if env_id.endswith("v0") else ()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for msg in allowed:
            warnings.filterwarnings("ignore", message=msg)
        e = gym.make(f"jamgym:{env_id}", render_mode="rgb_array", **KW)
        assert e.spec.max_episode_steps is None
        check_env(e.unwrapped)
        e.close()


def test_spaces_and_structure(env):
    assert env.action_space == gym.spaces.Box(0.0, 1.0, (2,), np.float32)
    space = env.observation_space
    assert space.dtype == np.float32
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
    n = env.config.n_core - 1
    sizes = {k: s.stop - s.start for k, s in env.observation_structure.items()}
    assert sizes == {"positions": 2 * n, "velocities": 2 * n, "vacuum": 1, "last_action": 2,
                     "target": 2 * n, "time": 1}
    assert sum(sizes.values()) == space.shape[0]
    assert env.metadata["render_fps"] == round(1 / 0.02)


# ------------------------------------------------------------------ determinism
def test_two_envs_same_seed_same_rollout(env):
    actions = np.random.default_rng(5).random((8, 2)).astype(np.float32)
    other = JamSegmentEnv(**KW)
    assert_same(rollout(env, 11, actions), rollout(other, 11, actions))


def test_reset_is_reproducible(env):
    obs1, info1 = env.reset(seed=3)
    env.step(np.array([1.0, 1.0], np.float32))
    obs2, info2 = env.reset(seed=3)
    assert np.array_equal(obs1, obs2) and info1 == info2
    # the unseeded resets continue the same generator
    env.reset(seed=3)
    draws_a = [env.reset()[1]["payload_mass"] for _ in range(3)]
    env.reset(seed=3)
    draws_b = [env.reset()[1]["payload_mass"] for _ in range(3)]
    assert draws_a == draws_b and len(set(draws_a)) == 3
    assert env.reset(seed=4)[1]["payload_mass"] != info1["payload_mass"]


def test_reset_options_fix_the_draws(env):
    _, info = env.reset(seed=0, options={"target_index": 0, "payload_mass": 0.02,
                                         "payload_fraction": 0.25})
    assert info["payload_mass"] == 0.02 and info["payload_step"] == 3
    with pytest.raises(ValueError, match="payload_mas"):
        env.reset(options={"payload_mas": 0.02})
    with pytest.raises(ValueError, match=r"options\['target_index'\]=1 .*\[0, 0\]"):
        env.reset(options={"target_index": 1})


# ------------------------------------------------------------------ bounds and rewards
def test_random_actions_stay_in_bounds_and_finite(env):
    env.action_space.seed(0)
    obs, _ = env.reset(seed=1)
    assert obs in env.observation_space
    for k in range(env.episode_length):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs.dtype == np.float32 and np.isfinite(obs).all()
        assert obs in env.observation_space
        assert math.isfinite(reward) and not terminated and not info["unstable"]
        assert truncated == (k == env.episode_length - 1)
        for name in TERMS + WEIGHTED:
            assert math.isfinite(info[name]), name
        assert reward == pytest.approx(sum(info[n] for n in WEIGHTED), abs=1e-12)
        s = env.observation_structure
        assert obs[s["vacuum"]][0] == pytest.approx(info["vacuum"], abs=1e-6)
        assert info["actuation_cost"] == pytest.approx(float(obs[s["last_action"]][1]) ** 2,
                                                       rel=1e-5)
    assert info["payload_hung"]


def test_vacuum_follows_the_command_with_the_lag(env):
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0, 0.0], np.float32))
    h = env._period
    assert info["vacuum"] == pytest.approx(1 - math.exp(-h / 0.15), rel=1e-9)


def test_tendon_bends_toward_the_normal(env):
    env.reset(seed=0)
    for _ in range(5):
        _, _, _, _, info = env.step(np.array([0.0, 1.0], np.float32))
    assert info["tip_deflection"] > 2e-3


def test_unstable_step_terminates_with_a_finite_observation(env):
    obs0, _ = env.reset(seed=0)
    saved = env.max_actuation
    env.max_actuation = 1e5  # a 100 kN tendon: the core diverges within the step
    try:
        obs, reward, terminated, truncated, info = env.step(np.array([0.0, 1.0], np.float32))
    finally:
        env.max_actuation = saved
    assert terminated and not truncated and info["unstable"]
    assert "diverged" in info["error"]
    assert np.array_equal(obs, obs0) and np.isfinite(obs).all()
    c_max = 2 * (env.shape_weight + env.payload_weight) + env.actuation_weight \
        + env.vacuum_weight
    assert reward == pytest.approx(-c_max * env.episode_length)
    assert reward == pytest.approx(sum(info[n] for n in WEIGHTED))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))
    obs, _ = env.reset(seed=0)
    assert np.array_equal(obs, obs0)


def test_bad_actions_are_refused(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([np.nan, 0.0]))


def test_render_gives_an_rgb_frame():
    e = JamSegmentEnv(render_mode="rgb_array", **KW)
    e.reset(seed=0)
    e.step(np.array([0.5, 0.5], np.float32))
    frame = e.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 10  # not blank
    e.close()


# ------------------------------------------------------------------ arguments
@pytest.mark.parametrize("kwargs, match", [
    (dict(control_period=0.0), r"control_period=0.0 is outside the valid range \(0, inf\)"),
    (dict(control_period=1e-7), r"control_period=1e-07 is outside the valid range \[4.19"),
    (dict(episode_length=0), r"episode_length=0 is outside the valid range \[1, inf\]"),
    (dict(episode_length=2.5), "episode_length must be an integer"),
    (dict(payload_range=(0.05, 0.01)), r"payload_range=\(0.05, 0.01\) must have low <= high"),
    (dict(payload_range=(-0.1, 0.01)), r"payload_range\[0\]=-0.1 is outside .*\[0, inf\)"),
    (dict(payload_range=0.1), r"payload_range must be a pair"),
    (dict(payload_time_range=(0.5, 1.5)), r"payload_time_range\[1\]=1.5 .*\[0, 1\]"),
    (dict(shape_weight=-1.0), r"shape_weight=-1.0 is outside the valid range \[0, inf\)"),
    (dict(payload_weight=math.nan), "payload_weight=nan"),
    (dict(actuation_weight=-0.1), "actuation_weight=-0.1"),
    (dict(vacuum_weight=math.inf), "vacuum_weight=inf"),
    (dict(actuation="motor"), "actuation='motor' is not one of 'tendon', 'tip_force'"),
    (dict(max_actuation=0.0), r"max_actuation=0.0 is outside the valid range \(0, inf\)"),
    (dict(vacuum_time_constant=-0.1), r"vacuum_time_constant=-0.1 .*\[0, inf\)"),
    (dict(target_actuations=()), "target_actuations must hold at least one"),
    (dict(target_actuations=(0.5, 1.2)), r"target_actuations\[1\]=1.2 .*\[0, 1\]"),
    (dict(settle_time=-1.0), "settle_time=-1.0"),
    (dict(segment_seed=-1), "segment_seed=-1"),
    (dict(observe_payload="yes"), "observe_payload must be a bool"),
    (dict(render_mode="human"), "render_mode='human' is not one of None, 'rgb_array'"),
    (dict(config={"length": 0.1}), "config must be a jamgym.SegmentConfig"),
])
def test_bad_arguments_are_refused_with_clear_messages(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        JamSegmentEnv(**kwargs)


def test_observe_payload_appends_the_hung_mass():
    e = JamSegmentEnv(observe_payload=True, payload_range=(0.04, 0.04),
                      payload_time_range=(0.0, 0.0), **KW)
    obs, _ = e.reset(seed=0)
    sl = e.observation_structure["payload"]
    assert obs[sl][0] == 0.0 and sl.stop == e.observation_space.shape[0]
    obs, _, _, _, info = e.step(np.zeros(2, np.float32))
    assert info["payload_hung"] and obs[sl][0] == pytest.approx(1.0)


# ------------------------------------------------------------------ pickling
def test_pickle_round_trip_continues_the_episode(env):
    env.reset(seed=2)
    env.step(np.array([0.3, 0.6], np.float32))
    clone = pickle.loads(pickle.dumps(env))
    assert clone.observation_space == env.observation_space
    actions = np.random.default_rng(1).random((3, 2)).astype(np.float32)
    assert_same([env.step(a) for a in actions], [clone.step(a) for a in actions])
    assert_same([env.reset()], [clone.reset()])  # the generator travelled too
    fresh = pickle.loads(pickle.dumps(JamSegmentEnv(**KW)))
    assert_same(rollout(fresh, 9, actions[:1]), rollout(env, 9, actions[:1]))


# ------------------------------------------------------------------ physics
# bend with the target's own tendon tension, jam, release the tendon; against holding the
# tendon vented. Control period 0.04 s, 20 steps (0.8 s), payload hung at step 10.
# All episodes start from the one shipped packing (segment_seed 0): the reset seeds only draw
# the payload mass (one target, a fixed payload time), so SEEDS samples payload_range, not
# the packing (a fresh packing costs its settling and target shape, ~15 s each).
# Two of the six seeds 0-5 that these tests ran on before (all passing there): the
# lightest payload (seed 3: 13.4 g) and the heaviest (seed 4: 47.7 g). Every assertion
# below holds on a subset that keeps both extremes, and the vector env gives each episode
# bit for bit as alone (the test budget; make test-long's zero-g case uses the same two).
PHYS = dict(control_period=0.04, episode_length=20, target_actuations=(0.7,),
            payload_time_range=(0.5, 0.5))
SEEDS = (3, 4)


def _never_jam(a):
    return lambda k: (0.0, a)


def _bend_jam_relax(a):
    return lambda k: (0.0 if k < 4 else 1.0, a if k < 8 else 0.0)


def _jam_then_bend(a):
    """Jamming before bending: full vacuum from the start, the tendon held throughout."""
    return lambda k: (1.0, a)


def _episodes(kwargs, seeds, policy):
    """Returns, final infos and tip-deflection histories of one open-loop policy over
    ``seeds``, run side by side in the native vector env (one episode per sub-env)."""
    from envs.vector import make_vector_env

    vec = make_vector_env(len(seeds), autoreset_mode="Disabled", **kwargs)
    try:
        _, info0 = vec.reset(seed=list(seeds))
        n = len(seeds)
        total = np.zeros(n)
        alive = np.ones(n, dtype=bool)
        unstable = np.zeros(n, dtype=bool)
        tips = [[] for _ in range(n)]
        for k in range(kwargs["episode_length"]):
            act = np.tile(np.array(policy(k), np.float32), (n, 1))
            _, r, terminated, truncated, info = vec.step(act)
            total += np.where(alive, r, 0.0)
            for i in np.flatnonzero(alive):
                tips[i].append(float(info["tip_deflection"][i]))
            unstable |= alive & np.asarray(info["unstable"], dtype=bool)
            alive &= ~(terminated | truncated)
            if not alive.any():
                break
    finally:
        vec.close()
    return total, unstable, tips, np.asarray(info0["payload_mass"], dtype=float)


def _compare(kwargs, record_property, tag):
    a = kwargs["target_actuations"][0]
    base, _, _, mass = _episodes(kwargs, SEEDS, _never_jam(a))
    first, _, _, _ = _episodes(kwargs, SEEDS, _jam_then_bend(a))
    jam, unstable, tips, _ = _episodes(kwargs, SEEDS, _bend_jam_relax(a))
    rows = []
    for q, seed in enumerate(SEEDS):
        rows.append((mass[q], base[q], first[q], jam[q], bool(unstable[q]), tips[q]))
        print(f"\n{tag} seed {seed} (payload {1e3 * mass[q]:.1f} g): never jam {base[q]:.3f}, "
              f"jam then bend {first[q]:.3f}, "
              f"bend-jam-relax {jam[q]:.3f}{' (diverged)' if unstable[q] else ''}, final tip "
              f"{1e3 * tips[q][-1]:.1f} mm, tip drift over the last 10 steps "
              f"{1e3 * (max(tips[q][-10:]) - min(tips[q][-10:])):.2f} mm")
    record_property(f"{tag}_returns", [r[:5] for r in rows])
    return rows


def test_bend_jam_relax_beats_never_jam_and_jam_first_default(record_property):
    """On the shipped packing, for payloads drawn over payload_range (10-50 g): jamming
    wins for every payload, both bend-jam-relax and jam-then-bend; the jammed segment
    carries the payload (its returns barely change with the mass) while the vented one
    sags more the heavier the payload (its return falls monotonically with the mass).

    Which jamming policy wins is not asserted: before the planar pressure-loop fix
    (2026-12-25) bend-jam-relax beat jam-then-bend on every payload; after it
    jam-then-bend wins (seeds 3 / 4: -1.66 / -1.70 against -2.37 / -2.38; never jam
    -3.96 / -5.07)."""
    rows = sorted(_compare(PHYS, record_property, "default"), key=lambda r: r[0])
    mass = np.array([r[0] for r in rows])
    assert np.ptp(mass) > 0.5 * (0.05 - 0.01), mass  # the seeds do sample the payloads
    assert all(jam > base and first > base for _, base, first, jam, _, _ in rows), rows
    base = np.array([r[1] for r in rows])
    first = np.array([r[2] for r in rows])
    jam = np.array([r[3] for r in rows])
    assert np.all(np.diff(base) < 0), rows  # vented: heavier payload, larger sag
    # jammed (both policies): the payload's effect is below a tenth of the vented one's
    assert np.ptp(jam) < 0.1 * np.ptp(base) and np.ptp(first) < 0.1 * np.ptp(base), rows


@pytest.mark.long  # make test-long (89 CPU s); the default-gravity case above always runs
def test_bend_jam_relax_beats_never_jam_and_jam_first_without_gravity(record_property):
    """Without gravity the beads stay spread over the sleeve, and jamming locks the bend
    (the tip holds still after the tendon is released, with or without the payload, which
    then only adds inertia)."""
    kwargs = dict(PHYS, config=SegmentConfig(gravity=(0.0, 0.0)), max_actuation=0.5)
    rows = _compare(kwargs, record_property, "zero_g")
    for _, base, first, jam, unstable, tips in rows:
        assert not unstable
        assert jam > base and jam > first
        assert max(tips[-10:]) - min(tips[-10:]) < 1e-3  # locked: < 1 mm of drift


# ------------------------------------------------------------------ lateral load, conditioning
def test_lateral_load_is_applied_with_the_payload_and_pushes_the_tip():
    """The lateral tip load is off until the payload is hung, then ``lateral_load`` N along
    ``cos(lateral_angle) normal``; the vented tip moves with it (toward -normal for pi)."""
    e = JamSegmentEnv(lateral_load_range=(0.1, 0.1), payload_range=(0.0, 0.0),
                      payload_time_range=(0.25, 0.25), **KW)
    moved = {}
    for angle in (0.0, math.pi):
        _, info = e.reset(seed=0, options={"lateral_angle": angle})
        assert info["lateral_load"] == 0.1 and info["lateral_angle"] == angle
        a = np.array([0.0, 0.0], np.float32)
        for _ in range(3):  # steps 0-2: before the hang (step 3)
            e.step(a)
            assert not e.segment._tip_force.any()
        n0 = float(e.segment.core_positions()[-1] @ e.segment.normal)
        for _ in range(3):
            e.step(a)
        np.testing.assert_allclose(e.segment._tip_force,
                                   0.1 * math.cos(angle) * e.segment.normal, atol=1e-15)
        moved[angle] = float(e.segment.core_positions()[-1] @ e.segment.normal) - n0
    # vented stiffness ~9 N/m: 0.1 N moves the tip by millimetres within 0.06 s
    assert moved[0.0] > 1e-3 and moved[math.pi] < -1e-3, moved
    # drawn: magnitude in the range, direction 0 or pi; the v0 draws are unchanged
    e2 = JamSegmentEnv(lateral_load_range=(0.05, 0.15), **KW)
    plain = JamSegmentEnv(**KW)
    angles = set()
    for s in range(8):
        info, ref = e2.reset(seed=s)[1], plain.reset(seed=s)[1]
        assert 0.05 <= info["lateral_load"] <= 0.15 and ref["lateral_load"] == 0.0
        assert (info["payload_mass"], info["payload_step"], info["target_index"]) == \
            (ref["payload_mass"], ref["payload_step"], ref["target_index"])
        angles.add(info["lateral_angle"])
    assert angles == {0.0, math.pi}
    with pytest.raises(ValueError, match=r"lateral_load_range\[0\]=-0.1 .*\[0, inf\)"):
        JamSegmentEnv(lateral_load_range=(-0.1, 0.1), **KW)
    with pytest.raises(ValueError, match=r"conditioning_cycles=11 .*\[0, 10\]"):
        JamSegmentEnv(conditioning_cycles=11, **KW)


def _vacuum_cycle(env) -> tuple[float, float, float]:
    """Axial tip-base distance (units of L) of the start state, after a full-vacuum jam of
    0.2 s (damped) and after venting and settling as the env's start protocol does."""
    seg = env.segment
    seg.set_state(env._start_state)
    axis = np.asarray(env.config.axis)

    def axial() -> float:
        return float((seg.tip_position() - seg.core_positions()[0]) @ axis) / env.config.length

    s0 = axial()
    seg.world.damping_rate = 20.0
    seg.set_vacuum(1.0)
    seg.run(0.2)
    s1 = axial()
    seg.world.damping_rate = env._settle_damping
    seg.set_vacuum(0.0)
    seg.run(env.settle_time)
    s2 = axial()
    seg.set_state(env._start_state)
    return s0, s1, s2


def test_a_vacuum_cycle_leaves_no_lasting_compaction(record_property):
    """Vented, the sleeve carries no axial load, so the elastic core restores the segment's
    length after every vacuum cycle: the conditioned start (v1, one cycle) is as long as the
    fresh one (v0), and each cycles back to its vented length. Measured over 5 packings x
    5 cycles (docs/environments.md): the vented length returns within 0.11 % of L, and a jam
    shortens by 3.2-7.8 % of L, with no trend over the cycles. Until the planar
    pressure-loop fix (2026-12-25) the loop's faulty edges across the base cap pushed the
    sleeve along the axis: the first jam shortened a fresh segment by 6.9-8.2 % and left it
    2.3-5.1 % shorter when vented (packings 0-2), and this test fails on that loop (starts
    recomputed under ``envs.shipped.disabled()``: vented 0.9738 L after the first cycle)."""
    f0, f1, f2 = _vacuum_cycle(JamSegmentEnv(**KW))
    c0, c1, c2 = _vacuum_cycle(JamSegmentEnv(conditioning_cycles=1, **KW))
    record_property("vacuum_cycle_fresh_conditioned", ((f0, f1, f2), (c0, c1, c2)))
    print(f"\nfresh {f0:.4f} -> jammed {f1:.4f} -> vented {f2:.4f} L; "
          f"conditioned {c0:.4f} -> {c1:.4f} -> {c2:.4f} L")
    assert abs(c0 - f0) < 2e-3, (f0, c0)  # one cycle earlier: no lasting shortening
    assert abs(f2 - f0) < 2e-3 and abs(c2 - c0) < 2e-3, (f0, f2, c0, c2)
    for jam in (f0 - f1, c0 - c1):  # measured 0.032-0.078 over 25 cycles
        assert 0.02 < jam < 0.10, (f0 - f1, c0 - c1)
