"""Structures: energy conservation, mass-matrix properties, velocity terms from the Lagrangian."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from slewgear import ArticulatedBeams, BeamParams, SingleBeam


@pytest.fixture(scope="module")
def two():
    return ArticulatedBeams(BeamParams(n_modes=2))


def _energy_drift(structure, x0, t_end=10.0):
    sol = solve_ivp(lambda t, x: structure.derivatives(t, x, np.zeros(structure.n_joints)),
                    (0, t_end), x0, method="DOP853", rtol=1e-12, atol=1e-14)
    assert sol.success
    e = np.array([structure.energy(sol.y[:, k]) for k in range(sol.y.shape[1])])
    e0 = structure.energy(x0)
    return np.max(np.abs(e - e0)) / e0


def test_single_beam_energy_is_conserved():
    sb = SingleBeam(BeamParams())
    x0 = np.r_[0.1, 0.01, -0.002, 0.0005, 0.3, 0.1, 0.05, -0.2]
    # DOP853 at rtol 1e-12 keeps the drift near 1e-12; 1e-8 is the bound.
    assert _energy_drift(sb, x0) < 1e-8


def test_two_beam_energy_is_conserved(two):
    x0 = np.r_[0.1, 0.5, 0.01, -0.002, 0.02, 0.001, 0.3, -0.5, 0.1, 0.05, -0.2, 0.1]
    assert _energy_drift(two, x0) < 1e-8


def test_two_beam_mass_matrix_spd_at_random_configurations(two):
    rng = np.random.default_rng(20261212)
    for _ in range(100):
        xi = np.r_[rng.uniform(-np.pi, np.pi, 2), rng.normal(0, 0.1, 4)]
        M = two.mass_matrix(xi)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0
        np.linalg.cholesky(M)


def test_two_beam_velocity_forces_follow_from_kinetic_energy(two):
    """f = -M_dot xi_dot + dT/dxi, with M_dot and dT/dxi by central differences."""
    rng = np.random.default_rng(7)
    for _ in range(5):
        xi = np.r_[rng.uniform(-1, 1, 2), rng.normal(0, 0.05, 4)]
        v = rng.normal(0, 1, 6)
        d = 1e-6
        m_dot = (two.mass_matrix(xi + d * v) - two.mass_matrix(xi - d * v)) / (2 * d)
        grad_t = np.array([
            (0.5 * v @ two.mass_matrix(xi + d * e) @ v - 0.5 * v @ two.mass_matrix(xi - d * e) @ v)
            / (2 * d) for e in np.eye(6)])
        np.testing.assert_allclose(two.velocity_forces(xi, v), -m_dot @ v + grad_t, atol=1e-8)


def test_printed_mass_matrix_blocks(two):
    b, basis = two.beam, two.basis
    inertia = b.rho * b.length**3 / 3
    M = two.mass_matrix(np.zeros(6))
    assert M[0, 0] == pytest.approx(4 * inertia)
    assert M[0, 1] == pytest.approx(b.rho * b.length**3 / 2)
    np.testing.assert_allclose(M[2:4, 2:4], b.rho * b.length * (np.eye(2) + np.outer(
        basis.psi_L, basis.psi_L)))
    Mpi = two.mass_matrix(np.r_[0, np.pi / 2, 0, 0, 0, 0])
    assert Mpi[0, 1] == pytest.approx(0.0, abs=1e-15)


def test_single_beam_stiffness_facts():
    sb = SingleBeam(BeamParams())
    # spec: I_b - mu'mu/(rho L) ~ 2.3e-4 kg m2 with 3 modes; -> 0 as modes are added
    assert sb.root_effective_inertia == pytest.approx(2.3e-4, rel=0.01)
    sb10 = SingleBeam(BeamParams(n_modes=10))
    assert 0 < sb10.root_effective_inertia < 0.05 * sb.root_effective_inertia
    A, _ = sb.linearized()
    assert np.max(np.abs(np.linalg.eigvals(A))) == pytest.approx(200, rel=0.02)


def test_hub_and_joint_inertia_enter_the_joint_diagonal():
    sb = SingleBeam(BeamParams(hub_inertia=0.01))
    M = sb.effective_mass_matrix(np.zeros(4), [0.002])
    assert M[0, 0] == pytest.approx(0.47916 / 3 + 0.012)
    assert M[1, 1] == pytest.approx(0.47916)


def test_tip_deflection_sign_and_strains():
    sb = SingleBeam(BeamParams())
    xi = np.r_[0.0, 0.01, 0.0, 0.0]
    assert sb.tip_deflection(xi) == pytest.approx(-2 * 0.01)
    assert sb.strains(xi).shape == (3,)
    two = ArticulatedBeams()
    tips = two.tip_deflections(np.r_[0, 0, 0.01, 0, -0.02, 0])
    np.testing.assert_allclose(tips, [-0.02, 0.04])
    assert two.strains(np.zeros(6)).shape == (6,)


def test_held_input_derivatives_equal_the_general_ones():
    rng = np.random.default_rng(3)
    for s in (SingleBeam(BeamParams(hub_inertia=0.01)), ArticulatedBeams()):
        tau = rng.normal(size=s.n_joints)
        J = np.abs(rng.normal(size=s.n_joints)) * 1e-3
        f = s.held_input_derivatives(tau, J)
        for _ in range(5):
            x = rng.normal(size=s.n_states) * 0.1
            np.testing.assert_allclose(f(0.0, x), s.derivatives(0.0, x, tau, J), rtol=1e-10,
                                       atol=1e-10)


@pytest.mark.parametrize("n_modes", [1, 2, 3])
def test_single_beam_closed_form_accelerations_are_the_general_solve(n_modes):
    """SingleBeam.accelerations eliminates the constant modal block by hand; the base class
    solves (M + diag(J)) xi_ddot = tau - K xi with numpy. Same values to rounding (a few ulps of
    the largest term), with and without a hub and a joint inertia, at states from small to
    beyond the model's range."""
    from slewgear.beam import Structure

    rng = np.random.default_rng(n_modes)
    for hub in (0.0, 0.02):
        sb = SingleBeam(BeamParams(n_modes=n_modes, hub_inertia=hub))
        for scale in (1e-6, 1e-2, 1.0):
            for J in (None, [0.0], [abs(rng.normal()) * 0.1]):
                xi = rng.normal(size=sb.n_dof) * scale
                tau = [rng.normal()]
                fast = sb.accelerations(xi, np.zeros(sb.n_dof), tau, J)
                general = Structure.accelerations(sb, xi, np.zeros(sb.n_dof), tau, J)
                np.testing.assert_allclose(fast, general, rtol=1e-11,
                                           atol=1e-13 * np.abs(general).max())
    with pytest.raises(ValueError):  # one joint: a second torque is an error, not ignored
        sb.accelerations(xi, np.zeros(sb.n_dof), [1.0, 2.0])
