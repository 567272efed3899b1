"""Shipped data of the physics core: the reduced model's calibration (``reduced_2d.json``,
:func:`jamgym.calibrate.calibrated_config`)."""
