"""``jamgym evaluate --backend``: the episodes' batches as tasks of the sweep backends.

The same episodes must come back, record for record, as from an evaluation in this
process, whatever the backend, the batch size and the number of workers: a controller and
a trained PPO policy, on the reduced model and on the DEM. A failed batch raises, naming
its seeds; the command line refuses backend options that do not fit.
"""

from __future__ import annotations

import csv
import json
import re

import pytest

from agents.cli import main
from agents.evaluate import evaluate

pytestmark = pytest.mark.slow

RED = dict(env_kwargs={"model": "reduced", "episode_length": 30}, env_id="JamSegment-v1",
           progress=False)


def test_a_controller_on_local_workers_equals_the_in_process_run():
    here = evaluate("bang-bang", 5, 20000, num_envs=5, **RED)
    there = evaluate("bang-bang", 5, 20000, num_envs=2, backend="local", workers=2, **RED)
    assert there["per_episode"] == here["per_episode"]
    assert there["returns"] == here["returns"] and there["seeds"] == here["seeds"]
    assert there["mean_return"] == here["mean_return"]
    assert len({e["seed"] for e in there["per_episode"]}) == 5


def test_a_ppo_policy_on_the_serial_backend_equals_the_in_process_run():
    kw = dict(RED, model="models/ppo_v1_reduced", expected=True)
    here = evaluate("ppo", 3, 20010, num_envs=1, **kw)
    there = evaluate("ppo", 3, 20010, num_envs=2, backend="serial", **kw)
    assert there["per_episode"] == here["per_episode"]
    assert there["deterministic"] and there["expected"]


def test_the_dem_on_local_workers_equals_the_in_process_run():
    kw = dict(env_kwargs={"episode_length": 4}, env_id="JamSegment-v1", progress=False)
    here = evaluate("pid", 2, 20000, num_envs=2, **kw)
    there = evaluate("pid", 2, 20000, num_envs=1, backend="local", workers=2, **kw)
    assert there["per_episode"] == here["per_episode"]
    assert there["physics"] == "dem"


def test_a_failed_batch_raises_with_its_seeds():
    with pytest.raises(RuntimeError, match=r"the batch of seeds 7..8 failed on 'serial': "
                                           r"TypeError"):
        evaluate("pid", 2, 7, num_envs=2, backend="serial", params={"no_such_gain": 1.0},
                 **RED)
    with pytest.raises(TypeError, match="runs agents by name"):
        evaluate(object(), 1, 0, backend="serial", **RED)


def test_the_command_writes_the_same_results_and_refuses_misfits(tmp_path, capsys):
    base = ["evaluate", "--env", "JamSegment-v1", "--physics", "reduced", "--agent",
            "never-jam", "--episodes", "3", "--seed", "20000", "--no-progress",
            "--env-kwargs", '{"episode_length": 20}']
    assert main([*base, "--out", str(tmp_path / "here")]) == 0
    assert main([*base, "--backend", "serial", "--num-envs", "2",
                 "--out", str(tmp_path / "there")]) == 0
    rows = [list(csv.DictReader((tmp_path / d / "episodes.csv").open()))
            for d in ("here", "there")]
    assert rows[0] == rows[1] and len(rows[0]) == 3
    res = [json.loads((tmp_path / d / "results.json").read_text())["never-jam"]
           for d in ("here", "there")]
    assert res[0]["returns"] == res[1]["returns"]
    capsys.readouterr()
    for extra, msg in ((["--workers", "2"], "--workers and --address need --backend"),
                       (["--backend", "local", "--address", "auto"],
                        "--address is for --backend ray, not 'local'"),
                       (["--backend", "local", "--workers", "0"],
                        r"--workers=0 is outside the valid range")):
        assert main([*base, *extra, "--out", str(tmp_path / "x")]) == 2
        assert re.search(msg, capsys.readouterr().err)
