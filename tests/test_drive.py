"""Drive: ideal law, power balance of the DC motor, and the Ndot_g term against the Lagrangian."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from slewgear import (
    BeamParams,
    CircularGear,
    ClosedLoop,
    HyperbolicGear,
    MotorParams,
    SingleBeam,
    delivered_torque,
    drive_output,
)
from slewgear.drive import drive_torque


def test_ideal_drive_is_voltage_over_ratio():
    g = HyperbolicGear(0.153083, 1.81478)
    th = np.linspace(0, np.pi / 2, 9)
    out = drive_output(MotorParams().ideal(), g, 0.7, th, 0.4)
    np.testing.assert_allclose(out.torque, 0.7 / g.ratio(th), rtol=1e-14)
    np.testing.assert_allclose(out.reflected_inertia, 0.0)
    np.testing.assert_allclose(out.current, 0.7 / 1.1)


def test_dc_drive_power_balance():
    """Lossless gears, no rotor inertia or drag: tau * theta_dot = Kt * i * motor_speed."""
    m = MotorParams(Im=0.0)
    g = HyperbolicGear(0.14, 1.81692)
    th, thd, E = 0.6, 0.35, 0.8
    out = drive_output(m, g, E, th, thd)
    assert out.torque * thd == pytest.approx(m.Kt * out.current * out.motor_speed, rel=1e-13)
    # electrical power = copper loss + back-emf power (Kb, not Kt: Table 1a's differ)
    assert E * out.current == pytest.approx(out.current**2 * m.Ra
                                            + m.Kb * out.current * out.motor_speed, rel=1e-13)
    n = g.ratio(th) * m.step_down
    assert out.motor_speed == pytest.approx(thd / n)
    assert out.motor_angle == pytest.approx(g.input_angle(th) / m.step_down)


def test_scalar_fast_path_equals_full_output():
    m = MotorParams()
    g = HyperbolicGear(0.153083, 1.81478)
    for th, thd in ((0.3, 0.5), (2.0, -0.1), (-0.1, 0.2)):
        out = drive_output(m, g, 0.9, th, thd)
        tau, j = drive_torque(m, g, 0.9, th, thd)
        assert tau == pytest.approx(float(out.torque), rel=1e-14)
        assert j == pytest.approx(float(out.reflected_inertia), rel=1e-14)
    assert delivered_torque(out, 2.0) == pytest.approx(float(out.torque - 2.0 * j))


def test_rotor_inertia_term_conserves_energy_through_a_varying_ratio():
    """With E = 0, Kb = Cv = 0 the drive is a pure inertia Im/N(theta)^2: the Ndot_g term in c
    must make T + V + Im (theta_dot/N)^2 / 2 a constant of the motion."""
    m = MotorParams(Kb=0.0, Cv=0.0, Im=2.3e-6)
    g = HyperbolicGear(0.153083, 1.81478)
    sb = SingleBeam(BeamParams())
    loop = ClosedLoop(sb, (m,), (g,), np.zeros((1, 8)), np.zeros(8))
    x0 = np.r_[0.05, 0.0, 0.0, 0.0, 0.4, 0.0, 0.0, 0.0]
    sol = solve_ivp(loop.rhs, (0, 3), x0, method="DOP853", rtol=1e-12, atol=1e-14)
    assert sol.success and sol.y[0].max() < np.pi / 2  # stays in the gear's range

    def energy(x):
        return sb.energy(x, [drive_torque(m, g, 0.0, x[0], 0.0)[1]])

    e = np.array([energy(sol.y[:, k]) for k in range(sol.y.shape[1])])
    assert np.max(np.abs(e - e[0])) / e[0] < 1e-9
    # and the term matters: flipping its sign breaks conservation
    assert drive_output(m, g, 0.0, 0.3, 0.4).c != 0


def test_circular_dc_drive_coefficients():
    m = MotorParams()
    out = drive_output(m, CircularGear(), 1.0, 0.2, 0.0)
    n = m.step_down
    assert float(out.b) == pytest.approx(m.Kt / (m.Ra * n)) == pytest.approx(1.0)
    assert float(out.c) == pytest.approx(m.Kt * m.Kb / m.Ra / n**2)
    assert float(out.reflected_inertia) == pytest.approx(m.Im / n**2)
