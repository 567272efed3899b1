"""The reduced model's calibration on the DEM (``jamgym.calibrate``, ``jamgym calibrate``).

- the staged least-squares fit recovers known sleeve parameters (within 2 %) from
  synthetic data made by :class:`ReducedSegment` itself;
- the shipped calibration (``jamgym/data/reduced_2d.json``) loads into a valid
  :class:`ReducedConfig`, re-runs to the model values it records, meets its fitted DEM
  points within 10 % and its held-out DEM points within 20 % (the points it does not
  meet are xfail, strict, with the measured numbers in the reason);
- ``jamgym calibrate`` refuses bad input (exit 2) before any work.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from agents.cli import main
from jamgym import ReducedConfig, SegmentConfig
from jamgym.calibrate import (
    STAGES,
    DataPoint,
    calibrated_config,
    errors_pct,
    fit_stage,
    load_calibration,
    predict,
    ring_down,
    shipped_points,
)

#: known parameters of the synthetic data (the bare default core's geometry and mass)
TRUTH = ReducedConfig.from_segment(
    SegmentConfig(sleeve=False), mass=0.111, sleeve_EI_vented=2e-3,
    yield_moment_vented=4e-4, sleeve_EI_jammed=1.6, stiffness_exponent=0.55,
    yield_moment_jammed=0.08, hardening_ratio=0.15, yield_exponent=0.7,
    shortening_jammed=0.004, shortening_exponent=1.5, damping_rate=2.0,
    bending_retardation=5e-4)
#: where the fit starts (every fitted field off by 40-100 %)
START = dict(sleeve_EI_vented=1e-3, yield_moment_vented=1e-3, sleeve_EI_jammed=1.0,
             stiffness_exponent=0.5, yield_moment_jammed=0.12, hardening_ratio=0.1,
             yield_exponent=1.0, shortening_jammed=0.01, shortening_exponent=1.0,
             damping_rate=1.0, bending_retardation=1e-3)
STAGE = {s.name: dataclasses.replace(s, prior_weight=0.0) for s in STAGES}


def synthetic(cfg: ReducedConfig, stage: str, specs) -> list[DataPoint]:
    """Points of ``stage`` whose DEM values are ``cfg``'s own answers."""
    pts = [DataPoint(f"{prot} {v} {args}", prot, v, args, q, 1.0, 0.0, (0,), "fit", stage)
           for prot, v, args, q in specs]
    return [dataclasses.replace(p, dem=float(m)) for p, m in zip(pts, predict(cfg, pts),
                                                                 strict=True)]


@pytest.mark.parametrize("stage, truth, specs", [
    ("stiffness", TRUTH, [("stiffness", v, {"load": 0.02}, "stiffness")
                          for v in (0.25, 0.5, 0.75, 1.0)]),
    ("yield", TRUTH, [("deflection", v, {"tip_force": f}, "deflection")
                      for v, f in ((1.0, 0.5), (1.0, 1.0), (1.0, 2.0), (1.0, 3.0),
                                   (0.5, 1.0), (0.5, 2.0))]),
    ("vented", TRUTH, [("deflection", 0.0, {"tip_force": f}, "deflection")
                       for f in (0.005, 0.01, 0.05, 0.1, 0.2)]),
    ("shortening", TRUTH, [("jam_cycle", v, {"release_force": 0.2, "record_time": 0.1},
                            "shortening") for v in (0.5, 1.0)]),
    # an elastic vented sleeve (M_y(0) = 1 N m): viscous damping only, both modes
    ("damping", TRUTH.with_(yield_moment_vented=1.0),
     [("jam_cycle", 1.0, {"release_force": 0.2, "record_time": 0.3}, "damping_ratio"),
      ("jam_cycle", 0.0, {"release_force": 0.02, "record_time": 1.0}, "damping_ratio")]),
])
def test_fit_recovers_known_parameters(stage, truth, specs):
    """Each stage, from a start 40-100 % off in every field it fits (the others at the
    truth), recovers the fields within 2 % from the model's own answers."""
    pts = synthetic(truth, stage, specs)
    fields = STAGE[stage].fields
    start = truth.with_(**{k: START[k] for k in fields})
    cfg, rep = fit_stage(start, STAGE[stage], pts)
    for k in fields:
        assert getattr(cfg, k) == pytest.approx(getattr(truth, k), rel=0.02), (k, rep)
    assert max(abs(e) for e in rep["errors_pct"]) < 0.1


def test_ring_down_reads_a_damped_sinusoid():
    t = np.arange(1, 2001) * 2.5e-4
    wn, zeta = 2 * np.pi * 22.0, 0.05
    wd = wn * np.sqrt(1 - zeta**2)
    x = 1e-4 + 2e-4 * np.exp(-zeta * wn * t) * np.cos(wd * t)
    f, z, misfit = ring_down(t, x)
    assert f == pytest.approx(22.0, rel=1e-6) and z == pytest.approx(zeta, rel=1e-5)
    assert misfit < 1e-8
    with pytest.raises(ValueError, match="1-D arrays"):
        ring_down(t[:5], x[:5])


# ---------------------------------------------------------------------- shipped calibration
DOC = load_calibration(2)
POINTS = shipped_points(2)


@pytest.fixture(scope="module")
def rerun() -> np.ndarray:
    """The shipped config's answers at every shipped point (one run per protocol run)."""
    return predict(calibrated_config(2), POINTS)


def test_shipped_calibration_loads():
    cfg = calibrated_config()
    assert isinstance(cfg, ReducedConfig)
    assert DOC["schema_version"] == 1 and DOC["dim"] == 2 and DOC["code_commit"]
    for k, v in DOC["fitted"].items():
        assert getattr(cfg, k) == v
    assert cfg.length == SegmentConfig().length and cfg.n_nodes == SegmentConfig().n_core
    assert calibrated_config(dt=5e-3).dt == 5e-3
    calibrated_config(segment_config=SegmentConfig())
    with pytest.raises(ValueError, match="bead_radius"):
        calibrated_config(segment_config=SegmentConfig(bead_radius=2.5e-3))
    # a field the calibration predates counts too, away from its default
    with pytest.raises(ValueError, match=r"membrane_prestrain=0.1 \(calibrated: its default\)"):
        calibrated_config(segment_config=SegmentConfig(membrane_prestrain=0.1))
    with pytest.raises(ValueError, match="calibrated for SegmentConfig\\(\\) only"):
        calibrated_config(2, segment_config=SegmentConfig(dim=3))
    roles = {p.role for p in POINTS}
    assert roles == {"fit", "heldout", "check"}


def test_shipped_calibration_reruns_to_its_recorded_values(rerun):
    """The model values the JSON records are this code's answers (to 1e-4: the ring-down
    fit may move in its last digits on another CPU)."""
    recorded = np.array([p["model"] for p in DOC["points"]])
    np.testing.assert_allclose(rerun, recorded, rtol=1e-4, atol=1e-12)


#: points the fitted model misses, with the numbers measured for the shipped calibration
#: (docs/reduced.md, "Calibration"): the jammed DEM slips between 0.5 and 1 N (0.45 mm at
#: 0.5 N, 3.0 mm at 0.75 N, 3.9 mm at 1 N, 7.5 mm at 2 N), which a bilinear hinge law with
#: kinematic hardening cannot follow; the quarter vacuum is bimodal over packings
KNOWN_MISSES: dict[str, str] = {
    "deflection v=1 F=0.5N": "jammed 0.5 N: DEM 0.447 mm, model 0.374 mm (-16.4 %): the "
                             "DEM softens before it slips, the model's hinge is elastic",
    "deflection v=1 F=1N": "jammed 1 N: DEM 3.94 mm, model 2.10 mm (-46.7 %): the DEM's "
                           "slip between 0.5 and 1 N",
    "deflection v=0.5 F=1N": "v = 0.5, 1 N: DEM 13.0 mm, model 15.0 mm (+14.8 %): "
                             "yield_exponent at its bound 0.02 (M_y(0.5) wants M_y(1))",
    "stiffness v=0.25": "v = 0.25: DEM 445 +- 384 N/m (bimodal over packings: 36-838), "
                        "model 631 N/m (+41.7 %)",
    "deflection v=1 F=0.75N": "jammed 0.75 N (held out): DEM 3.03 mm, model 0.89 mm "
                              "(-70.7 %): the DEM's slip begins below 0.75 N",
}


def _cases(role: str) -> list:
    out = []
    for i, p in enumerate(POINTS):
        if p.role != role:
            continue
        marks = [pytest.mark.xfail(strict=True, reason=KNOWN_MISSES[p.name])] \
            if p.name in KNOWN_MISSES else []
        out.append(pytest.param(i, id=p.name, marks=marks))
    return out


@pytest.mark.parametrize("i", _cases("fit"))
def test_calibration_points_within_10_percent(rerun, i):
    err = float(errors_pct(rerun[i:i + 1], POINTS[i:i + 1])[0])
    assert abs(err) <= 10.0, f"{POINTS[i].name}: DEM {POINTS[i].dem:.4g}, model " \
                             f"{rerun[i]:.4g} ({err:+.1f} %)"


@pytest.mark.parametrize("i", _cases("heldout"))
def test_heldout_points_within_20_percent(rerun, i):
    err = float(errors_pct(rerun[i:i + 1], POINTS[i:i + 1])[0])
    assert abs(err) <= 20.0, f"{POINTS[i].name}: DEM {POINTS[i].dem:.4g}, model " \
                             f"{rerun[i]:.4g} ({err:+.1f} %)"


# ---------------------------------------------------------------------- the command
@pytest.mark.parametrize("argv, text", [
    (["--seed", "-1"], "--seed"),
    (["--workers", "0"], "--workers"),
])
def test_calibrate_bad_input_exits_2(tmp_path, capsys, argv, text):
    assert main(["calibrate", *argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jamgym calibrate: error:") and text in err


def test_calibrate_refuses_an_earlier_result_and_a_file_as_out(tmp_path, capsys):
    out = tmp_path / "cal"
    out.mkdir()
    (out / "reduced_2d.json").write_text(json.dumps({}))
    assert main(["calibrate", "--dem", "shipped", "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    f = tmp_path / "file"
    f.write_text("")
    assert main(["calibrate", "--out", str(f)]) == 2
    assert "not a directory" in capsys.readouterr().err
