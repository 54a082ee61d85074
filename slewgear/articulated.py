"""The articulated two-beam structure (seed Eqs 17-25): printed mass matrix (Eq 21) or derived.

``xi = [theta_1, theta_2, q_11, q_12, q_21, q_22]``: beam 1's root angle, beam 2's angle
relative to beam 1 (beam 2 is clamped at beam 1's tip), then two modes per beam.
The mass matrix is ``M(theta_2) = M_0 + cos(theta_2) M_1``. Three variants (:data:`MASS_MATRICES`):

* ``"printed"`` (default): the blocks of ``shared/spec/model.md``, the printed Eq 21; it
  reproduces Table 5b. It is the consistent kinetic energy of the pair when ``theta_2`` is
  measured from the *ground* (its ``cos`` is then ``cos(theta_2 - theta_1)``), used here with
  ``theta_2`` relative (``tests/test_derivation.py`` shows both);
* ``"derived"``: the consistent matrix for the relative ``theta_2``, same kinematics (beam 2's
  root at beam 1's deflected tip, beam 2's frame turned by ``theta_1 + theta_2``). It is
  ``T' M_printed T`` with ``T`` the map from relative to absolute angles; against the printed
  matrix, ``M_0[a,a] = 5I`` (not ``4I``), ``M_1[a,a] = rho L^3``, ``M_0[a,b] = I``,
  ``M_1[a,q1] = -rho L^2 psi_L / 2`` and ``M_0[a,q2] = -mu`` are added;
* ``"clamped"``: ``"derived"`` with beam 2's frame also turned by beam 1's tip slope
  ``w_1'(L) = -psi_L' . q_1`` (a joint rigidly clamped to the deflected tip), which adds the
  ``psi'(L)`` terms listed in :meth:`ArticulatedBeams._clamped_terms`.

In every variant the velocity terms follow from the kinetic energy ``T = xi_dot' M xi_dot / 2``
(Eq 20)::

    f = -M_dot xi_dot + 1/2 d(xi_dot' M xi_dot)/d xi,    dM/dtheta_2 = -sin(theta_2) M_1

so the unforced, undamped motion conserves ``T + V`` exactly.
"""

from __future__ import annotations

import numpy as np

from .beam import Structure
from .modes import ModalBasis
from .params import BeamParams, ParameterError

__all__ = ["ArticulatedBeams", "MASS_MATRICES"]

MASS_MATRICES = ("printed", "derived", "clamped")
"""Mass-matrix variants, in the order of the FMU parameter ``mass_matrix`` (0, 1, 2)."""


class ArticulatedBeams(Structure):
    """Two identical flexible beams in series, each driven at its root.

    Parameters
    ----------
    beam : BeamParams
        Both beams (Table 4b = Table 1b); ``n_modes`` must be 2 (the printed Eq 21 structure
        holds for any number, but the seed and the pinned gains use 2).
    mass_matrix : {"printed", "derived", "clamped"}
        The printed Eq 21 (default), the consistent matrix for the relative ``theta_2``, or that
        with beam 2 turned by beam 1's tip slope (see the module docstring).

    Examples
    --------
    >>> ab = ArticulatedBeams()
    >>> ab.n_states
    12
    """

    n_joints = 2

    def __init__(self, beam: BeamParams | None = None, mass_matrix: str = "printed"):
        self.beam = beam or BeamParams(n_modes=2)
        b = self.beam
        if b.n_modes != 2:
            raise ParameterError("n_modes", "2 modes per beam for the articulated structure",
                                 b.n_modes)
        if mass_matrix not in MASS_MATRICES:
            raise ParameterError("mass_matrix", f"one of {', '.join(MASS_MATRICES)}",
                                 mass_matrix)
        self.variant = mass_matrix
        self.basis = ModalBasis(b)
        m = b.n_modes
        self.n_dof = 2 + 2 * m
        rho, L = b.rho, b.length
        inertia = rho * L**3 / 3.0
        psi_L, mu, h = self.basis.psi_L, self.basis.mu, self.basis.h
        a, bb = 0, 1
        q1 = slice(2, 2 + m)
        q2 = slice(2 + m, 2 + 2 * m)
        M0 = np.zeros((self.n_dof, self.n_dof))
        M1 = np.zeros_like(M0)
        M0[a, a] = 4.0 * inertia
        M1[a, bb] = rho * L**3 / 2.0
        M0[a, q1] = -(rho * L**2 * psi_L + mu)
        M1[a, q2] = -L * h
        M0[bb, bb] = inertia
        M1[bb, q1] = -rho * L**2 * psi_L / 2.0
        M0[bb, q2] = -mu
        M0[q1, q1] = rho * L * (np.eye(m) + np.outer(psi_L, psi_L))
        M1[q1, q2] = np.outer(psi_L, h)
        M0[q2, q2] = rho * L * np.eye(m)
        if mass_matrix != "printed":
            # theta_2 relative: beam 2 turns at theta_1_dot + theta_2_dot (T' M_printed T)
            M0[a, a] += inertia
            M1[a, a] += rho * L**3
            M0[a, bb] += inertia
            M1[a, q1] += -rho * L**2 * psi_L / 2.0
            M0[a, q2] += -mu
        if mass_matrix == "clamped":
            for block, d0, d1 in self._clamped_terms():
                M0[block] += d0
                M1[block] += d1
        self.M0 = np.triu(M0) + np.triu(M0, 1).T
        self.M1 = np.triu(M1) + np.triu(M1, 1).T
        omega2 = rho * L * self.basis.omega**2
        self.stiffness = np.diag(np.r_[0.0, 0.0, omega2, omega2])
        self.hub_inertias = np.array([b.hub_inertia, b.hub_inertia])
        q = [f"q[{i}]" for i in range(1, 2 * m + 1)]
        qd = [f"q_dot[{i}]" for i in range(1, 2 * m + 1)]
        self.state_names = ("theta[1]", "theta[2]", *q, "theta_dot[1]", "theta_dot[2]", *qd)
        self.state_units = ("rad", "rad", *["m"] * 2 * m, "rad/s", "rad/s", *["m/s"] * 2 * m)

    def _clamped_terms(self) -> list:
        """``(block, added to M_0, added to M_1)`` by beam 2's tip-slope rotation (upper triangle).

        With ``d = psi'(L)``, beam 2 turns at ``theta_1_dot + theta_2_dot - d . q_1_dot``:
        ``M_0[a,q1] += -I d``, ``M_1[a,q1] += -rho L^3 d / 2``, ``M_0[b,q1] += -I d``,
        ``M_0[q1,q1] += I d d'``, ``M_1[q1,q1] += rho L^2 (d psi_L' + psi_L d') / 2``,
        ``M_0[q1,q2] += d mu'``, with ``I = rho L^3 / 3``.
        """
        b = self.beam
        rho, L, m = b.rho, b.length, b.n_modes
        inertia = rho * L**3 / 3.0
        d = self.basis.slope(L)
        psi_L, mu = self.basis.psi_L, self.basis.mu
        q1 = slice(2, 2 + m)
        q2 = slice(2 + m, 2 + 2 * m)
        zero = np.zeros(m)
        return [
            ((0, q1), -inertia * d, -rho * L**3 * d / 2.0),
            ((1, q1), -inertia * d, zero),
            ((q1, q1), inertia * np.outer(d, d),
             rho * L**2 * (np.outer(d, psi_L) + np.outer(psi_L, d)) / 2.0),
            ((q1, q2), np.outer(d, mu), np.zeros((m, m))),
        ]

    def mass_matrix(self, xi) -> np.ndarray:
        """``M_0 + cos(theta_2) M_1`` (Eq 21 as printed, or the chosen variant)."""
        return self.M0 + np.cos(xi[1]) * self.M1

    def velocity_forces(self, xi, xi_dot) -> np.ndarray:
        """Eq 20: ``s th2_dot M_1 xi_dot - s (xi_dot' M_1 xi_dot)/2 e_2``, ``s = sin(theta_2)``."""
        s = np.sin(xi[1])
        m1v = self.M1 @ xi_dot
        f = (s * xi_dot[1]) * m1v
        f[1] -= 0.5 * s * (xi_dot @ m1v)
        return f

    def tip_deflections(self, xi) -> np.ndarray:
        """Tip deflections of beam 1 and beam 2, each in its own rotating frame [m]."""
        xi = np.asarray(xi, dtype=float)
        m = self.beam.n_modes
        psi_L = self.basis.psi_L
        return np.array([-psi_L @ xi[2:2 + m], -psi_L @ xi[2 + m:2 + 2 * m]])

    def strains(self, xi) -> np.ndarray:
        """Strain-gauge outputs, beam 1's stations then beam 2's [V with unit factors]."""
        xi = np.asarray(xi, dtype=float)
        m = self.beam.n_modes
        return np.concatenate([self.basis.strains(xi[2:2 + m]),
                               self.basis.strains(xi[2 + m:2 + 2 * m])])
