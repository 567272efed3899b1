"""Inputs of the wrong type are refused, naming the field, the value and the valid range:
strings and bools are not real numbers, floats and bools are not particle indices."""

from __future__ import annotations

import numpy as np
import pytest

from jamgym import Box, ContactModel, SegmentConfig, World
from jamgym._checks import as_indices, check_int, check_real
from jamgym.optimize import Dimension


@pytest.mark.parametrize("value", ["1e4", b"1e4", True, np.bool_(False), np.array(["1"])])
def test_check_real_refuses_strings_and_bools(value):
    with pytest.raises(TypeError,
                       match=r"x must be a real number, got .* \(valid range \(0, inf\)\)"):
        check_real("x", value, 0.0, None, lo_open=True)


def test_check_real_and_check_int_still_take_numbers():
    assert check_real("x", np.float32(0.5), 0.0, 1.0) == 0.5
    assert check_real("x", np.array(2.0)) == 2.0 and check_real("x", 3) == 3.0
    assert check_int("n", np.int64(4), 0, 9) == 4
    with pytest.raises(TypeError, match=r"n must be an integer, got 4.0 \(valid range \[0, 9\]\)"):
        check_int("n", 4.0, 0, 9)


@pytest.mark.parametrize("field, value", [
    ("stiffness", "1e4"), ("stiffness", True), ("friction", "0.5"), ("restitution", "0.5"),
    ("damping_rate", False), ("tangential_stiffness", "1"), ("youngs_modulus", "1e7"),
    ("poisson_ratio", "0.3"), ("rolling_friction", True), ("tangential_damping_rate", "0"),
])
def test_contact_model_fields_must_be_real_numbers(field, value):
    with pytest.raises(TypeError, match=rf"ContactModel\.{field} must be a real number, got "
                       rf"{value!r} \(valid range [\[(]"):
        ContactModel(**{field: value})


def test_contact_model_limit_damping_must_be_a_bool():
    with pytest.raises(TypeError, match=r"ContactModel\.limit_damping must be True or False, "
                       "got 'no'"):
        ContactModel(limit_damping="no")
    assert ContactModel(limit_damping=np.bool_(True)).limit_damping


@pytest.mark.parametrize("field, value, match", [
    ("length", "0.15",
     r"SegmentConfig\.length must be a real number, got '0.15' \(valid range \(0, inf\)\)"),
    ("bead_radius", True, r"SegmentConfig\.bead_radius must be a real number"),
    ("p_max", "8e4", r"SegmentConfig\.p_max must be a real number, .*\[0, inf\)"),
    ("n_core", 21.0, r"SegmentConfig\.n_core must be an integer, got 21.0 \(valid range \[3, "),
    ("sleeve", "yes", r"SegmentConfig\.sleeve must be True or False, got 'yes'"),
    ("membrane_hoop", 1, r"SegmentConfig\.membrane_hoop must be True or False"),
    ("dim", 2.0, r"SegmentConfig\.dim=2\.0 must be the integer 2"),
])
def test_segment_config_fields_must_have_their_types(field, value, match):
    with pytest.raises((TypeError, ValueError), match=match):
        SegmentConfig(**{field: value})


def test_box_and_dimension_fields_must_be_real_numbers():
    with pytest.raises(TypeError, match=r"Box\.lo\[0\] must be a real number"):
        Box(("0", "0"), (1.0, 1.0))
    with pytest.raises(TypeError, match=r"Dimension\.low must be a real number"):
        Dimension("1", 2.0)
    with pytest.raises(TypeError, match=r"Dimension\.log must be True or False"):
        Dimension(1.0, 2.0, log="yes")


def _world() -> World:
    w = World(dim=2, dt=1e-6)
    w.add_particles(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), np.full(3, 0.1))
    return w


@pytest.mark.parametrize("idx", [1.9, np.float64(1.0), [0.0, 1.0], True, np.array([True, False,
                                                                                     True])])
def test_particle_indices_must_be_integers(idx):
    w = _world()
    x0 = w.positions.copy()
    with pytest.raises(TypeError, match="idx must be integer particle indices"):
        w.set_positions(idx, (5.0, 5.0))
    with pytest.raises(TypeError, match="integer particle indices"):
        w.set_velocities(idx, (1.0, 0.0))
    assert np.array_equal(w.positions, x0)
    w.set_positions(np.int64(1), (5.0, 5.0))
    w.set_positions([], np.zeros((0, 2)))
    assert np.array_equal(w.positions[1], (5.0, 5.0))


def test_bonded_indices_must_be_integers():
    w = _world()
    with pytest.raises(TypeError, match="pairs must be integer particle indices"):
        w.exclude_pairs([[0.0, 1.5]])
    with pytest.raises(TypeError, match="integer particle indices"):
        w.add_bonds([[0, 1.5]], stiffness=1.0)
    assert np.array_equal(as_indices("i", [2, 0]), [2, 0])
