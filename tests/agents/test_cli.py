"""The ``jamgym`` command line: the demo paths write their PNG files and tables."""

from __future__ import annotations

import json

import pytest

from agents.cli import main


def test_granular_demo_writes_png_and_summary(tmp_path, capsys):
    assert main(["granular-demo", "--out", str(tmp_path)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (tmp_path / "granular_demo.png").stat().st_size > 10_000
    assert summary["particles"] == 144
    # the bed has settled: little kinetic energy left, about 3 contacts per disc
    assert summary["kinetic_energy_J"] < 1e-5
    assert 2.0 < summary["mean_contacts"] < 4.0


def test_figures_command_writes_all_six_figures(tmp_path, capsys):
    assert main(["figures", "--out", str(tmp_path), "--duration", "0.02"]) == 0
    out = capsys.readouterr().out
    for case in ("proposal", "default"):
        for fig in ("fig1_configurations", "fig2_centrelines", "fig3_tip"):
            assert (tmp_path / f"{case}_{fig}.png").stat().st_size > 10_000
        assert out.count(case) >= 2  # one table row per vacuum level


def test_figures_command_3d_writes_the_three_figures(tmp_path, capsys):
    assert main(["figures", "--dim", "3", "--out", str(tmp_path), "--duration", "0.004"]) == 0
    out = capsys.readouterr().out
    for fig in ("fig1_configurations", "fig2_centrelines", "fig3_tip"):
        assert (tmp_path / f"default3d_{fig}.png").stat().st_size > 10_000
    assert out.count("default3d") >= 2


def test_sweep_command_writes_table_plots_and_resumes(tmp_path, capsys):
    args = ["sweep", "--param", "sleeve=false", "--param", "core_youngs_modulus=1e6,2e6",
            "--param", "vacuum=0", "--load", "2e-3", "--backend", "serial", "--quiet",
            "--out", str(tmp_path)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "2 tasks: 2 computed, 0 from the cache, 0 failed" in out
    from jamgym.sweep import read_table

    rows = read_table(tmp_path / "results.csv")
    assert [r["core_youngs_modulus"] for r in rows] == [1e6, 2e6]
    assert all(r["status"] == "ok" and r["converged"] for r in rows)
    # the hanging bare core: bending plus the pendulum term of its weight; doubling E adds
    # 3 E I / L^3 (the bending part) to the stiffness
    from jamgym import SegmentConfig

    cfg = SegmentConfig(sleeve=False)
    assert rows[1]["stiffness"] - rows[0]["stiffness"] == pytest.approx(
        3 * cfg.EI / cfg.length**3, rel=0.05)
    assert (tmp_path / "stiffness_vs_core_youngs_modulus.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "sweep.json").read_text())["measure"] == "stiffness"
    assert main(args) == 0
    assert "2 tasks: 0 computed, 2 from the cache, 0 failed" in capsys.readouterr().out


def test_sweep_command_reports_failures_and_exits_nonzero(tmp_path, capsys):
    args = ["sweep", "--param", "sleeve_thickness=1e-3", "--backend", "serial", "--quiet",
            "--no-plot", "--out", str(tmp_path)]
    assert main(args) == 1
    out = capsys.readouterr().out
    assert "FAILED ValueError: SegmentConfig.sleeve_thickness=0.001" in out
    assert main(["sweep", "--out", str(tmp_path)]) == 2
    assert "jamgym sweep: error: give --param" in capsys.readouterr().err
    assert main(["sweep", "--param", "bead_size=1", "--out", str(tmp_path)]) == 2
    assert "'bead_size' is not" in capsys.readouterr().err


def test_optimize_command_space_errors(tmp_path, capsys):
    out = ["--out", str(tmp_path)]
    assert main(["optimize", "--space", "friction=0.1", *out]) == 2
    assert "jamgym optimize: error: --space 'friction=0.1' must look like name=low:high" in \
        capsys.readouterr().err
    assert main(["optimize", "--space", "friction=0.5:0.1", *out]) == 2
    assert "finite low < high" in capsys.readouterr().err
    assert main(["optimize", "--space", "fricton=0.1:0.5", *out]) == 2
    assert "'fricton' is not a scalar SegmentConfig field" in capsys.readouterr().err


# ---------------------------------------------------------------------- input and outputs
#: a cheap env for the evaluate command (no sleeve, 10 steps)
TINY = {"config": {"sleeve": False, "membrane": False}, "control_period": 0.005,
        "episode_length": 10}


def _never(*args, **kwargs):
    raise AssertionError("the work started although the command line was refused")


def _error(capsys, command: str) -> str:
    err = capsys.readouterr().err
    assert err.startswith(f"jamgym {command}: error: "), err
    assert "Traceback" not in err
    return err


def _fake_stiffness(config, vacuum, seed, **kw):
    return {"stiffness": 1.0 + vacuum + seed, "converged": True}, {}


@pytest.fixture
def fake_sweep(monkeypatch):
    """``--measure stiffness`` as a cheap stand-in (run in this process: --backend serial)."""
    from jamgym import sweep

    monkeypatch.setitem(sweep._BUILTIN, "stiffness", _fake_stiffness)


def _blocked(tmp_path):
    """Output folders that cannot be written: one below a file, a file, one in /proc."""
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    return [(str(blocker / "out"), "cannot be written"),
            (str(blocker), "exists and is not a directory"),
            ("/proc/jamgym_out", "cannot be written")]


def test_evaluate_checks_out_before_any_episode(tmp_path, capsys, monkeypatch):
    import agents.evaluate as ev

    monkeypatch.setattr(ev, "evaluate_agents", _never)
    argv = ["evaluate", "--agent", "pid", "--episodes", "1", "--env-kwargs", json.dumps(TINY)]
    for out, message in _blocked(tmp_path):
        assert main([*argv, "--out", out]) == 2
        assert message in _error(capsys, "evaluate")
    folder = tmp_path / "eval"
    folder.mkdir()
    (folder / "results.csv").mkdir()  # a folder where the table goes
    assert main([*argv, "--out", str(folder)]) == 2
    assert "results.csv is a directory" in _error(capsys, "evaluate")


def test_evaluate_refuses_to_overwrite_earlier_results(tmp_path, capsys):
    out = tmp_path / "eval"
    argv = ["evaluate", "--agent", "pid", "--episodes", "1", "--env-kwargs", json.dumps(TINY),
            "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    capsys.readouterr()
    before = (out / "results.json").read_text()
    assert main([*argv, "--seed", "5"]) == 2
    err = _error(capsys, "evaluate")
    assert "already holds results.json, results.csv" in err and "--overwrite" in err
    assert (out / "results.json").read_text() == before
    assert main([*argv, "--seed", "5", "--overwrite"]) == 0
    assert json.loads((out / "results.json").read_text())["pid"]["seeds"] == [5]


@pytest.mark.parametrize("extra, message", [
    (["--episodes", "0"], "--episodes=0 is outside the valid range [1, inf]"),
    (["--num-envs", "0"], "--num-envs=0 is outside the valid range [1, inf]"),
    (["--seed", "-1"], "--seed=-1 is outside the valid range [0, inf]"),
    (["--params", "{bad"], "--params '{bad' is not valid JSON"),
    (["--params", "[1]"], "must be a JSON object"),
    (["--params", '{"bang-bang": {}}'], "--params names 'bang-bang', not an evaluated agent"),
    (["--params", '{"pid": {"kq": 1}}'], "--params for 'pid':"),
    (["--agent", "ppo"], "--agent ppo needs --model PATH"),
    (["--agent", "ppo", "--model", "no/such/run"], "--model 'no/such/run' does not exist"),
    (["--env-kwargs", '{"episode_len": 5}'], "--env-kwargs: env_kwargs key 'episode_len'"),
    (["--env-kwargs", '{"config": {"sleeve": false, "membrane": false, "n_core": 2}}'],
     "--env-kwargs: SegmentConfig.n_core=2 is outside the valid range"),
])
def test_evaluate_input_errors_are_usage_messages(tmp_path, capsys, monkeypatch, extra,
                                                   message):
    import agents.evaluate as ev

    monkeypatch.setattr(ev, "evaluate_agents", _never)
    argv = ["evaluate", "--agent", "pid", "--env-kwargs", json.dumps(TINY), "--out",
            str(tmp_path / "eval"), *extra]
    assert main(argv) == 2
    assert message in _error(capsys, "evaluate")


def test_sweep_checks_its_outputs_before_any_task(tmp_path, capsys, monkeypatch):
    import jamgym.sweep as sw

    monkeypatch.setattr(sw, "run_sweep", _never)
    argv = ["sweep", "--param", "vacuum=0,1", "--backend", "serial", "--quiet"]
    for out, message in _blocked(tmp_path):
        assert main([*argv, "--out", out]) == 2
        assert message in _error(capsys, "sweep")
    assert main([*argv, "--out", str(tmp_path / "s"), "--cache", "/proc/jamgym_cache"]) == 2
    assert "--cache '/proc/jamgym_cache' cannot be written" in _error(capsys, "sweep")
    (tmp_path / "t" / "results.csv").mkdir(parents=True)  # a folder where the table goes
    assert main([*argv, "--out", str(tmp_path / "t")]) == 2
    assert "results.csv is a directory" in _error(capsys, "sweep")


@pytest.mark.parametrize("extra, message", [
    (["--seeds", "0"], "--seeds=0 is outside the valid range [1, inf]"),
    (["--first-seed", "-2"], "--first-seed=-2 is outside the valid range [0, inf]"),
    (["--workers", "0"], "--workers=0 is outside the valid range [1, inf]"),
    (["--param", "vacuum=0:1:0"], "n=0 must be >= 1"),
    (["--param", "sleeve=maybe"], "sleeve='maybe' must be true or false"),
    (["--points", "no/such.csv"], "--points 'no/such.csv' is not a file"),
    (["--measure", "nope"], "--measure 'nope' must be one of stiffness, deflection"),
    (["--measure", "no_such_module_x:f"], "module 'no_such_module_x' cannot be imported"),
    (["--measure", "math:no_such_fn"], "'math' has no function 'no_such_fn'"),
    (["--payload", "-1"], "--payload=-1.0 is outside the valid range [0, inf)"),
])
def test_sweep_input_errors_are_usage_messages(tmp_path, capsys, monkeypatch, extra, message):
    import jamgym.sweep as sw

    monkeypatch.setattr(sw, "run_sweep", _never)
    assert main(["sweep", "--param", "vacuum=0", "--out", str(tmp_path), *extra]) == 2
    assert message in _error(capsys, "sweep")


def test_sweep_resumes_and_extends_but_refuses_to_drop_earlier_rows(tmp_path, capsys,
                                                                    fake_sweep):
    from jamgym.sweep import read_table

    out = ["--out", str(tmp_path), "--backend", "serial", "--quiet", "--no-plot"]
    assert main(["sweep", "--param", "vacuum=0,1", *out]) == 0
    assert main(["sweep", "--param", "vacuum=0,1", *out]) == 0  # the same sweep: resumes
    # more seeds: the table grows, every earlier row stays in it
    assert main(["sweep", "--param", "vacuum=0,1", "--seeds", "2", *out]) == 0
    assert "4 tasks: 2 computed, 2 from the cache" in capsys.readouterr().out
    table = tmp_path / "results.csv"
    before = table.read_text()
    # a different sweep would drop those rows: refused, the table untouched
    assert main(["sweep", "--param", "vacuum=0.5", *out]) == 2
    err = _error(capsys, "sweep")
    assert "already holds results.csv" in err and "--overwrite" in err
    assert table.read_text() == before
    assert main(["sweep", "--param", "vacuum=0.5", "--overwrite", *out]) == 0
    assert [r["vacuum"] for r in read_table(table)] == [0.5]


@pytest.mark.parametrize("extra, message", [
    (["--batch", "0"], "--batch=0 is outside the valid range [1, inf]"),
    (["--seeds", "0"], "--seeds=0 is outside the valid range [1, inf]"),
    (["--trials", "0"], "--trials=0 is outside the valid range [1, inf]"),
    (["--mass-budget", "0"], "--mass-budget=0.0 is outside the valid range (0, inf)"),
    (["--workers", "0"], "--workers=0 is outside the valid range [1, inf]"),
    (["--out", "/proc/jamgym_opt"], "--out '/proc/jamgym_opt' cannot be written"),
])
def test_optimize_input_errors_are_usage_messages(tmp_path, capsys, monkeypatch, extra,
                                                  message):
    import jamgym.optimize as opt

    monkeypatch.setattr(opt, "optimize", _never)
    assert main(["optimize", "--out", str(tmp_path), *extra]) == 2
    assert message in _error(capsys, "optimize")


def test_optimize_refuses_to_overwrite_earlier_results(tmp_path, capsys, monkeypatch):
    import jamgym.optimize as opt

    monkeypatch.setattr(opt, "optimize", _never)
    (tmp_path / "pareto.csv").write_text("trial\n")
    assert main(["optimize", "--out", str(tmp_path)]) == 2
    assert "already holds pareto.csv" in _error(capsys, "optimize")


def test_library_optimize_refuses_an_empty_batch_or_seed_list():
    from jamgym.optimize import optimize

    with pytest.raises(ValueError, match=r"batch=0 is outside the valid range \[1, inf\]"):
        optimize(2, batch=0, backend="serial", progress=False)
    with pytest.raises(ValueError, match="seeds=\\[\\] must hold at least one"):
        optimize(2, seeds=range(0), backend="serial", progress=False)


def test_figures_and_demo_check_input_and_outputs_first(tmp_path, capsys, monkeypatch):
    import jamgym.demo as demo
    import jamgym.figures as figures

    monkeypatch.setattr(figures, "proposal_figures", _never)
    monkeypatch.setattr(demo, "granular_demo", _never)
    assert main(["figures", "--duration", "0", "--out", str(tmp_path)]) == 2
    assert "--duration=0.0 is outside the valid range (0, inf)" in _error(capsys, "figures")
    assert main(["figures", "--seed", "-1", "--out", str(tmp_path)]) == 2
    assert "--seed=-1 is outside" in _error(capsys, "figures")
    for out, message in _blocked(tmp_path):
        assert main(["figures", "--out", out]) == 2
        assert message in _error(capsys, "figures")
        assert main(["granular-demo", "--out", out]) == 2
        assert message in _error(capsys, "granular-demo")
    (tmp_path / "default_fig3_tip.png").write_bytes(b"png")
    (tmp_path / "granular_demo.png").write_bytes(b"png")
    assert main(["figures", "--out", str(tmp_path)]) == 2
    assert "already holds default_fig3_tip.png" in _error(capsys, "figures")
    monkeypatch.setattr(figures, "proposal_figures", lambda **kw: [])  # 3D: other files
    assert main(["figures", "--dim", "3", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    assert main(["granular-demo", "--out", str(tmp_path)]) == 2
    assert "already holds granular_demo.png" in _error(capsys, "granular-demo")
