"""Parameter dataclasses: pinned defaults, units in metadata, clear errors."""

import dataclasses

import pytest

from slewgear import BeamParams, MotorParams, ParameterError
from slewgear.params import TABLE4A_MOTOR1, describe


def test_pinned_defaults():
    b = BeamParams()
    assert (b.length, b.EI, b.rho, b.half_thickness, b.n_modes, b.hub_inertia) == (
        1.0, 0.71, 0.47916, 0.041e-2, 3, 0.0)
    m = MotorParams()
    assert (m.Kt, m.Kb, m.Ra, m.Im, m.Cv) == (9.3e-3, 9.2e-3, 1.1, 2.3e-6, 0.0)
    assert m.step_down == pytest.approx(9.3e-3 / 1.1)
    assert TABLE4A_MOTOR1.Ra == 4.0


def test_every_field_has_unit_and_doc():
    for p in (BeamParams(), MotorParams()):
        for row in describe(p):
            assert row["unit"] and row["doc"], row["name"]


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        BeamParams().EI = 1.0


@pytest.mark.parametrize("kwargs, name", [
    ({"EI": -1.0}, "EI"),
    ({"rho": 0.0}, "rho"),
    ({"length": float("nan")}, "length"),
    ({"n_modes": 0}, "n_modes"),
    ({"hub_inertia": -1e-3}, "hub_inertia"),
    ({"gauge_stations": (0.1, 1.5, 0.7)}, "gauge_stations"),
    ({"gauge_factors": (1.0,)}, "gauge_factors"),
], ids=lambda v: str(v))
def test_beam_errors_name_the_parameter(kwargs, name):
    with pytest.raises(ParameterError, match=rf"^{name}: expected .* but found ") as err:
        BeamParams(**kwargs)
    assert isinstance(err.value, ValueError) and err.value.name == name


@pytest.mark.parametrize("kwargs, name", [
    ({"Im": -2e-6}, "Im"), ({"Kt": 0.0}, "Kt"), ({"Ra": -1.0}, "Ra"), ({"Np": 0.0}, "Np"),
    ({"Kb": float("inf")}, "Kb"),
])
def test_motor_errors_name_the_parameter(kwargs, name):
    with pytest.raises(ParameterError, match=rf"^{name}: expected .* but found "):
        MotorParams(**kwargs)


def test_ideal_drive_keeps_gain_drops_losses():
    m = MotorParams().ideal()
    assert m.is_ideal and m.Kt == 9.3e-3 and m.Ra == 1.1
    assert not MotorParams().is_ideal
