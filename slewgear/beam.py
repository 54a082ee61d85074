"""Slewing flexible structures: the common structure interface and the single beam (Eqs 9-16).

A structure has generalised coordinates ``xi`` (joint angles first, then modal coordinates) and
the state ``x = [xi, xi_dot]``. Its equation of motion is::

    (M(xi) + diag(J_joint)) xi_ddot + K xi = B_f tau + f(xi, xi_dot)

where ``tau`` are the joint torques, ``J_joint`` the inertias added at the joints (hub inertia
plus a drive's reflected rotor inertia, an input so that the drive's acceleration term never
becomes an algebraic loop), ``B_f`` places the joint torques, and ``f`` holds the velocity terms
(zero for the single beam, Eq 20 for the articulated pair).
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from .modes import ModalBasis
from .params import BeamParams

__all__ = ["Structure", "SingleBeam"]

_TRANSITION_CACHE = 32
"""Most (step, inertia) pairs whose exact transition a :class:`SingleBeam` keeps."""


class Structure:
    """Common interface of :class:`SingleBeam` and :class:`~slewgear.articulated.ArticulatedBeams`.

    Subclasses set ``n_joints``, ``n_dof``, ``stiffness``, ``hub_inertias`` and implement
    :meth:`mass_matrix` and :meth:`velocity_forces`.
    """

    n_joints: int
    n_dof: int
    stiffness: np.ndarray
    hub_inertias: np.ndarray
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]

    def mass_matrix(self, xi) -> np.ndarray:
        """Mass matrix M(xi) without hub or drive inertia [kg.m2, kg.m, kg]."""
        raise NotImplementedError

    def velocity_forces(self, xi, xi_dot) -> np.ndarray:
        """Velocity-dependent generalised forces f(xi, xi_dot) [N.m, N]."""
        raise NotImplementedError

    @property
    def n_states(self) -> int:
        """Length of the state ``[xi, xi_dot]``."""
        return 2 * self.n_dof

    def effective_mass_matrix(self, xi, joint_inertia=None) -> np.ndarray:
        """``M(xi)`` plus hub inertias and the given joint inertias on the joint diagonal."""
        M = self.mass_matrix(xi).copy()
        idx = np.arange(self.n_joints)
        M[idx, idx] += self.hub_inertias
        if joint_inertia is not None:
            M[idx, idx] += np.asarray(joint_inertia, dtype=float)
        return M

    def accelerations(self, xi, xi_dot, joint_torque, joint_inertia=None) -> np.ndarray:
        """Generalised accelerations xi_ddot.

        Parameters
        ----------
        xi : ndarray, shape (n_dof,)
            Joint angles [rad] then modal coordinates [m].
        xi_dot : ndarray, shape (n_dof,)
            Their rates [rad/s, m/s].
        joint_torque : array_like, shape (n_joints,)
            Torques applied at the joints [N.m].
        joint_inertia : array_like, shape (n_joints,), optional
            Inertia added at each joint, e.g. a drive's reflected rotor inertia [kg.m2].

        Returns
        -------
        ndarray, shape (n_dof,)
            Accelerations [rad/s2, m/s2].
        """
        xi = np.asarray(xi, dtype=float)
        xi_dot = np.asarray(xi_dot, dtype=float)
        rhs = self.velocity_forces(xi, xi_dot) - self.stiffness @ xi
        rhs[: self.n_joints] += np.asarray(joint_torque, dtype=float)
        return np.linalg.solve(self.effective_mass_matrix(xi, joint_inertia), rhs)

    def derivatives(self, t, x, joint_torque, joint_inertia=None) -> np.ndarray:
        """State derivative ``[xi_dot, xi_ddot]`` for the state ``x = [xi, xi_dot]``.

        ``t`` is unused (the structure is time-invariant) but kept for the ``f(t, x, u)`` form.
        """
        x = np.asarray(x, dtype=float)
        n = self.n_dof
        return np.concatenate(
            [x[n:], self.accelerations(x[:n], x[n:], joint_torque, joint_inertia)])

    def held_input_derivatives(self, joint_torque, joint_inertia=None):
        """Right-hand side ``f(t, x)`` for joint torques and inertias held constant.

        What a co-simulation step integrates. The base class evaluates :meth:`derivatives`;
        a structure whose mass matrix does not depend on the configuration overrides it with
        a factorisation computed once per step.
        """
        tau = np.asarray(joint_torque, dtype=float)
        J = None if joint_inertia is None else np.asarray(joint_inertia, dtype=float)
        return lambda t, x: self.derivatives(t, x, tau, J)

    def energy(self, x, joint_inertia=None) -> float:
        """Mechanical energy ``xi_dot' M xi_dot / 2 + xi' K xi / 2`` [J]."""
        x = np.asarray(x, dtype=float)
        xi, xi_dot = x[: self.n_dof], x[self.n_dof:]
        M = self.effective_mass_matrix(xi, joint_inertia)
        return 0.5 * xi_dot @ M @ xi_dot + 0.5 * xi @ self.stiffness @ xi

    def linearized(self, joint_inertia=None) -> tuple[np.ndarray, np.ndarray]:
        """Linear model about the undeformed, straight configuration, with unit-torque inputs.

        Velocity terms are dropped and, for the articulated pair, ``cos(theta_2) = 1`` (seed
        Section 3.4). This is the regulator design plant.

        Returns
        -------
        A : ndarray, shape (n_states, n_states)
            ``[[0, I], [-M^-1 K, 0]]`` [1/s, 1/s2].
        B : ndarray, shape (n_states, n_joints)
            ``[[0], [M^-1 B_f]]``, one column per joint torque [1/(kg.m2.s) ...].
        """
        n = self.n_dof
        M = self.effective_mass_matrix(np.zeros(n), joint_inertia)
        Minv = np.linalg.inv(M)
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -Minv @ self.stiffness
        B = np.zeros((2 * n, self.n_joints))
        B[n:, :] = Minv[:, : self.n_joints]
        return A, B


class SingleBeam(Structure):
    """One flexible cantilever slewing about its root (seed Eqs 9-16).

    ``xi = [theta, q_1, ..., q_m]``; ``M = [[I_b, -mu'], [-mu, rho L I_m]]`` with
    ``I_b = rho L**3 / 3``, ``K = diag(0, rho L omega**2)``, no structural damping.

    Parameters
    ----------
    beam : BeamParams
        The beam (``n_modes`` modes, pinned 3).

    Examples
    --------
    >>> sb = SingleBeam(BeamParams())
    >>> sb.n_states
    8
    """

    n_joints = 1

    def __init__(self, beam: BeamParams | None = None):
        self.beam = beam or BeamParams()
        self.basis = ModalBasis(self.beam)
        m = self.beam.n_modes
        self.n_dof = 1 + m
        b = self.beam
        M = np.zeros((self.n_dof, self.n_dof))
        M[0, 0] = b.rho * b.length**3 / 3.0
        M[0, 1:] = M[1:, 0] = -self.basis.mu
        M[1:, 1:] = b.rho * b.length * np.eye(m)
        self._M = M
        self.stiffness = np.diag(np.r_[0.0, b.rho * b.length * self.basis.omega**2])
        self.hub_inertias = np.array([b.hub_inertia])
        self._zero = np.zeros(self.n_dof)
        # the closed-form solve of accelerations(): M's modal block rho L I is constant
        self._omega2 = self.basis.omega**2
        self._mu_c = self.basis.mu / (b.rho * b.length)
        self._mu_omega2 = self.basis.mu * self._omega2
        q = [f"q[{i}]" for i in range(1, m + 1)]
        qd = [f"q_dot[{i}]" for i in range(1, m + 1)]
        self.state_names = ("theta", *q, "theta_dot", *qd)
        self.state_units = ("rad", *["m"] * m, "rad/s", *["m/s"] * m)

    def mass_matrix(self, xi=None) -> np.ndarray:
        """Constant mass matrix (it does not depend on the configuration)."""
        return self._M

    def velocity_forces(self, xi, xi_dot) -> np.ndarray:
        """Zero: the single beam's equations are linear (Eq 10)."""
        return self._zero.copy()

    def accelerations(self, xi, xi_dot, joint_torque, joint_inertia=None) -> np.ndarray:
        """Generalised accelerations xi_ddot, solved in closed form.

        The equations of :meth:`Structure.accelerations`, whose modal block ``rho L I`` is
        constant: eliminating the modes (a Schur complement) leaves the root equation
        ``(I_eff + J) theta_ddot = tau - sum mu_n omega_n**2 q_n`` with ``I_eff``
        :attr:`root_effective_inertia`, and then ``q_ddot = mu theta_ddot / (rho L) -
        omega**2 q``. The same values as the general solve to rounding, without a matrix per
        call (a Model Exchange host asks for thousands of right-hand sides per run).

        Parameters
        ----------
        xi, xi_dot, joint_torque, joint_inertia
            As :meth:`Structure.accelerations`; one joint (``joint_torque`` and
            ``joint_inertia`` of length 1).

        Examples
        --------
        >>> sb = SingleBeam(BeamParams())
        >>> xi = np.array([0.3, 0.01, -0.002, 0.0005])
        >>> fast = sb.accelerations(xi, np.zeros(4), [0.2], [0.05])
        >>> general = Structure.accelerations(sb, xi, np.zeros(4), [0.2], [0.05])
        >>> bool(np.allclose(fast, general, rtol=1e-12, atol=0.0))
        True
        """
        (tau,) = joint_torque
        if joint_inertia is None:
            J = 0.0
        else:
            (J,) = joint_inertia
        q = np.asarray(xi, dtype=float)[1:]
        out = np.empty(self.n_dof)
        out[0] = theta_ddot = ((float(tau) - float(self._mu_omega2 @ q))
                               / (self.root_effective_inertia + float(J)))
        out[1:] = self._mu_c * theta_ddot - self._omega2 * q
        return out

    def held_input_derivatives(self, joint_torque, joint_inertia=None):
        """``f(t, x)`` with ``(M + diag(J))^-1`` computed once (M is constant here)."""
        n = self.n_dof
        Minv = np.linalg.inv(self.effective_mass_matrix(None, joint_inertia))
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -Minv @ self.stiffness
        b = np.zeros(2 * n)
        b[n:] = Minv[:, : self.n_joints] @ np.asarray(joint_torque, dtype=float)
        return lambda t, x: A @ x + b

    def held_input_transition(self, h: float, joint_inertia=None) -> tuple[np.ndarray, np.ndarray]:
        """Exact discretisation over a step ``h`` with the root torque held (zero-order hold).

        With the torque ``tau`` constant over the step, the linear beam's state moves exactly
        as ``x(t + h) = Phi x(t) + gamma tau`` with ``Phi = expm(A h)`` and ``gamma = int_0^h
        expm(A s) ds b`` (one matrix exponential of the augmented system). The pair depends on
        ``h`` and on the joint inertia only, so it is cached for the last few pairs: a
        co-simulation with a constant reflected inertia (the ideal drive) computes it once per
        step size.

        Parameters
        ----------
        h : float
            Step [s], >= 0.
        joint_inertia : array_like, shape (1,), optional
            Inertia added at the root [kg.m2].

        Returns
        -------
        Phi : ndarray, shape (n_states, n_states)
            State transition over ``h``.
        gamma : ndarray, shape (n_states,)
            Response to a unit root torque held over ``h`` [state units per N.m].

        Examples
        --------
        >>> sb = SingleBeam(BeamParams(n_modes=1))
        >>> Phi, gamma = sb.held_input_transition(0.0)
        >>> bool(np.all(Phi == np.eye(4))) and bool(np.all(gamma == 0))
        True
        """
        J = 0.0 if joint_inertia is None else float(np.asarray(joint_inertia, dtype=float)[0])
        key = (float(h), J)
        cache = self.__dict__.setdefault("_transitions", {})
        hit = cache.get(key)
        if hit is not None:
            return hit
        from scipy.linalg import expm

        n = self.n_dof
        Minv = np.linalg.inv(self.effective_mass_matrix(None, [J]))
        aug = np.zeros((2 * n + 1, 2 * n + 1))
        aug[:n, n:2 * n] = np.eye(n)
        aug[n:2 * n, :n] = -Minv @ self.stiffness
        aug[n:2 * n, 2 * n] = Minv[:, 0]
        E = expm(aug * float(h))
        pair = (E[:2 * n, :2 * n].copy(), E[:2 * n, 2 * n].copy())
        if len(cache) >= _TRANSITION_CACHE:
            cache.pop(next(iter(cache)))  # the oldest pair
        cache[key] = pair
        return pair

    @cached_property
    def root_effective_inertia(self) -> float:
        """Root inertia with the modes free, ``I_b + hub - mu' mu / (rho L)`` [kg.m2]."""
        b = self.beam
        mu = self.basis.mu
        return float(self._M[0, 0] + b.hub_inertia - mu @ mu / (b.rho * b.length))

    def tip_deflection(self, xi) -> float:
        """Tip deflection w(L) = -sum psi_n(L) q_n in the rotating frame [m]."""
        return float(-self.basis.psi_L @ np.asarray(xi, dtype=float)[1:])

    def strains(self, xi) -> np.ndarray:
        """Strain-gauge outputs at the beam's stations (Eq 15) [V with unit factors]."""
        return self.basis.strains(np.asarray(xi, dtype=float)[1:])
