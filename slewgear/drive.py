"""DC motor + step-down box + noncircular gear pair driving one joint (seed Eqs 4-8, 14, 23).

With ``N = N_g(theta) * Np`` the overall output/input speed ratio and
``dN_g/dt = (dN_g/dtheta) * theta_dot``, the generalised torque on the driven angle is::

    tau = b*E - c*theta_dot - j*theta_ddot
    b = Kt / (Ra * N)
    c = (Kt*Kb/Ra + Cv - Im * (dN_g/dt) / N_g) / N**2
    j = Im / N**2

Armature inductance is neglected (as the seed does), so the drive has no state of its own: motor
angle and speed follow from the joint angle through the gear law. For co-simulation the
acceleration term is *not* an output: :func:`drive_output` returns ``tau_drive = b*E - c*theta_dot``
and the reflected inertia ``j`` separately, and the structure adds ``j`` to its joint inertia.
That split keeps every output free of an input's derivative (no algebraic loop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .gears import GearLaw
from .params import MotorParams

__all__ = ["DriveOutput", "drive_coefficients", "drive_torque", "drive_output", "delivered_torque",
           "linearized_drive_plant"]


@dataclass(frozen=True)
class DriveOutput:
    """Everything the drive delivers at one instant (floats or equally shaped arrays).

    Attributes
    ----------
    torque : float or ndarray
        ``b*E - c*theta_dot``, the drive torque on the joint without the inertia term [N.m].
    reflected_inertia : float or ndarray
        ``j = Im/N**2``, rotor inertia seen at the joint [kg.m2].
    ratio : float or ndarray
        Noncircular gear ratio N_g [1].
    ratio_rate : float or ndarray
        dN_g/dt [1/s].
    b : float or ndarray
        Voltage-to-torque gain Kt/(Ra N) [N.m/V].
    c : float or ndarray
        Speed-to-torque (damping) coefficient [N.m.s/rad].
    theta1 : float or ndarray
        Input (driver) cylinder angle [rad].
    r1, r2 : float or ndarray
        Pitch radii of driver and driven cylinder at the contact [m].
    motor_angle : float or ndarray
        Motor shaft angle theta1/Np [rad].
    motor_speed : float or ndarray
        Motor shaft speed theta_dot/N [rad/s].
    current : float or ndarray
        Armature current (E - Kb * motor_speed)/Ra [A].
    """

    torque: np.ndarray
    reflected_inertia: np.ndarray
    ratio: np.ndarray
    ratio_rate: np.ndarray
    b: np.ndarray
    c: np.ndarray
    theta1: np.ndarray
    r1: np.ndarray
    r2: np.ndarray
    motor_angle: np.ndarray
    motor_speed: np.ndarray
    current: np.ndarray


def drive_coefficients(motor: MotorParams, ratio, ratio_slope, theta_dot):
    """Coefficients ``(b, c, j)`` of ``tau = b*E - c*theta_dot - j*theta_ddot``.

    Parameters
    ----------
    motor : MotorParams
        Motor and step-down box.
    ratio : float or ndarray
        Noncircular gear ratio N_g at the joint angle [1].
    ratio_slope : float or ndarray
        dN_g/dtheta at the joint angle [1/rad].
    theta_dot : float or ndarray
        Joint rate [rad/s].

    Returns
    -------
    b : float or ndarray
        ``Kt/(Ra N)`` [N.m/V].
    c : float or ndarray
        ``(Kt Kb/Ra + Cv - Im (dN_g/dt)/N_g)/N**2`` [N.m.s/rad].
    j : float or ndarray
        ``Im/N**2`` [kg.m2].
    """
    n = ratio * motor.step_down
    b = motor.Kt / (motor.Ra * n)
    c = (motor.Kt * motor.Kb / motor.Ra + motor.Cv
         - motor.Im * ratio_slope * theta_dot / ratio) / n**2
    return b, c, motor.Im / n**2


def drive_torque(motor: MotorParams, gear: GearLaw, voltage: float, theta: float,
                 theta_dot: float) -> tuple[float, float]:
    """Scalar fast path: ``(b*E - c*theta_dot, j)`` for one joint at one instant.

    This is what a right-hand side evaluates many times; :func:`drive_output` gives the same
    torque together with every kinematic output.

    Returns
    -------
    torque : float
        Drive torque without the inertia term [N.m].
    reflected_inertia : float
        ``Im/N**2`` [kg.m2].
    """
    ratio, slope = gear.ratio_and_slope(theta)
    b, c, j = drive_coefficients(motor, ratio, slope, theta_dot)
    return b * voltage - c * theta_dot, j


def drive_output(motor: MotorParams, gear: GearLaw, voltage, theta, theta_dot) -> DriveOutput:
    """Evaluate the drive for an armature voltage and the joint's angle and rate.

    Parameters
    ----------
    motor : MotorParams
        Motor and step-down box.
    gear : GearLaw
        Noncircular gear pair; its driven cylinder carries the joint.
    voltage : float or array_like
        Armature voltage E [V] (the regulator's command).
    theta : float or array_like
        Joint (driven cylinder) angle [rad].
    theta_dot : float or array_like
        Joint rate [rad/s].

    Returns
    -------
    DriveOutput
        Torque without the inertia term, reflected inertia and the kinematic outputs.

    Examples
    --------
    >>> from slewgear.gears import CircularGear
    >>> out = drive_output(MotorParams().ideal(), CircularGear(), 1.0, 0.0, 0.0)
    >>> round(float(out.torque), 12)
    1.0
    """
    E = np.asarray(voltage, dtype=float)
    theta = np.asarray(theta, dtype=float)
    theta_dot = np.asarray(theta_dot, dtype=float)
    n_g = gear.ratio(theta)
    slope = gear.ratio_derivative(theta)
    b, c, j = drive_coefficients(motor, n_g, slope, theta_dot)
    n = n_g * motor.step_down
    theta1 = gear.input_angle(theta)
    r1, r2 = gear.pitch_radii(theta)
    motor_speed = theta_dot / n
    return DriveOutput(
        torque=b * E - c * theta_dot,
        reflected_inertia=j,
        ratio=n_g,
        ratio_rate=slope * theta_dot,
        b=b,
        c=c,
        theta1=theta1,
        r1=np.asarray(r1),
        r2=np.asarray(r2),
        motor_angle=theta1 / motor.step_down,
        motor_speed=motor_speed,
        current=(E - motor.Kb * motor_speed) / motor.Ra,
    )


def delivered_torque(out: DriveOutput, theta_ddot):
    """Full torque on the joint, ``tau_drive - j*theta_ddot`` [N.m], given the acceleration."""
    return out.torque - out.reflected_inertia * np.asarray(theta_ddot, dtype=float)


def linearized_drive_plant(structure, gears, motors=None, angle: float = 0.0):
    """The structure's linear model driven through its drives, the commands ``E`` as inputs.

    The gear ratio is held at its value at ``angle`` on every joint; each drive then adds its
    reflected inertia ``j`` to the joint, damps the joint rate by ``c`` (back-emf and drag) and
    turns the command into the torque ``b*E`` (:func:`drive_coefficients`). With ``motors``
    None the drive is the pinned ideal one, ``tau = E/N_g`` (no inertia, no damping).

    Parameters
    ----------
    structure : Structure
        :class:`~slewgear.beam.SingleBeam` or :class:`~slewgear.articulated.ArticulatedBeams`
        (its :meth:`linearized` model, seed Section 3.4).
    gears : sequence of GearLaw
        One per joint.
    motors : sequence of MotorParams, optional
        One per joint; None for the ideal drive.
    angle : float
        Joint angle (on every joint) at which the gear ratio is held [rad].

    Returns
    -------
    A : ndarray, shape (n_states, n_states)
        State matrix with the drives' inertia and damping [1/s, 1/s2].
    B : ndarray, shape (n_states, n_joints)
        Input matrix, one column per command [1/(V.s2) for a DC drive].
    """
    nj, n = structure.n_joints, structure.n_dof
    if len(gears) != nj or (motors is not None and len(motors) != nj):
        raise ValueError(f"expected one gear (and motor) per joint ({nj}) but found "
                         f"{len(gears)} gears" + ("" if motors is None else
                                                  f" and {len(motors)} motors"))
    b, c, j = np.empty(nj), np.zeros(nj), np.zeros(nj)
    for k in range(nj):
        ratio, slope = gears[k].ratio_and_slope(angle)
        if motors is None:
            b[k] = 1.0 / ratio
        else:
            b[k], c[k], j[k] = drive_coefficients(motors[k], ratio, slope, 0.0)
    A, B = structure.linearized(j)
    A = A.copy()
    A[n:, n:n + nj] -= B[n:, :] * c  # the damping acts on the joint rates
    return A, B * b
