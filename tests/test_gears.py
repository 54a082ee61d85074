"""Gear laws: synthesis, closed form vs quadrature, geometric convexity, validation."""

import numpy as np
import pytest

from slewgear import (
    CircularGear,
    GearLaw,
    HyperbolicGear,
    ParameterError,
    TabulatedGear,
    convexity,
    pitch_curves,
)
from slewgear.gears import pitch_radii
from slewgear.paper import SINGLE_GEARS, TWO_BEAM_GEARS

SEED_GEARS = {
    "single general": SINGLE_GEARS["general"],
    "single optimal": SINGLE_GEARS["optimal"],
    "two general joint 1": TWO_BEAM_GEARS["general"][0],
    "two general joint 2": TWO_BEAM_GEARS["general"][1],
    "two optimal joint 1": TWO_BEAM_GEARS["optimal"][0],
    "two optimal joint 2": TWO_BEAM_GEARS["optimal"][1],
}
C = 0.10


def wavy_law(n=241, amp=0.6, k=6):
    """A law whose pitch curves have inflections: N = 1 + amp sin(k theta)."""
    th = np.linspace(0, np.pi / 2, n)
    return TabulatedGear(th, 1 + amp * np.sin(k * th), centre_distance=C)


@pytest.mark.parametrize("c", SEED_GEARS.values(), ids=SEED_GEARS.keys())
def test_radii_close_the_centre_distance(c):
    g = HyperbolicGear(*c, centre_distance=C)
    th = np.linspace(-0.2, np.pi / 2 + 0.2, 101)
    r1, r2 = g.pitch_radii(th)
    np.testing.assert_allclose(r1 + r2, C, rtol=1e-15, atol=1e-16)
    np.testing.assert_allclose(r1 / r2, g.ratio(th), rtol=1e-13)


@pytest.mark.parametrize("c", SEED_GEARS.values(), ids=SEED_GEARS.keys())
def test_input_angle_closed_form_equals_quadrature(c):
    g = HyperbolicGear(*c)
    th = np.linspace(0, np.pi / 2, 23)
    closed = g.input_angle(th)
    by_quadrature = GearLaw._input_angle(g, th)  # the generic path, on the same law
    np.testing.assert_allclose(closed, by_quadrature, rtol=0, atol=1e-10)


def test_tabulated_reproduces_hyperbolic():
    h = HyperbolicGear(0.153083, 1.81478)
    th = np.linspace(0, np.pi / 2, 400)
    t = TabulatedGear(th, h.ratio(th))
    x = np.linspace(0, np.pi / 2, 37)
    np.testing.assert_allclose(t.ratio(x), h.ratio(x), rtol=1e-6)
    np.testing.assert_allclose(t.input_angle(x), h.input_angle(x), rtol=1e-6, atol=1e-9)


def test_range_rule_outside_slew_range():
    g = HyperbolicGear(0.14, 1.81692)
    end = np.pi / 2
    assert g.ratio(end + 0.3) == pytest.approx(g.ratio(end))
    assert g.ratio(-0.1) == pytest.approx(g.ratio(0.0))
    assert g.ratio_derivative(end + 0.3) == 0.0 and g.ratio_derivative(-0.1) == 0.0
    assert g.ratio_and_slope(end + 0.3) == (pytest.approx(float(g.ratio(end))), 0.0)
    # theta1 continues with the end ratio
    assert g.input_angle(end + 0.3) == pytest.approx(g.input_angle(end) + 0.3 / g.ratio(end))
    n, dn = g.ratio_and_slope(0.7)
    assert n == pytest.approx(float(g.ratio(0.7))) and dn == pytest.approx(
        float(g.ratio_derivative(0.7)))


@pytest.mark.parametrize("knots", [[4.0, 2.0, 1.0], [3.0, 2.5, 1.2, 0.9],
                                   [0.5, 0.8, 1.5, 3.0, 3.1]])
def test_freeform_scalar_fast_path_is_the_vectorised_spline(knots):
    """The scalar (N_g, dN_g) of a right-hand side (Horner's rule on the PCHIP's pieces) is
    the vectorised law to rounding everywhere: inside, on every knot (the piece boundaries)
    and outside the range (held ratio, zero slope)."""
    from slewgear.gears import FreeformGear

    g = FreeformGear(knots)
    end = g.theta_max
    theta = np.concatenate([np.linspace(-0.2, end + 0.2, 1201), g.angles,
                            np.nextafter(g.angles, -1.0), np.nextafter(g.angles, 9.0)])
    fast = np.array([g.ratio_and_slope(t) for t in theta])
    np.testing.assert_allclose(fast[:, 0], g.ratio(theta), rtol=1e-14, atol=0)
    slope = g.ratio_derivative(theta)
    np.testing.assert_allclose(fast[:, 1], slope, rtol=1e-12, atol=1e-14 * np.max(np.abs(slope)))
    outside = (theta < 0) | (theta > end)
    assert np.all(fast[outside, 1] == 0.0)


def _geometric_curvature_sign(phi, r):
    """Signed curvature of the Cartesian curve (r cos phi, r sin phi), by finite differences."""
    x, y = r * np.cos(phi), r * np.sin(phi)
    dx, dy = np.gradient(x, phi), np.gradient(y, phi)
    ddx, ddy = np.gradient(dx, phi), np.gradient(dy, phi)
    return (dx * ddy - dy * ddx) / (dx**2 + dy**2) ** 1.5


def test_circular_gear_is_convex_with_unit_margin():
    rep = convexity(CircularGear(centre_distance=C))
    assert rep.convex
    assert rep.driver.margin == pytest.approx(1.0) and rep.driven.margin == pytest.approx(1.0)
    assert rep.driven.min_radius_of_curvature == pytest.approx(C / 2)


def test_law_with_inflection_is_not_convex_and_margin_is_analytic():
    law = wavy_law()
    rep = convexity(law, samples=20001)
    assert not rep.convex and not rep.driven.convex and rep.driven.concave_intervals
    # analytic driven curve r2 = C/(2 + a sin k th)
    a, k = 0.6, 6
    th = np.linspace(0, np.pi / 2, 20001)
    d = 2 + a * np.sin(k * th)
    d1 = a * k * np.cos(k * th)
    d2 = -a * k**2 * np.sin(k * th)
    r = C / d
    r1 = -C * d1 / d**2
    r2 = -C * (d2 * d - 2 * d1**2) / d**3
    margin = np.min((r**2 + 2 * r1**2 - r * r2) / (r**2 + r1**2))
    assert rep.driven.margin == pytest.approx(margin, rel=2e-3)
    assert margin < 0


@pytest.mark.parametrize("law", [
    HyperbolicGear(*SINGLE_GEARS["general"]), HyperbolicGear(*SINGLE_GEARS["optimal"]),
    HyperbolicGear(*TWO_BEAM_GEARS["general"][0]), wavy_law(),
], ids=["single-general", "single-optimal", "two-general-1", "wavy"])
def test_convexity_agrees_with_cartesian_geometry(law):
    """The analytic polar test and a finite-difference curvature of the drawn curve agree."""
    rep = convexity(law, samples=4001)
    pc = pitch_curves(law, samples=4001)
    for curve, angle, radius in ((rep.driver, "theta1", "r1"), (rep.driven, "theta2", "r2")):
        kappa = _geometric_curvature_sign(pc[angle], pc[radius])[2:-2]
        assert curve.convex == bool(np.all(kappa > 0))
        # radius of curvature minimum agrees too
        assert curve.min_radius_of_curvature == pytest.approx(np.min(1 / np.abs(kappa)), rel=1e-2)


def test_pitch_curves_points_are_consistent():
    g = HyperbolicGear(0.14, 1.81692, centre_distance=C)
    pc = pitch_curves(g)
    np.testing.assert_allclose(np.hypot(pc["x1"], pc["y1"]) + np.hypot(pc["x2"], pc["y2"]), C,
                               rtol=1e-14)
    np.testing.assert_allclose(pc["theta1"], g.input_angle(pc["theta2"]))


@pytest.mark.parametrize("c1, c2, name, what", [
    (-0.5, 1.8, "c1", "c1 \\+ theta2 != 0"),
    (0.0, 1.8, "c1", "c1 \\+ theta2 != 0"),
    (0.15, -1.8, "c1, c2", "positive gear ratio"),
    (0.15, 0.1, "c1, c2", "min_ratio = 0.1"),
    (float("nan"), 1.8, "c1", "finite"),
], ids=["singular-inside", "singular-at-0", "negative", "below-min", "nan"])
def test_impossible_laws_are_refused_by_name(c1, c2, name, what):
    with pytest.raises(ParameterError, match=what) as err:
        HyperbolicGear(c1, c2)
    assert err.value.name == name
    assert "expected" in str(err.value) and "but found" in str(err.value)


def test_configured_minimum_ratio():
    HyperbolicGear(0.15, 0.2, min_ratio=0.05)
    with pytest.raises(ParameterError, match="min_ratio = 0.2"):
        HyperbolicGear(0.15, 0.2, min_ratio=0.2)


def test_tabulated_law_validation():
    th = np.linspace(0, 1, 5)
    with pytest.raises(ParameterError, match="positive gear ratio"):
        TabulatedGear(th, [1, 0.5, -0.1, 0.5, 1])
    with pytest.raises(ParameterError, match="strictly increasing"):
        TabulatedGear([0, 0.5, 0.4, 1.0], [1, 1, 1, 1])


def test_pitch_radii_function():
    r1, r2 = pitch_radii(3.0, 0.1)
    assert (r1, r2) == (pytest.approx(0.075), pytest.approx(0.025))


def test_non_convex_seed_gear_still_constructs():
    """Non-convexity is reported, never a reason to refuse (the seed's own cases must run)."""
    g = HyperbolicGear(*SINGLE_GEARS["general"])
    assert not convexity(g).convex
    assert "NOT convex" in convexity(g).summary()


def test_generic_quadrature_matches_adaptive_quad():
    from scipy.integrate import quad

    law = wavy_law()
    knots = law.points[0]
    for x in (0.37, 1.1, np.pi / 2):
        ref = quad(lambda s: 1 / law.ratio(s), 0, x, points=knots[(knots > 0) & (knots < x)],
                   epsabs=1e-14, limit=1000)[0]
        assert law.input_angle(x) == pytest.approx(ref, abs=1e-12)


def test_callable_law_matches_the_hyperbolic_one():
    from slewgear import CallableGear

    c1, c2 = 0.153083, 1.81478
    h = HyperbolicGear(c1, c2)
    g = CallableGear(lambda t: c2 / (c1 + t))
    x = np.linspace(0, np.pi / 2, 29)
    np.testing.assert_allclose(g.ratio(x), h.ratio(x), rtol=1e-14)
    np.testing.assert_allclose(g.input_angle(x), h.input_angle(x), atol=1e-10)
    np.testing.assert_allclose(g.ratio_derivative(x), h.ratio_derivative(x), rtol=1e-5)
    rg, rh = convexity(g), convexity(h)
    assert rg.convex == rh.convex
    assert rg.driver.margin == pytest.approx(rh.driver.margin, rel=1e-3)
    assert rg.driven.margin == pytest.approx(rh.driven.margin, rel=1e-3)


def test_callable_law_is_validated():
    from slewgear import CallableGear

    with pytest.raises(ParameterError, match="positive gear ratio"):
        CallableGear(lambda t: 1.0 - t)
    assert not convexity(CallableGear(lambda t: 1 + 0.6 * np.sin(6 * t))).convex


# -- the free-form law (gear_law 2) -------------------------------------------------------------

def test_freeform_law_is_monotone_between_its_knots():
    from slewgear.gears import FreeformGear

    knots = [9.0, 3.0, 2.5, 1.2, 1.1]
    g = FreeformGear(knots)
    th = np.linspace(0, np.pi / 2, 2001)
    n = g.ratio(th)
    assert np.all(np.diff(n) <= 0)  # PCHIP of monotone data is monotone
    assert n.min() >= min(knots) - 1e-12 and n.max() <= max(knots) + 1e-12
    np.testing.assert_allclose(g.ratio(g.angles), knots, rtol=1e-14)
    # derivatives against central differences (C1 law; h = 1e-6 away from the knots)
    t = np.linspace(0.05, 1.5, 37)
    fd = (g.ratio(t + 1e-6) - g.ratio(t - 1e-6)) / 2e-6
    np.testing.assert_allclose(g.ratio_derivative(t), fd, rtol=1e-6)


def test_sampled_knots_are_the_law_at_the_free_form_knots():
    from slewgear.gears import FreeformGear, ParameterError, knot_angles, sampled_knots

    h = HyperbolicGear(0.25, 2.0)
    k = sampled_knots(h, 4)
    # the free-form law's knots are equally spaced on the slew: c2 / (c1 + j pi / 6)
    np.testing.assert_allclose(k, [2.0 / (0.25 + j * np.pi / 6) for j in range(4)],
                               rtol=1e-14)
    g = FreeformGear(k)
    np.testing.assert_allclose(g.angles, [j * np.pi / 6 for j in range(4)], rtol=1e-15)
    np.testing.assert_array_equal(g.angles, knot_angles(4, np.pi / 2))
    np.testing.assert_allclose(g.ratio(g.angles), h.ratio(g.angles), rtol=1e-14)
    # a shorter free-form range samples the law there; a longer one holds its last ratio
    np.testing.assert_allclose(sampled_knots(h, 3, np.pi / 4),
                               h.ratio(np.array([0.0, np.pi / 8, np.pi / 4])), rtol=1e-14)
    assert sampled_knots(h, 2, np.pi)[1] == pytest.approx(float(h.ratio(np.pi / 2)))
    for bad in (1, 9, 2.5):
        with pytest.raises(ParameterError, match="n_knots"):
            sampled_knots(h, bad)


def test_freeform_law_agrees_loosely_with_the_hyperbolic_law_it_samples():
    from slewgear.gears import FreeformGear, sampled_knots

    h = HyperbolicGear(0.153083, 1.81478)
    g = FreeformGear(sampled_knots(h, 7))
    th = np.linspace(0, np.pi / 2, 401)
    # 7 knots on a law that falls 11x over the range, most of it in the first interval:
    # PCHIP of log N_g is within 6 % there (measured 5.8 %), far closer elsewhere
    np.testing.assert_allclose(g.ratio(th), h.ratio(th), rtol=0.065)
    np.testing.assert_allclose(g.input_angle(th), h.input_angle(th), atol=2e-3)


def test_freeform_convexity_is_judged_by_the_existing_check():
    from slewgear.gears import FreeformGear

    gentle = convexity(FreeformGear([1.6, 1.3, 1.1, 1.0]))
    steep = convexity(FreeformGear([12.0, 2.0, 1.2, 1.0]))
    assert gentle.convex and gentle.margin > 0
    assert not steep.convex and steep.margin < 0


@pytest.mark.parametrize(("knots", "name"), [([2.0, 3.0, 1.0], "knot\\[3\\]"),
                                             ([2.0, -1.0], "knot\\[2\\]"),
                                             ([2.0, 0.05], "knot\\[2\\]"),
                                             ([2.0], "n_knots")])
def test_freeform_law_refuses_bad_knots_naming_the_knot(knots, name):
    from slewgear.gears import FreeformGear

    with pytest.raises(ParameterError, match=name):
        FreeformGear(knots)


def test_motor_gear_builds_the_freeform_law_from_its_knots():
    from slewgear.components import MotorGearComponent
    from slewgear.gears import FreeformGear, gear_from_parameters

    m = MotorGearComponent()
    m.set("gear_law", 2)
    m.set("n_knots", 3)
    for k, v in enumerate([3.0, 2.0, 1.5], start=1):
        m.set(f"knot[{k}]", v)
    m.initialize()
    assert isinstance(m.gear, FreeformGear) and list(m.gear.knots) == [3.0, 2.0, 1.5]
    with pytest.raises(ParameterError, match="gear_law"):
        gear_from_parameters(2)  # the free-form law needs its knots
