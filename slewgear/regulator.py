"""Linear-quadratic regulator in the seed's sign convention (Eqs 26-29).

The seed writes the command as ``E = G (eps - eps_ref)`` with ``G = -K_LQR``, so Table 2b's G has
``-0.8944`` on the angle; ``K_LQR = R^-1 B' P`` with ``P`` the stabilising solution of the
continuous algebraic Riccati equation ``A'P + PA - P B R^-1 B' P + Q = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_are

__all__ = ["LQRResult", "lqr", "design_gain", "design_drive_gain", "regulator_command"]


@dataclass(frozen=True)
class LQRResult:
    """Result of :func:`lqr`.

    Attributes
    ----------
    G : ndarray, shape (n_inputs, n_states)
        Gain in the paper's sign: ``E = G (eps - eps_ref)`` (so ``G = -K``).
    K : ndarray, shape (n_inputs, n_states)
        Conventional LQR gain, ``u = -K x``.
    P : ndarray, shape (n_states, n_states)
        Riccati solution.
    poles : ndarray, shape (n_states,)
        Closed-loop eigenvalues of ``A - B K`` [1/s], sorted by magnitude.
    """

    G: np.ndarray
    K: np.ndarray
    P: np.ndarray
    poles: np.ndarray


def lqr(A, B, Q, R) -> LQRResult:
    """Infinite-horizon continuous LQR gain.

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix.
    B : array_like, shape (n, m)
        Input matrix.
    Q : array_like, shape (n, n)
        State weight, symmetric positive semidefinite.
    R : array_like, shape (m, m)
        Input weight, symmetric positive definite.

    Returns
    -------
    LQRResult
        Gains in both sign conventions, Riccati solution and closed-loop poles.

    Raises
    ------
    ValueError
        If the shapes do not match or R is not positive definite.
    numpy.linalg.LinAlgError
        If no stabilising Riccati solution can be computed, with and without balancing.

    Notes
    -----
    The Riccati equation is solved with :func:`scipy.linalg.solve_continuous_are`, which
    balances the Hamiltonian pencil first. Weights spread over twelve decades (an optimiser's
    corners) can make that balanced pencil too far from Schur form for the reordering; the
    equation is then solved again without balancing, and that solution is kept only if its
    backward error is below ``1e-10`` (:data:`RICCATI_BACKWARD_ERROR`).

    Examples
    --------
    >>> r = lqr([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], np.eye(2), [[1.0]])
    >>> r.K.round(4)
    array([[1.    , 1.7321]])
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.atleast_2d(np.asarray(B, dtype=float))
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    R = np.atleast_2d(np.asarray(R, dtype=float))
    n, m = B.shape
    if A.shape != (n, n) or Q.shape != (n, n) or R.shape != (m, m):
        raise ValueError(f"lqr: expected A {n}x{n}, Q {n}x{n}, R {m}x{m} for B {n}x{m} but "
                         f"found A {A.shape}, Q {Q.shape}, R {R.shape}")
    if np.any(np.linalg.eigvalsh(0.5 * (R + R.T)) <= 0):
        raise ValueError(f"R: expected a positive definite weight but found {R.tolist()}")
    P = _stabilising_riccati(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ P)
    poles = np.linalg.eigvals(A - B @ K)
    return LQRResult(G=-K, K=K, P=P, poles=poles[np.argsort(np.abs(poles))])


RICCATI_BACKWARD_ERROR = 1e-10
"""Largest relative backward error accepted from the unbalanced retry of the Riccati solve.

The residual ``A'P + PA - P B R^-1 B' P + Q`` is measured against the size of its terms (1-norms),
which is what a backward-stable solver makes small (about 1e-16 with balancing, about 1e-12
without on the corners where balancing fails); 1e-10 leaves a factor 30 and refuses a P
off by 0.1 % (which measures about 1e-9 on the two-beam plant, stiff to 1,350 rad/s).
"""


def _stabilising_riccati(A, B, Q, R) -> np.ndarray:
    """The stabilising Riccati solution, solved again without balancing where balancing fails."""
    try:
        return solve_continuous_are(A, B, Q, R)
    except (ValueError, np.linalg.LinAlgError) as exc:
        balanced_failure = str(exc)
        try:
            P = solve_continuous_are(A, B, Q, R, balanced=False)
        except (ValueError, np.linalg.LinAlgError):
            raise np.linalg.LinAlgError(balanced_failure) from None
    S = B @ np.linalg.solve(R, B.T)
    residual = A.T @ P + P @ A - P @ S @ P + Q
    norm = lambda M: np.linalg.norm(M, 1)  # noqa: E731
    scale = 2 * norm(A) * norm(P) + norm(P @ S @ P) + norm(Q)
    error = norm(residual) / scale if scale > 0 else norm(residual)
    stable = np.all(np.linalg.eigvals(A - S @ P).real < 0)
    if not (np.all(np.isfinite(P)) and error <= RICCATI_BACKWARD_ERROR and stable):
        raise np.linalg.LinAlgError(
            f"the Riccati equation could not be solved: with balancing, {balanced_failure}; "
            f"without, the solution has a backward error of {error:.1e} (at most "
            f"{RICCATI_BACKWARD_ERROR:.0e} accepted) and is "
            f"{'stabilising' if stable else 'not stabilising'}")
    return P


def design_gain(structure, Q, R, joint_inertia=None) -> LQRResult:
    """LQR on a structure's linearised unit-torque design plant (seed Section 3.4).

    Parameters
    ----------
    structure : Structure
        :class:`~slewgear.beam.SingleBeam` or :class:`~slewgear.articulated.ArticulatedBeams`.
    Q, R : array_like
        Weights on the state ``eps = [xi, xi_dot]`` and on the joint torques.
    joint_inertia : array_like, optional
        Inertia added at the joints of the design plant [kg.m2]; the seed's tables use none.

    Returns
    -------
    LQRResult
    """
    A, B = structure.linearized(joint_inertia)
    return lqr(A, B, Q, R)


def design_drive_gain(structure, gears, Q, R, motors=None, angle: float = 0.0) -> LQRResult:
    """LQR on the structure driven through its drives, the commands ``E`` as inputs.

    Where :func:`design_gain` designs on unit joint torques (the seed's plant, which is the
    drive only when the drive is ideal with ``N_g = 1``), this designs on what the regulator
    actually commands: each joint's motor turns ``E`` into ``b*E``, damps the joint by the
    back-emf ``c`` and adds its rotor inertia ``j``, at the gear ratio of the joint ``angle``
    (:func:`slewgear.drive.linearized_drive_plant`). For a DC motor this is the fair design:
    the unit-torque plant knows neither the back-emf damping nor the reflected inertia.

    Parameters
    ----------
    structure : Structure
        :class:`~slewgear.beam.SingleBeam` or :class:`~slewgear.articulated.ArticulatedBeams`.
    gears : sequence of GearLaw
        One per joint.
    Q, R : array_like
        Weights on the state ``eps = [xi, xi_dot]`` and on the commands [1/V2].
    motors : sequence of MotorParams, optional
        One per joint; None for the pinned ideal drive ``tau = E/N_g``.
    angle : float
        Joint angle at which the gear ratio is held [rad].

    Returns
    -------
    LQRResult
        The gain ``G`` maps the state error to the commands [V per state unit].

    Examples
    --------
    >>> from slewgear.beam import SingleBeam
    >>> from slewgear.gears import CircularGear
    >>> from slewgear.params import BeamParams
    >>> sb = SingleBeam(BeamParams())
    >>> Q, R = np.diag([80.0, 1e-3, 1e-3, 1e-3, 100.0, 1e-3, 1e-3, 1e-3]), np.eye(1)
    >>> ideal = design_drive_gain(sb, [CircularGear()], Q, R)
    >>> bool(np.allclose(ideal.G, design_gain(sb, Q, R).G))
    True
    """
    from .drive import linearized_drive_plant

    A, B = linearized_drive_plant(structure, gears, motors, angle)
    return lqr(A, B, Q, R)


def regulator_command(G, x, x_ref, limit=None) -> np.ndarray:
    """Regulator output ``E = G (x - x_ref)``, optionally clipped to ``[-limit, limit]``.

    Parameters
    ----------
    G : array_like, shape (n_inputs, n_states)
        Gain in the paper's sign.
    x, x_ref : array_like, shape (n_states,)
        Measured and reference states.
    limit : float or array_like, optional
        Symmetric saturation of each command [V]; None for no saturation.

    Returns
    -------
    ndarray, shape (n_inputs,)
        Commands [V].
    """
    E = np.asarray(G, dtype=float) @ (np.asarray(x, dtype=float) - np.asarray(x_ref, dtype=float))
    if limit is not None:
        lim = np.asarray(limit, dtype=float)
        E = np.clip(E, -lim, lim)
    return E
