"""Shipped start states and targets, and the same episode on every machine.

The registered envs start from settled states shipped in ``envs/data`` (a chaotic
relaxation would otherwise turn a last-bit difference between CPUs into another task), and
the kernels are compiled for one instruction set on every x86-64 machine.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import jamgym
from envs import shipped
from jamgym import kernels

#: the cheap JamSegment-v0 of the other env tests (the start is the registered one's)
KW = dict(control_period=0.02, episode_length=12, target_actuations=(0.6,))
#: how far a state simulated on another CPU may lie from the shipped one, in L: the
#: settled tip of the default segment differed by 1.2e-3 L between an AVX-512 and an
#: AVX2 machine before the target was pinned (docs/reproducibility.md)
ELSEWHERE = 0.01


def test_index_names_every_file_and_the_command():
    index = json.loads((shipped.DATA_DIR / shipped.INDEX).read_text())["entries"]
    ids = {e["env_id"] for e in index.values()}
    assert ids == set(shipped.SHIPPED_IDS)
    for d, e in index.items():
        stem = "start" if e["kind"] == "start" else "target"
        ext = "npz" if stem == "start" else "npy"
        assert (shipped.DATA_DIR / f"{stem}-{d}.{ext}").exists()
        assert e["command"] == shipped.COMMAND and e["machine"]["arch"]
    # no stale state is left behind (the folder also holds envs.fidelity's DEM reference
    # and fit, which the index does not cover)
    files = {p.name for p in shipped.DATA_DIR.iterdir()
             if p.name.startswith(("start-", "target-"))}
    assert len(files) == len(index)


@pytest.mark.parametrize("env_id", ["JamSegment-v0", "JamSegment-v1"])
def test_registered_env_uses_its_shipped_states(env_id):
    """The registered envs find their states: a change of a default (config, settling,
    targets) that invalidates them fails here until ``python -m envs.shipped`` is run."""
    env = gym.make(env_id).unwrapped
    d = shipped.digest(env._segment_key)
    template = env.segment.get_state()
    start = shipped.load_start(env._segment_key, template)
    assert start is not None, f"no shipped start state {d} for {env_id}"
    assert np.array_equal(start["world"]["_x"], env._start_state["world"]["_x"])
    for j in range(len(env.target_actuations)):
        key = env._target_key(j)
        shape = shipped.load_target(key, env.config.n_core, 2)
        assert shape is not None, f"no shipped target {j} for {env_id}"
        assert np.array_equal(env._target_shape(j), shape)
    env.close()


def test_this_machine_reproduces_the_shipped_states(record_property):
    """``python -m envs.shipped --check`` in process, for ``JamSegment-v0``: bit for bit on
    the machine that made the data; elsewhere within the physical spread."""
    res = shipped.compare("JamSegment-v0")
    record_property("difference_m", res)
    index = json.loads((shipped.DATA_DIR / shipped.INDEX).read_text())["entries"]
    made = {json.dumps(e["machine"], sort_keys=True) for e in index.values()
            if e["env_id"] == "JamSegment-v0"}
    here = json.dumps(shipped.machine(), sort_keys=True)
    L = jamgym.SegmentConfig().length
    if made == {here}:
        assert res["exact"] == 1.0, res
    else:
        record_property("made_on", sorted(made))
        assert all(v < ELSEWHERE * L for k, v in res.items() if k != "exact"), res


def test_saved_state_round_trip_continues_bit_for_bit(tmp_path):
    seg = jamgym.Segment(jamgym.SegmentConfig(), seed=0)
    seg.set_vacuum(0.7)
    seg.run(0.004)
    state = seg.get_state()
    shipped._save_state(tmp_path / "s.npz", state)
    back = shipped._load_state(tmp_path / "s.npz", seg.get_state())
    assert back is not None
    seg.run(0.004)
    x1 = seg.core_positions()
    seg.set_state(back)
    seg.run(0.004)
    assert np.array_equal(seg.core_positions(), x1)
    # a state of another segment (other particle count) does not load
    other = jamgym.Segment(jamgym.SegmentConfig(n_core=12), seed=0)
    assert shipped._load_state(tmp_path / "s.npz", other.get_state()) is None
    assert shipped._load_state(tmp_path / "missing.npz", seg.get_state()) is None


def test_disabled_and_environment_switch(monkeypatch):
    assert shipped.enabled()
    with shipped.disabled():
        assert not shipped.enabled()
        assert shipped.load_target(("x",), 20, 2) is None
    monkeypatch.setenv("JAMGYM_SHIPPED_STATES", "0")
    assert not shipped.enabled()


def test_command_line_errors():
    with pytest.raises(SystemExit) as err:
        shipped.main(["--ids", "JamSegment-v9"])
    assert err.value.code == 2


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"),
                    reason="the pinned target is x86-64's")
def test_kernels_are_compiled_for_the_pinned_target():
    from numba.core import config

    if os.environ.get("NUMBA_CPU_NAME") or os.environ.get("JAMGYM_NUMBA_CPU"):
        pytest.skip("the target was chosen by the environment")
    from llvmlite import binding as ll

    host = ll.get_host_cpu_features()
    if not all(host.get(f, False) for f in kernels._V3_FEATURES):
        assert kernels.cpu_target_mode == "host"
        return
    assert kernels.cpu_target_mode == "pinned"
    assert config.CPU_NAME == kernels.PINNED_CPU and config.CPU_FEATURES == ""


def test_numba_used_before_jamgym_warns():
    code = textwrap.dedent("""
        import warnings
        from numba import njit
        njit(lambda x: x + 1)(1)
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            import jamgym.kernels as k
        print(k.cpu_target_mode, any("cannot pin" in str(x.message) for x in w))
    """)
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_NAME",
                                                             "JAMGYM_NUMBA_CPU")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=300, check=True).stdout.split()
    if platform.machine().lower() in ("x86_64", "amd64"):
        assert out == ["late", "True"]


EPISODE = textwrap.dedent("""
    import hashlib, json, sys
    import gymnasium as gym
    import numpy as np
    import jamgym
    env = gym.make("JamSegment-v0", **json.loads(sys.argv[1]))
    obs, _ = env.reset(seed=7)
    rng = np.random.default_rng(3)
    h = hashlib.sha256(obs.tobytes())
    total = 0.0
    for _ in range(8):
        obs, r, *_ = env.step(rng.uniform(0, 1, 2).astype(np.float32))
        h.update(obs.tobytes())
        total += r
    print(json.dumps({"obs": h.hexdigest(), "return": total.hex()}))
""")


def _episode(extra_env: dict[str, str]) -> dict:
    env = {**os.environ, **extra_env}
    out = subprocess.run([sys.executable, "-c", EPISODE, json.dumps(KW)],
                         capture_output=True, text=True, env=env, timeout=600, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_episode_does_not_depend_on_numpy_or_blas_kernels():
    """What differs between CPUs outside the pinned kernels, emulated on this one: numpy's
    SIMD dispatch (capped at the baseline) and OpenBLAS's kernels (another CPU family's);
    the episode (observations and return) is the same bit for bit."""
    ref = _episode({})
    from numpy._core._multiarray_umath import __cpu_dispatch__

    variants = [{"OPENBLAS_CORETYPE": "Sandybridge"}]
    if "X86_V3" in __cpu_dispatch__:
        variants.append({"NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR"})
    for extra in variants:
        assert _episode(extra) == ref, extra


def test_module_command_runs_the_imported_module(monkeypatch):
    """``python -m envs.shipped`` runs ``envs.shipped.main``, the copy whose ``disabled()``
    the envs consult. (Run as its own ``__main__`` copy it loaded the shipped states
    instead of recomputing them: ``--check`` passed whatever the code did, and a
    regeneration wrote the old states back.)"""
    import runpy

    calls = []
    monkeypatch.setattr(shipped, "main", lambda argv=None: calls.append(argv) or 0)
    with pytest.raises(SystemExit) as exit_:
        runpy.run_module("envs.shipped", run_name="__main__")
    assert exit_.value.code == 0 and calls == [None]
