"""The ``jamgym`` command line: the demo paths write their PNG files and tables."""

from __future__ import annotations

import json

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
