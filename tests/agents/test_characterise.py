"""``jamgym characterise``: the bench through the sweep machinery (cache, tables, plots),
checked on the bare core against ``3 E I / L^3``."""

from __future__ import annotations

import csv

import pytest

from agents.cli import main
from jamgym import SegmentConfig

BARE = ["--config", '{"sleeve": false, "gravity": [0, 0]}', "--vacuum", "0",
        "--amplitudes", "5", "--rate", "2", "--backend", "serial", "--quiet"]


@pytest.mark.parametrize("test, factor", [("cantilever", 3.0), ("three-point", 48.0)])
def test_characterise_bare_core_matches_beam_theory_and_resumes(tmp_path, capsys, test,
                                                                factor):
    out = tmp_path / "ch"
    argv = ["characterise", "--test", test, *BARE, "--out", str(out)]
    assert main(argv) == 0
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 1 and rows[0]["status"] == "ok"
    cfg = SegmentConfig(sleeve=False)
    # cantilever 3 E I / L^3; three-point on the full span 48 E I / L^3
    beam = factor * cfg.EI / cfg.length**3
    assert float(rows[0]["initial_stiffness"]) == pytest.approx(beam, rel=0.01)
    assert float(rows[0]["secant_stiffness_5mm"]) == pytest.approx(beam, rel=0.01)
    for png in ("loops.png", "stiffness.png"):
        assert (out / png).stat().st_size > 10_000
    capsys.readouterr()
    assert main(argv) == 0
    assert "0 computed, 1 from the cache" in capsys.readouterr().out


@pytest.mark.parametrize("argv, text", [
    (["--amplitudes", "100"], "--amplitudes"),
    (["--rate", "100"], "--rate"),
    (["--test", "four-point"], "--test"),
    # a quarter of the 150 mm span is the three-point test's largest deflection
    (["--test", "three-point", "--amplitudes", "40"], "--amplitudes"),
    (["--test", "three-point", "--span", "200"], "--span"),
    (["--config", "[1]"], "--config"),
])
def test_characterise_bad_input_exits_2(tmp_path, capsys, argv, text):
    assert main(["characterise", *argv, "--out", str(tmp_path / "x")]) == 2
    assert text in capsys.readouterr().err


VIB = ["--test", "vibration", "--config", '{"sleeve": false, "gravity": [0, 0]}',
       "--vacuum", "0", "--load", "0.002", "--record-time", "3", "--orientation",
       "hanging", "--backend", "serial", "--quiet"]


def test_characterise_vibration_of_the_bare_core_rings_at_the_cantilever_frequency(
        tmp_path, capsys):
    import json
    import math

    out = tmp_path / "vib"
    assert main(["characterise", *VIB, "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 1 and rows[0]["status"] == "ok"
    cfg = SegmentConfig(sleeve=False)
    f1 = 1.8751040687**2 / (2 * math.pi) * math.sqrt(
        cfg.EI / (cfg.core_density * cfg.area * cfg.length**4))
    assert float(rows[0]["frequency"]) == pytest.approx(f1, rel=0.01)
    assert abs(float(rows[0]["damping_ratio"])) < 1e-4  # the core's bending is undamped
    for png in ("ringdown.png", "damping.png"):
        assert (out / png).stat().st_size > 10_000
    entry = json.loads(next((out / "cache").glob("*.json")).read_text())
    detail = entry["outcome"]["detail"]
    assert len(detail["time"]) == len(detail["deflection"]) > 1000
    assert detail["modes"][0]["frequency"] == pytest.approx(float(rows[0]["frequency"]))
    capsys.readouterr()
    assert main(["characterise", *VIB, "--out", str(out)]) == 0
    assert "0 computed, 1 from the cache" in capsys.readouterr().out


@pytest.mark.parametrize("argv, text", [
    (["--load", "-1"], "--load"),
    (["--record-time", "1000"], "--record-time"),
])
def test_characterise_vibration_bad_input_exits_2(tmp_path, capsys, argv, text):
    assert main(["characterise", "--test", "vibration", *argv,
                 "--out", str(tmp_path / "x")]) == 2
    assert text in capsys.readouterr().err
