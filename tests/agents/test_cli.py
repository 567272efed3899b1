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
    with pytest.raises(SystemExit, match="--param"):
        main(["sweep", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="'bead_size' is not"):
        main(["sweep", "--param", "bead_size=1", "--out", str(tmp_path)])


def test_optimize_command_space_errors():
    with pytest.raises(SystemExit, match="name=low:high"):
        main(["optimize", "--space", "friction=0.1"])
    with pytest.raises(SystemExit, match="finite low < high"):
        main(["optimize", "--space", "friction=0.5:0.1"])
