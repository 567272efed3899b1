"""The 3D reduced model's calibration on the 3D DEM default (``jamgym/data/reduced_3d.json``,
``jamgym calibrate --dim 3``): it loads into a 3D :class:`ReducedConfig` of the DEM
default's geometry, re-runs to the model values it records, meets its fitted DEM points
within 10 % and its held-out point within 20 % (the two damping ratios it misses are
strict xfails with the measured numbers)."""

from __future__ import annotations

import numpy as np
import pytest

from jamgym import ReducedConfig, SegmentConfig
from jamgym.calibrate import (
    PROTOCOL_3D,
    ReducedProtocol,
    calibrated_config,
    errors_pct,
    load_calibration,
    predict,
    shipped_points,
)

DOC = load_calibration(3)
POINTS = shipped_points(3)


@pytest.fixture(scope="module")
def rerun() -> np.ndarray:
    return predict(calibrated_config(3), POINTS, ReducedProtocol(**DOC["protocol"]))


def test_shipped_3d_calibration_loads():
    cfg = calibrated_config(3, segment_config=SegmentConfig(dim=3))
    dem = SegmentConfig(dim=3)
    assert isinstance(cfg, ReducedConfig) and cfg.dim == 3 and DOC["dim"] == 3
    assert (cfg.length, cfg.n_nodes, cfg.axis, cfg.mass_scaling) == \
        (dem.length, dem.n_core, dem.axis, dem.mass_scaling)
    assert cfg.tendon_angles == dem.tendon_angles and cfg.core_EI == dem.EI
    assert ReducedProtocol(**DOC["protocol"]) == PROTOCOL_3D
    for k, v in DOC["fitted"].items():
        assert getattr(cfg, k) == v
    with pytest.raises(ValueError, match=r"calibrated for SegmentConfig\(dim=3\) only"):
        calibrated_config(3, segment_config=SegmentConfig(dim=3, friction=0.2))
    assert {p.role for p in POINTS} == {"fit", "heldout", "check"}


def test_shipped_3d_calibration_reruns_to_its_recorded_values(rerun):
    recorded = np.array([p["model"] for p in DOC["points"]])
    np.testing.assert_allclose(rerun, recorded, rtol=1e-4, atol=1e-12)


#: the fitted point the model misses (docs/reduced.md, "The 3D model")
KNOWN_MISSES = {
    "jam_cycle v=1 damping_ratio": "jammed ring-down after jamming the settled vented "
                                   "segment: DEM 0.61 (a soft, creeping 0.93 Hz response), "
                                   "model 0.29 (-53 %) with its damping at the bound",
    "jam_cycle v=0 damping_ratio": "vented ring-down: DEM 0.0162, model 0.0192 (+18.4 %): "
                                   "the damping stage's two fields cannot meet both points "
                                   "while the jammed one pulls at its bound",
}


def _cases(role: str) -> list:
    out = []
    for i, p in enumerate(POINTS):
        if p.role == role:
            marks = [pytest.mark.xfail(strict=True, reason=KNOWN_MISSES[p.name])] \
                if p.name in KNOWN_MISSES else []
            out.append(pytest.param(i, id=p.name, marks=marks))
    return out


@pytest.mark.parametrize("i", _cases("fit"))
def test_3d_calibration_points_within_10_percent(rerun, i):
    err = float(errors_pct(rerun[i:i + 1], POINTS[i:i + 1])[0])
    assert abs(err) <= 10.0, f"{POINTS[i].name}: DEM {POINTS[i].dem:.4g}, model " \
                             f"{rerun[i]:.4g} ({err:+.1f} %)"


@pytest.mark.parametrize("i", _cases("heldout"))
def test_3d_heldout_points_within_20_percent(rerun, i):
    err = float(errors_pct(rerun[i:i + 1], POINTS[i:i + 1])[0])
    assert abs(err) <= 20.0, f"{POINTS[i].name}: DEM {POINTS[i].dem:.4g}, model " \
                             f"{rerun[i]:.4g} ({err:+.1f} %)"
