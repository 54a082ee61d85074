"""The set-point generator (slewgear.setpoint, Setpoint.fmu) against closed forms, and the
controller's set-point inputs."""

import math

import numpy as np
import pytest

from slewgear.components import ControllerComponent, SetpointComponent
from slewgear.params import ParameterError
from slewgear.setpoint import SetpointProfile, shaper_impulses

T = 2.0
TARGET = math.pi / 2
TIMES = np.linspace(-0.5, 3.0, 71)


def cycloid(t):
    u = np.clip(t / T, 0, 1)
    return TARGET * (u - np.sin(2 * np.pi * u) / (2 * np.pi)), \
        np.where((t > 0) & (t < T), TARGET / T * (1 - np.cos(2 * np.pi * u)), 0.0)


def scurve(t):
    u = np.clip(t / T, 0, 1)
    return TARGET * (10 * u**3 - 15 * u**4 + 6 * u**5), \
        np.where((t > 0) & (t < T), TARGET / T * 30 * u**2 * (1 - u) ** 2, 0.0)


@pytest.mark.parametrize(("profile", "closed"), [(1, cycloid), (2, scurve)])
def test_ramps_match_their_closed_forms(profile, closed):
    theta, rate = SetpointProfile(profile=profile, target=TARGET, duration=T).evaluate(TIMES)
    want_theta, want_rate = closed(TIMES)
    # the same formulas in a different arrangement: agreement to rounding
    np.testing.assert_allclose(theta, want_theta, rtol=0, atol=1e-14)
    np.testing.assert_allclose(rate, want_rate, rtol=0, atol=1e-13)


@pytest.mark.parametrize("profile", [0, 1, 2])
@pytest.mark.parametrize("shaper", [0, 1, 2])
def test_one_instant_is_the_array_evaluation(profile, shaper):
    """A right-hand side asks for one instant (plain floats): the same values as the array
    path at every time, at the ramp's ends and at the shaper's impulse times included."""
    p = SetpointProfile(profile=profile, target=TARGET, t0=0.25, duration=T, shaper=shaper,
                        omega=4.0, zeta=0.05)
    ends = np.concatenate([0.25 + p.impulses[1], 0.25 + p.impulses[1] + T])
    t = np.concatenate([TIMES, ends, np.nextafter(ends, -9.0), np.nextafter(ends, 9.0)])
    theta, rate = p.evaluate(t)
    one = np.array([p.evaluate(float(v)) for v in t])
    assert isinstance(p.evaluate(1.0)[0], float)
    np.testing.assert_allclose(one[:, 0], theta, rtol=0, atol=1e-15)
    np.testing.assert_allclose(one[:, 1], rate, rtol=0, atol=1e-14)


def test_rate_is_the_derivative_of_the_angle():
    p = SetpointProfile(profile=2, target=TARGET, duration=T, shaper=2, omega=5.0, zeta=0.1)
    t = np.linspace(0.01, 4.0, 400)
    h = 1e-6
    fd = (p.evaluate(t + h)[0] - p.evaluate(t - h)[0]) / (2 * h)
    # central differences of a C2 function: O(h**2) truncation, rounding ~1e-10 / h
    np.testing.assert_allclose(p.evaluate(t)[1], fd, rtol=0, atol=1e-7)


def test_step_jumps_at_the_start_with_rate_zero():
    theta, rate = SetpointProfile(profile=0, target=TARGET, t0=0.5).evaluate(TIMES)
    np.testing.assert_array_equal(theta, np.where(TIMES >= 0.5, TARGET, 0.0))
    np.testing.assert_array_equal(rate, 0.0)


@pytest.mark.parametrize("kind", [1, 2])
@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.3])
def test_shapers_cancel_the_residual_vibration_of_their_mode(kind, zeta):
    omega = 7.0
    a, t = shaper_impulses(kind, omega, zeta)
    assert a.sum() == pytest.approx(1.0, abs=1e-15)
    wd = omega * math.sqrt(1 - zeta**2)
    # residual vibration of a damped mode after the impulse train (Singer and Seering):
    # |sum A_i exp(zeta omega t_i) exp(j wd t_i)| = 0
    residual = np.sum(a * np.exp(zeta * omega * t) * np.exp(1j * wd * t))
    assert abs(residual) < 1e-14
    if kind == 2:  # ZVD: zero derivative with respect to the frequency too
        d = np.sum(a * t * np.exp(zeta * omega * t) * np.exp(1j * wd * t))
        assert abs(d) < 1e-14


def test_zv_shaped_step_is_two_half_steps_half_a_period_apart():
    p = SetpointProfile(profile=0, target=1.0, shaper=1, omega=math.pi, zeta=0.0)
    theta, _ = p.evaluate(np.array([0.0, 0.5, 0.999, 1.0, 2.0]))
    np.testing.assert_array_equal(theta, [0.5, 0.5, 0.5, 1.0, 1.0])
    assert p.end_time == 1.0


@pytest.mark.parametrize(("kwargs", "name"), [({"profile": 3}, "profile"),
                                              ({"profile": 1, "duration": 0.0}, "T"),
                                              ({"shaper": 1, "omega": 0.0}, "omega"),
                                              ({"shaper": 2, "zeta": 1.5}, "zeta"),
                                              ({"shaper": 1, "zeta": -0.1}, "zeta")])
def test_impossible_profiles_are_refused_naming_the_parameter(kwargs, name):
    with pytest.raises(ParameterError, match=name):
        SetpointProfile(**kwargs)


def test_component_outputs_follow_the_time():
    c = SetpointComponent()
    c.set("profile", 1)
    c.initialize(0.0)
    p = SetpointProfile(profile=1, target=TARGET, duration=2.0)
    for k in range(5):
        c.step(0.5 * k, 0.5)
        theta, rate = p.evaluate(0.5 * (k + 1))
        assert (c.get("theta_ref"), c.get("theta_ref_dot")) == (theta, rate)


def test_controller_default_ignores_the_inputs_and_inputs_replace_the_parameter():
    x = {"theta": 0.3, "q[1]": 0.01, "theta_dot": 0.2}
    default, wired = ControllerComponent(), ControllerComponent()
    wired.set("reference_source", 1)
    for c in (default, wired):
        c.initialize()
        for k, v in x.items():
            c.set(k, v)
        c.set("theta_ref_in", 0.7)
        c.set("theta_ref_dot_in", 0.4)
    G = np.array([default.get(f"G[1,{k}]") for k in range(1, 9)])
    state = np.array([0.3, 0.01, 0, 0, 0.2, 0, 0, 0])
    assert default.get("E") == float(G @ (state - np.r_[np.pi / 2, 0, 0, 0, 0, 0, 0, 0]))
    assert wired.get("E") == pytest.approx(float(G @ (state - np.r_[0.7, 0, 0, 0, 0.4, 0, 0,
                                                                    0])), rel=1e-15)


def test_setpoint_fmu_outputs_the_closed_form():
    from fmpy import simulate_fmu

    from orchestrator.fmu.build import ensure_built

    res = simulate_fmu(str(ensure_built("Setpoint")), stop_time=3.0, output_interval=0.05,
                       start_values={"profile": 2, "T": T}, output=["theta_ref",
                                                                    "theta_ref_dot"])
    theta, rate = scurve(res["time"])
    # the FMU evaluates the same closed form at the communication points
    np.testing.assert_allclose(res["theta_ref"], theta, atol=1e-12)
    np.testing.assert_allclose(res["theta_ref_dot"], rate, atol=1e-12)


@pytest.mark.parametrize("kind", [1, 2])
def test_zeta_one_the_declared_upper_bound_is_accepted_as_the_limit_of_the_shaper(kind):
    """Setpoint.fmu declares zeta in [0, 1]; 1.0 was refused ("[0, 1)"). At zeta = 1 the
    shaper is its limit zeta -> 1: the later impulses' amplitudes go to 0 (K = exp(-zeta pi /
    sqrt(1 - zeta**2)) -> 0), so the profile passes unchanged."""
    from orchestrator.fmu.build import ensure_built
    from orchestrator.fmu.description import read_description

    declared = read_description(ensure_built("Setpoint")).variables["zeta"]
    assert (declared.min, declared.max) == (0.0, 1.0)
    a, t = shaper_impulses(kind, 7.0, 1.0)
    np.testing.assert_array_equal(a, [1.0])
    np.testing.assert_array_equal(t, [0.0])
    near_a, near_t = shaper_impulses(kind, 7.0, 1.0 - 1e-4)  # K ~ exp(-222): far below 1e-15
    assert near_a[0] == pytest.approx(1.0, abs=1e-15) and near_a[1:].max() < 1e-15
    shaped = SetpointProfile(profile=1, target=TARGET, duration=T, shaper=kind, omega=7.0,
                             zeta=1.0)
    plain = SetpointProfile(profile=1, target=TARGET, duration=T)
    np.testing.assert_array_equal(shaped.evaluate(TIMES)[0], plain.evaluate(TIMES)[0])
    c = SetpointComponent()
    c.set("shaper", kind)
    c.set("zeta", 1.0)
    c.initialize()  # the component accepts what the model description declares
