"""Design objectives and constraints of the integrated design (seed Section 4, Tables 3, 6).

Pure functions of a trajectory or a design, for the optimiser to combine:

* :func:`seed_cost_single` / :func:`seed_cost_two` -- the seed's Eq 33 cost at one instant
  t_k (Tables 3 and 6, pinned reading in ``shared/spec/model.md``);
* :func:`modal_ise`, :func:`peak_abs`, :func:`settling_time` -- trajectory objectives;
* :func:`tip_angle`, :func:`joint_settling_time`, :func:`residual_peak`,
  :func:`deflection_margin` -- what a slew does at the beam tips (the design study's
  objectives and its small-deflection validity bound);
* :func:`ratio_margin`, :func:`convexity_margin`, :func:`closed_loop_spectral_abscissa` --
  constraints on the gear law and the regulator (feasible when >= 0, resp. < 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .gears import GearLaw, convexity

__all__ = ["SeedCost", "TABLE3_COST", "TABLE6_COST", "weighted_squared_error",
           "seed_cost_single", "seed_cost_two",
           "modal_ise", "peak_abs", "settling_time", "tip_angle", "joint_settling_time",
           "residual_peak", "deflection_margin", "ratio_margin", "convexity_margin",
           "closed_loop_spectral_abscissa"]


@dataclass(frozen=True)
class SeedCost:
    """Weights and targets of the seed's single-instant cost (Eq 33).

    Attributes
    ----------
    omega : float
        Overall scale Omega [1].
    w_angle : float
        Weight w (single beam) or w_1 (two beams) [1].
    w_rate : float
        Weight of the rate term: 1 - w (single) or w_2 (two beams) [1].
    angles : tuple of float
        Target joint angles at t_k [rad].
    rates : tuple of float
        Target joint rates at t_k [rad/s].
    t_k : float
        The instant [s].
    """

    omega: float
    w_angle: float
    w_rate: float
    angles: tuple
    rates: tuple
    t_k: float


TABLE3_COST = SeedCost(1e4, 0.55, 0.45, (0.18279,), (0.4529,), 0.6)
"""Table 3 (single beam): F(z0) = 42.6998 at the paper's starting state."""

TABLE6_COST = SeedCost(1e4, 0.55, 0.5, (0.18117, 0.090778), (0.19956, 0.20797), 0.64)
"""Table 6 (two beams), best reading: F(z0) = 21.772 in the paper."""


def weighted_squared_error(values, targets, weights, scale: float = 1.0) -> float:
    """``scale * sum_i weights_i (values_i - targets_i)^2``: the form of the seed's Eq 33.

    Parameters
    ----------
    values, targets, weights : array_like, shape (n,)
        Signals at the instant t_k, their targets and their weights.
    scale : float
        Overall scale (the seed's Omega).

    Examples
    --------
    >>> weighted_squared_error([1.0, 2.0], [0.0, 0.0], [0.5, 0.25], scale=2.0)
    3.0
    """
    e = np.asarray(values, dtype=float) - np.asarray(targets, dtype=float)
    return float(scale * np.sum(np.asarray(weights, dtype=float) * e * e))


def seed_cost_single(x_k, cost: SeedCost = TABLE3_COST) -> float:
    """Eq 33 for the single beam: ``Omega {w (th - th*)^2 + (1 - w)(thd - thd*)^2 + w sum q^2}``.

    Parameters
    ----------
    x_k : array_like, shape (2 + 2m,)
        State ``[theta, q_1..q_m, theta_dot, q_dot_1..q_dot_m]`` at t_k.
    cost : SeedCost
        Weights and targets (Table 3 by default).

    Returns
    -------
    float
        The cost [1].

    Examples
    --------
    >>> e_k = [0.18159, 0.050333, -0.0004777, -0.0000778, 0.53284, -0.01669, -0.00444, 0.00049]
    >>> round(seed_cost_single(e_k), 2)
    42.7
    """
    x = np.asarray(x_k, dtype=float)
    m = x.size // 2 - 1
    w = cost.w_angle
    values = np.concatenate(([x[0], x[1 + m]], x[1:1 + m]))  # theta, theta_dot, q_1..q_m
    targets = [cost.angles[0], cost.rates[0]] + [0.0] * m
    return weighted_squared_error(values, targets, [w, cost.w_rate] + [w] * m, cost.omega)


def seed_cost_two(x_k, cost: SeedCost = TABLE6_COST) -> float:
    """Eq 33 for the two beams (Table 6).

    Weights: w_1 on theta_1 and beam-1 modes, 1 - w_1 on theta_2 and beam-2 modes, w_2 and
    1 - w_2 on the two rates.

    Parameters
    ----------
    x_k : array_like, shape (12,)
        ``[th1, th2, q11, q12, q21, q22, th1d, th2d, ...]`` at t_k.
    cost : SeedCost
        Weights and targets (Table 6 by default).
    """
    x = np.asarray(x_k, dtype=float)
    w1, w2 = cost.w_angle, cost.w_rate
    values = np.concatenate((x[0:2], x[6:8], x[2:6]))  # angles, rates, q11 q12 q21 q22
    targets = [*cost.angles, *cost.rates, 0.0, 0.0, 0.0, 0.0]
    weights = [w1, 1 - w1, w2, 1 - w2, w1, w1, 1 - w1, 1 - w1]
    return weighted_squared_error(values, targets, weights, cost.omega)


def modal_ise(t, q) -> float:
    """Integral of the squared modal amplitudes, ``int sum_j q_j(t)^2 dt`` (trapezoidal) [m2 s].

    Parameters
    ----------
    t : array_like, shape (k,)
        Times [s].
    q : array_like, shape (m, k) or (k,)
        Modal coordinates [m].
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    return float(np.trapezoid(np.sum(q**2, axis=0), np.asarray(t, dtype=float)))


def peak_abs(values) -> float:
    """Largest absolute value of a signal (e.g. the peak tip deflection [m])."""
    return float(np.max(np.abs(np.asarray(values, dtype=float))))


def settling_time(t, values, target: float, band: float = 0.02) -> float:
    """First time after which ``|values - target| <= band * |target|`` for good [s].

    Returns ``inf`` when the signal is outside the band at the last sample.

    Examples
    --------
    >>> t = np.linspace(0, 5, 501)
    >>> round(settling_time(t, 1 - np.exp(-t), 1.0), 2)  # exp(-t) = 0.02 at t = 3.91
    3.92
    """
    t = np.asarray(t, dtype=float)
    outside = np.abs(np.asarray(values, dtype=float) - target) > band * abs(target)
    if outside[-1]:
        return float("inf")
    idx = np.flatnonzero(outside)
    return float(t[0] if idx.size == 0 else t[idx[-1] + 1])


def tip_angle(angle, deflection, length: float):
    """Angle of a beam's tip seen from its joint, ``theta + w(L) / L`` [rad].

    ``w(L) = -sum psi_n(L) q_n`` is the tip deflection in the rotating frame (all modes, the
    FMUs' ``tip_deflection`` output), positive in the sense of ``theta`` (the sign that
    gives the seed's ``-mu`` couplings, :mod:`slewgear.modes`); ``w(L) / L`` is the angle it
    adds to the joint's at small deflection, the regime the equations of motion hold in.

    Parameters
    ----------
    angle : array_like
        Joint angle theta [rad].
    deflection : array_like
        Tip deflection w(L) [m].
    length : float
        Beam length L [m].

    Examples
    --------
    >>> float(tip_angle(1.5, -0.05, 1.0))
    1.45
    """
    return np.asarray(angle, dtype=float) + np.asarray(deflection, dtype=float) / length


def joint_settling_time(t, angles, targets, band: float = 0.02) -> float:
    """The latest of the joints' :func:`settling_time` (``inf`` if one has not settled) [s].

    Parameters
    ----------
    t : array_like, shape (k,)
        Times [s].
    angles : sequence of array_like, shape (k,)
        One angle per joint (a joint angle, or a :func:`tip_angle`) [rad].
    targets : sequence of float
        The joints' targets [rad].
    band : float
        Relative band: settled within ``band * |target|`` of the target [1].
    """
    return max(settling_time(t, a, target, band) for a, target in zip(angles, targets,
                                                                        strict=True))


def residual_peak(t, values, after: float) -> float:
    """Largest ``|value|`` of any of the signals at or after time ``after``.

    The residual vibration of a slew: with ``values`` the tip deflections and ``after`` the
    time the joints have settled, what the structure still does once the joints are at their
    targets. ``after`` beyond the last sample gives the last sample's values.

    Parameters
    ----------
    t : array_like, shape (k,)
        Times [s].
    values : sequence of array_like, shape (k,)
        Signals (e.g. tip deflections [m]).
    after : float
        Start of the window [s].

    Examples
    --------
    >>> t = np.linspace(0.0, 4.0, 401)
    >>> round(residual_peak(t, [np.exp(-t), 0.1 * np.ones_like(t)], 2.0), 3)  # e^-2 at t = 2
    0.135
    """
    t = np.asarray(t, dtype=float)
    k = min(int(np.searchsorted(t, after, side="left")), t.size - 1)
    return max(peak_abs(np.asarray(v, dtype=float)[k:]) for v in values)


def deflection_margin(deflections, lengths, fraction: float) -> float:
    """``min_j (fraction * L_j - max |w_j(L)|)`` over the beams (feasible when >= 0) [m].

    The validity bound of the design study: the equations of motion keep the modal
    coordinates to first order (small deflection), so a design whose tip deflects by more
    than ``fraction`` of the beam's length is outside what they describe.

    Parameters
    ----------
    deflections : sequence of array_like
        Each beam's tip deflection over the run [m].
    lengths : sequence of float
        The beams' lengths [m].
    fraction : float
        Admissible tip deflection relative to the length [1].

    Examples
    --------
    >>> round(deflection_margin([[0.02, -0.08]], [1.0], 0.1), 12)
    0.02
    """
    return float(min(fraction * length - peak_abs(w)
                     for w, length in zip(deflections, lengths, strict=True)))


def ratio_margin(gear: GearLaw, minimum: float, samples: int = 2001) -> float:
    """``min N_g - minimum`` over the slew range (feasible when >= 0) [1]."""
    grid = np.linspace(0.0, gear.theta_max, samples)
    return float(np.min(gear.ratio(grid)) - minimum)


def convexity_margin(gear: GearLaw) -> float:
    """The smaller convexity margin of the two pitch curves (feasible when > 0) [1]."""
    return convexity(gear).margin


def closed_loop_spectral_abscissa(structure, gains, gears, motors=None,
                                  angles=(0.0,)) -> float:
    """Largest real part of the linearised closed-loop poles, worst over the given angles.

    The linearisation holds the gear ratio at its value at each angle (the pinned ideal drive
    ``tau = E/N_g`` when ``motors`` is None, else ``b = Kt/(Ra N)`` and the back-emf damping
    ``c`` and reflected inertia ``j`` of :mod:`slewgear.drive`).

    Parameters
    ----------
    structure : Structure
        Single beam or articulated beams.
    gains : array_like, shape (n_joints, n_states)
        Regulator gain in the paper's sign.
    gears : sequence of GearLaw
        One per joint.
    motors : sequence of MotorParams, optional
        One per joint; None for the ideal drive.
    angles : sequence of float
        Joint angles (applied to every joint) at which to linearise [rad].

    Returns
    -------
    float
        Stable when < 0 [1/s].
    """
    from .drive import linearized_drive_plant

    G = np.atleast_2d(np.asarray(gains, dtype=float))
    worst = -np.inf
    for angle in angles:
        A, B = linearized_drive_plant(structure, gears, motors, angle)
        poles = np.linalg.eigvals(A + B @ G)
        worst = max(worst, float(np.max(poles.real)))
    return worst
