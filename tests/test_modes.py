"""Assumed modes: roots, normalisation, closed-form integrals, boundary conditions."""

import numpy as np
import pytest
from scipy.integrate import quad

from slewgear import BeamParams, ModalBasis, clamped_free_roots

# Roots of cos(x) cosh(x) = -1 to 15 digits (standard tables); the issue asks for 1e-6.
KNOWN_ROOTS = [1.875104068711961, 4.694091132974175, 7.854757438237613, 10.995540734875467]


def test_roots_match_known_values():
    roots = clamped_free_roots(4)
    np.testing.assert_allclose(roots, KNOWN_ROOTS, rtol=0, atol=1e-6)
    # residual of the frequency equation itself
    assert np.all(np.abs(np.cos(roots) * np.cosh(roots) + 1) < 1e-9 * np.cosh(roots))


def test_high_roots_approach_asymptote():
    roots = clamped_free_roots(10)
    n = np.arange(1, 11)
    np.testing.assert_allclose(roots[4:], (2 * n[4:] - 1) * np.pi / 2, atol=1e-5)


def test_modal_frequencies_of_pinned_beam():
    b = BeamParams()
    basis = ModalBasis(b)
    expected = np.array(KNOWN_ROOTS[:3]) ** 2 * np.sqrt(0.71 / 0.47916)  # L = 1 m
    np.testing.assert_allclose(basis.omega, expected, rtol=1e-12)
    # in Hz, for the record: 0.681, 4.269, 11.953
    np.testing.assert_allclose(basis.omega / (2 * np.pi), [0.68118, 4.26886, 11.95294],
                               atol=5e-5)


@pytest.fixture(scope="module")
def basis():
    return ModalBasis(BeamParams(n_modes=6))


def test_normalisation_and_orthogonality(basis):
    L = basis.beam.length
    m = basis.beam.n_modes
    gram = np.array([[quad(lambda x, i=i, j=j: basis.shape(x)[i] * basis.shape(x)[j], 0, L,
                           epsabs=1e-13, limit=200)[0] for j in range(m)] for i in range(m)])
    np.testing.assert_allclose(gram, L * np.eye(m), atol=1e-9)
    np.testing.assert_allclose(np.abs(basis.psi_L), 2.0, rtol=1e-10)


def test_closed_form_integrals_match_quadrature(basis):
    L, rho = basis.beam.length, basis.beam.rho
    for n in range(basis.beam.n_modes):
        mu = rho * quad(lambda x, n=n: x * basis.shape(x)[n], 0, L, epsabs=1e-14, limit=200)[0]
        h = rho * quad(lambda x, n=n: basis.shape(x)[n], 0, L, epsabs=1e-14, limit=200)[0]
        assert mu == pytest.approx(basis.mu[n], rel=1e-9, abs=1e-13)
        assert h == pytest.approx(basis.h[n], rel=1e-9, abs=1e-13)


def test_boundary_conditions_and_derivatives(basis):
    L = basis.beam.length
    np.testing.assert_allclose(basis.shape(0.0), 0, atol=1e-12)
    np.testing.assert_allclose(basis.slope(0.0), 0, atol=1e-12)
    # free end: no bending moment (curvature scaled by beta^2 so all modes are comparable)
    np.testing.assert_allclose(basis.curvature(L) / basis.beta**2, 0, atol=1e-9)
    x = np.linspace(0.05, 0.95, 7)
    d = 1e-5
    fd1 = (basis.shape(x + d) - basis.shape(x - d)) / (2 * d)
    fd2 = (basis.shape(x + d) - 2 * basis.shape(x) + basis.shape(x - d)) / d**2
    np.testing.assert_allclose(basis.slope(x), fd1, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(basis.curvature(x), fd2, rtol=1e-4, atol=1e-3)


def test_strain_gauges_use_curvature_at_stations():
    basis = ModalBasis(BeamParams())
    q = np.array([0.1, -0.02, 0.003])
    expected = 0.041e-2 * np.array([basis.curvature(s) @ q for s in (0.1, 0.4, 0.7)])
    np.testing.assert_allclose(basis.strains(q), expected, rtol=1e-14)
