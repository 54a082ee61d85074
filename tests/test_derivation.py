"""slewgear's equations of motion and drive law against a second derivation from kinematics.

``tests/derivation.py`` builds the single beam, the articulated pair and the drive with
``sympy.physics.mechanics`` from the positions of the beam points and the motor's power
balance, with its own mode shapes and 30-digit modal integrals (nothing from slewgear).

Tolerance: 1e-10, relative to the largest entry of the compared matrix or vector. Both sides
evaluate the same closed forms in double precision (slewgear's mu and h in closed form, the
derivation's by quadrature; both agree to about 1e-15); rounding over a few dozen operations
stays below 1e-13, so 1e-10 has a margin of 1000 while a wrong or missing term is of order
1e-2 of the largest entry or more (the printed-vs-derived differences are 0.25 to 1 of it).
"""

import numpy as np
import pytest

from slewgear.articulated import ArticulatedBeams
from slewgear.beam import SingleBeam
from slewgear.drive import drive_coefficients, drive_torque
from slewgear.gears import gear_from_parameters
from slewgear.params import TABLE1A_MOTOR, TABLE4A_MOTOR1, BeamParams, MotorParams

from . import derivation

TOL = 1e-10
BEAMS = {"pinned": BeamParams(), "other": BeamParams(length=1.3, EI=2.1, rho=0.7)}


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _states(n_joints, n_dof, k=8, seed=16):
    """Random configurations: any joint angle, deflections of a few cm, rates of order 1."""
    rng = np.random.default_rng(seed)
    scale = np.r_[np.full(n_joints, np.pi), np.full(n_dof - n_joints, 0.05)]
    for _ in range(k):
        yield (rng.uniform(-1, 1, n_dof) * scale, rng.normal(size=n_dof),
               rng.normal(size=n_joints))


def _params(beam, n_modes):
    return derivation.beam_values(beam.rho, beam.length, beam.EI, n_modes)


def test_mode_shapes_of_the_derivation():
    """Own shapes: roots of cos z cosh z = -1, orthonormal, int psi''^2 = z^4, tips +2, -2, +2."""
    mi = derivation.modal_integrals(3)
    np.testing.assert_allclose(mi.roots, [1.875104068711961, 4.694091132974175,
                                          7.854757438237613], rtol=1e-13)
    np.testing.assert_allclose(mi.gram, np.eye(3), atol=1e-13)
    np.testing.assert_allclose(mi.bending, np.diag(mi.roots**4), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(mi.tip, [2.0, -2.0, 2.0], rtol=1e-12)


@pytest.mark.parametrize("which", BEAMS)
@pytest.mark.parametrize("n_modes", [2, 3])
def test_single_beam_equals_the_derivation(which, n_modes):
    beam = BeamParams(length=BEAMS[which].length, EI=BEAMS[which].EI, rho=BEAMS[which].rho,
                      n_modes=n_modes)
    sb = SingleBeam(beam)
    d = derivation.single_beam(n_modes)
    p = _params(beam, n_modes)
    assert _rel(sb.stiffness, d.stiffness(p)) < TOL
    for xi, xi_dot, tau in _states(1, sb.n_dof):
        assert _rel(sb.mass_matrix(xi), d.mass(xi, p)) < TOL
        np.testing.assert_array_equal(d.velocity(xi, xi_dot, p), 0.0)
        np.testing.assert_array_equal(sb.velocity_forces(xi, xi_dot), 0.0)
        np.testing.assert_array_equal(np.asarray(d.placement(xi, p), float),
                                      np.eye(sb.n_dof, 1))
        assert _rel(sb.accelerations(xi, xi_dot, tau), d.accelerations(xi, xi_dot, tau, p)) < TOL


@pytest.mark.parametrize("which", BEAMS)
@pytest.mark.parametrize("variant,tip_slope", [("derived", False), ("clamped", True)])
def test_two_beam_variants_equal_the_derivation(which, variant, tip_slope):
    """``mass_matrix="derived"`` / ``"clamped"``: M, f, K and the torque placement [tau_1,
    tau_2, 0, ...] from the kinematics with theta_2 relative (without / with the tip slope)."""
    beam = BeamParams(length=BEAMS[which].length, EI=BEAMS[which].EI, rho=BEAMS[which].rho,
                      n_modes=2)
    ab = ArticulatedBeams(beam, mass_matrix=variant)
    d = derivation.two_beams("relative", tip_slope)
    p = _params(beam, 2)
    assert _rel(ab.stiffness, d.stiffness(p)) < TOL
    for xi, xi_dot, tau in _states(2, ab.n_dof):
        assert _rel(ab.mass_matrix(xi), d.mass(xi, p)) < TOL
        assert _rel(ab.velocity_forces(xi, xi_dot), d.velocity(xi, xi_dot, p)) < TOL
        np.testing.assert_array_equal(np.asarray(d.placement(xi, p), float), np.eye(6, 2))
        J = np.abs(xi_dot[:2]) * 1e-2
        assert _rel(ab.accelerations(xi, xi_dot, tau, J),
                    d.accelerations(xi, xi_dot, tau, p, J)) < TOL


def test_printed_matrix_is_the_derivation_with_theta2_from_the_ground():
    """Eq 21 as printed is the consistent matrix when theta_2 is beam 2's angle from the
    ground: slewgear's printed M(theta_2) equals the absolute-angle derivation at
    (theta_1, theta_1 + theta_2). The torque placement there is [tau_1 - tau_2, tau_2]."""
    ab = ArticulatedBeams()
    d = derivation.two_beams("absolute", False)
    p = _params(ab.beam, 2)
    for xi, _, _ in _states(2, ab.n_dof):
        absolute = xi.copy()
        absolute[1] = xi[0] + xi[1]
        assert _rel(ab.mass_matrix(xi), d.mass(absolute, p)) < TOL
        B = np.asarray(d.placement(absolute, p), float)
        np.testing.assert_array_equal(B[:2], [[1, -1], [0, 1]])


def test_printed_model_equals_lagrange_on_the_printed_kinetic_energy():
    """slewgear's printed model (M, Eq 20 velocity forces, K, placement [tau_1, tau_2]) equals
    Lagrange's equations of T = xi_dot' M_printed(theta_2) xi_dot / 2 with theta_2 relative,
    M_printed taken from the absolute-angle kinematics."""
    ab = ArticulatedBeams()
    d = derivation.printed_two_beams()
    p = _params(ab.beam, 2)
    assert _rel(ab.stiffness, d.stiffness(p)) < TOL
    for xi, xi_dot, tau in _states(2, ab.n_dof):
        assert _rel(ab.mass_matrix(xi), d.mass(xi, p)) < TOL
        assert _rel(ab.velocity_forces(xi, xi_dot), d.velocity(xi, xi_dot, p)) < TOL
        np.testing.assert_array_equal(np.asarray(d.placement(xi, p), float), np.eye(6, 2))
        assert _rel(ab.accelerations(xi, xi_dot, tau), d.accelerations(xi, xi_dot, tau, p)) < TOL


def test_derived_matrix_is_the_printed_one_in_relative_angles():
    """``"derived"`` is ``T' M_printed T``, T mapping [theta_1, theta_2 relative] to absolute,
    and differs from the printed matrix exactly in the theta_1 row: [a,a], [a,b], [a,q]."""
    printed, derived = ArticulatedBeams(), ArticulatedBeams(mass_matrix="derived")
    T = np.eye(6)
    T[1, 0] = 1.0
    for xi, _, _ in _states(2, 6):
        Mp, Md = printed.mass_matrix(xi), derived.mass_matrix(xi)
        assert _rel(Md, T.T @ Mp @ T) < TOL
        diff = np.abs(Md - Mp) > 1e-12
        assert not diff[1:, 1:].any()
        assert diff[0, 0] and diff[0, 1]


@pytest.mark.parametrize("law", ["circular", "hyperbolic"])
@pytest.mark.parametrize("motor", [TABLE1A_MOTOR, TABLE4A_MOTOR1,
                                   MotorParams(Kt=0.02, Kb=0.015, Ra=2.0, Im=1e-5, Cv=3e-4,
                                               Np=0.05)])
def test_drive_law_equals_the_power_balance(law, motor):
    """tau = b E - c theta_dot - j theta_ddot of slewgear.drive against the law derived from
    the motor's power balance and the rotor's kinetic energy, inside the slew range."""
    c1, c2 = 0.153083, 1.81478
    gear = gear_from_parameters(0) if law == "circular" else gear_from_parameters(1, c1, c2)
    d = derivation.drive_law("constant" if law == "circular" else "hyperbolic")
    args = (1.0,) if law == "circular" else (c1, c2)
    rng = np.random.default_rng(7)
    for _ in range(20):
        E, theta = rng.normal(), rng.uniform(0.0, np.pi / 2)
        theta_dot, theta_ddot = rng.normal(), rng.normal() * 10
        consts = (motor.Kt, motor.Kb, motor.Ra, motor.Im, motor.Cv, motor.step_down)
        want = d.torque(E, theta, theta_dot, theta_ddot, *consts, *args)
        tau, j = drive_torque(motor, gear, E, theta, theta_dot)
        assert abs(tau - j * theta_ddot - want) <= TOL * max(abs(want), 1e-300)
        assert abs(j - d.inertia(E, theta, theta_dot, theta_ddot, *consts, *args)) <= TOL * j
        ratio, slope = gear.ratio_and_slope(theta)
        b, c, _ = drive_coefficients(motor, ratio, slope, theta_dot)
        assert abs(b * E - c * theta_dot - d.torque(E, theta, theta_dot, 0.0, *consts, *args)
                   ) <= TOL * max(abs(want), abs(b * E), 1e-300)


def test_articulated_component_builds_the_chosen_mass_matrix():
    """``mass_matrix`` 0, 1, 2 of the ArticulatedBeam component reach the structure; others
    are refused naming the parameter."""
    from slewgear.components import ArticulatedBeamComponent
    from slewgear.params import ParameterError

    xi = np.r_[0.3, 1.1, 0.01, -0.002, 0.02, 0.001]
    for code, variant in enumerate(("printed", "derived", "clamped")):
        comp = ArticulatedBeamComponent()
        comp.set("mass_matrix", code)
        comp.initialize()
        assert comp.structure.variant == variant
        np.testing.assert_array_equal(comp.structure.mass_matrix(xi),
                                      ArticulatedBeams(mass_matrix=variant).mass_matrix(xi))
    # the monolithic reference takes the structure from the component, so it follows
    from slewgear.assembly import closed_loop_from_components
    from slewgear.components import ArticulatedControllerComponent, MotorGearComponent

    drives = [MotorGearComponent(), MotorGearComponent()]
    ctl = ArticulatedControllerComponent()
    for c in (*drives, ctl):
        c.initialize()
    loop, _ = closed_loop_from_components(comp, drives, ctl)
    assert loop.structure.variant == "clamped"
    comp = ArticulatedBeamComponent()
    comp.set("mass_matrix", 3)
    with pytest.raises(ParameterError, match="mass_matrix"):
        comp.initialize()


def test_fmu_parameter_reaches_the_structure(built_fmus):
    """Through the built FMU: with rates at the start, the FMU's energy output is the kinetic
    energy of the chosen mass matrix (the three differ by 10 % or more here), and one step
    equals the component's."""
    from slewgear.components import ArticulatedBeamComponent

    from .fmi_host import Slave

    start = {"theta_start[2]": 0.7, "theta_dot_start[1]": 0.5, "theta_dot_start[2]": -0.3,
             "q_dot_start[1]": 0.05, "q_dot_start[3]": -0.04}
    x0 = np.zeros(12)
    x0[[1, 6, 7, 8, 10]] = [0.7, 0.5, -0.3, 0.05, -0.04]
    energies = []
    for code, variant in enumerate(("printed", "derived", "clamped")):
        s = Slave(built_fmus["ArticulatedBeam"], f"beam{code}")
        s.initialize({**start, "mass_matrix": code})
        want = ArticulatedBeams(mass_matrix=variant).energy(x0)
        assert s["energy"] == pytest.approx(want, rel=1e-14)
        comp = ArticulatedBeamComponent()
        for k, v in {**start, "mass_matrix": code}.items():
            comp.set(k, v)
        comp.initialize()
        s.fmu.doStep(0.0, 1e-3)
        comp.step(0.0, 1e-3)
        assert s["q_dot[1]"] == pytest.approx(comp.get("q_dot[1]"), rel=1e-12, abs=1e-15)
        energies.append(s["energy"])
        s.close()
    assert all(abs(energies[i] - energies[j]) > 0.1 * energies[j]
               for i in range(3) for j in range(3) if i != j), energies
