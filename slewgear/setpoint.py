"""Set-point profiles for a slew: step, smooth ramps and input shapers (closed forms).

A set-point ``theta_ref(t)`` moves the joint from ``start`` to ``target`` beginning at ``t0``.
The base profile is one of:

``step`` (0)
    ``theta_ref`` jumps at ``t0``; its rate is 0 (the rate of a jump is an impulse, which no
    regulator can follow: the regulator sees the rate reference 0, as with a constant
    set-point).
``cycloidal`` (1)
    ``s(u) = u - sin(2 pi u) / (2 pi)`` with ``u = (t - t0)/T``: zero rate and acceleration at
    both ends.
``scurve`` (2)
    The 3-4-5 polynomial ``s(u) = 10 u**3 - 15 u**4 + 6 u**5``: zero rate and acceleration at
    both ends, jerk finite.

``theta_ref = start + (target - start) s(u)``, ``theta_ref_dot = (target - start) s'(u) / T``.

An input shaper convolves the base profile with a train of impulses tuned to a mode of
natural frequency ``omega`` [rad/s] and damping ratio ``zeta`` (Singer and Seering 1990), so
the residual vibration of that mode is zero (ZV) or zero with zero sensitivity to the
frequency (ZVD). With ``K = exp(-zeta pi / sqrt(1 - zeta**2))`` and the damped half period
``T_d/2 = pi / (omega sqrt(1 - zeta**2))``:

* ZV: amplitudes ``(1, K) / (1 + K)`` at ``(0, T_d/2)``;
* ZVD: amplitudes ``(1, 2K, K**2) / (1 + K)**2`` at ``(0, T_d/2, T_d)``.

A critically damped mode (``zeta = 1``) has no vibration to cancel: as ``zeta -> 1``, ``K -> 0``
and ``T_d -> inf``, every impulse but the first vanishes, and the shaper passes the profile
unchanged (one impulse of 1 at 0), which is what it is given at ``zeta = 1``.

The shaped set-point is ``sum_i A_i profile(t - t_i)``: every profile here is a closed form.

A regulator that reads its set-point from inputs (the Controller's ``reference_source = 1``)
follows a :class:`ReferenceSchedule`: per joint, its angle and rate inputs, each one output of
a profile (:class:`SetpointInput`) or a constant. The monolithic model
(:class:`slewgear.closed_loop.ClosedLoop`) evaluates it in its right-hand side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import ParameterError

__all__ = ["PROFILES", "SHAPERS", "SetpointProfile", "SetpointInput", "ReferenceSchedule",
           "shaper_impulses"]

PROFILES = {0: "step", 1: "cycloidal", 2: "scurve"}
"""The Setpoint FMU's ``profile`` parameter."""

SHAPERS = {0: "none", 1: "ZV", 2: "ZVD"}
"""The Setpoint FMU's ``shaper`` parameter."""


def shaper_impulses(kind: int, omega: float, zeta: float) -> tuple[np.ndarray, np.ndarray]:
    """Amplitudes and times of an input shaper.

    Parameters
    ----------
    kind : {0, 1, 2}
        :data:`SHAPERS`: none, ZV or ZVD.
    omega : float
        Natural frequency of the mode to cancel [rad/s] (> 0 unless ``kind == 0``).
    zeta : float
        Its damping ratio, in [0, 1] (1: the limit, no shaping; see the module notes).

    Returns
    -------
    amplitudes, times : ndarray
        Amplitudes (summing to 1) and delays [s] (the first 0).

    Raises
    ------
    ParameterError
        For an unknown kind, ``omega <= 0`` or ``zeta`` outside [0, 1].

    Examples
    --------
    >>> a, t = shaper_impulses(1, math.pi, 0.0)
    >>> [float(v) for v in a], [float(v) for v in t]
    ([0.5, 0.5], [0.0, 1.0])
    """
    if kind not in SHAPERS:
        raise ParameterError("shaper", "0 (none), 1 (ZV) or 2 (ZVD)", kind)
    if kind == 0:
        return np.array([1.0]), np.array([0.0])
    if not (math.isfinite(omega) and omega > 0):
        raise ParameterError("omega", "a natural frequency > 0 rad/s", omega)
    if not (math.isfinite(zeta) and 0.0 <= zeta <= 1.0):
        raise ParameterError("zeta", "a damping ratio in [0, 1]", zeta)
    if zeta == 1.0:  # the limit zeta -> 1: K -> 0, the later impulses vanish
        return np.array([1.0]), np.array([0.0])
    root = math.sqrt(1.0 - zeta * zeta)
    K = math.exp(-zeta * math.pi / root)
    half = math.pi / (omega * root)
    if kind == 1:
        return np.array([1.0, K]) / (1.0 + K), np.array([0.0, half])
    return np.array([1.0, 2.0 * K, K * K]) / (1.0 + K) ** 2, np.array([0.0, half, 2.0 * half])


def _ramp(kind: int, c, sin, cos):
    """``s`` and ``ds/du`` of ramp ``kind`` (1 or 2) at ``c`` in [0, 1].

    ``sin`` and ``cos`` are numpy's for arrays, :mod:`math`'s for one float.
    """
    if kind == 1:
        return c - sin(2.0 * math.pi * c) / (2.0 * math.pi), 1.0 - cos(2.0 * math.pi * c)
    return c**3 * (10.0 - 15.0 * c + 6.0 * c * c), 30.0 * c * c * (1.0 - c) ** 2


def _base(kind: int, u):
    """``s(u)`` and ``ds/du`` of a base profile, u clipped to [0, 1] (step: s = 1 for u >= 0)."""
    u = np.asarray(u, dtype=float)
    if kind == 0:
        return np.where(u >= 0.0, 1.0, 0.0), np.zeros_like(u)
    s, ds = _ramp(kind, np.clip(u, 0.0, 1.0), np.sin, np.cos)
    return s, np.where((u > 0.0) & (u < 1.0), ds, 0.0)


def _base_scalar(kind: int, u: float) -> tuple[float, float]:
    """:func:`_base` at one point in plain floats (a right-hand side's set-point per call)."""
    if kind == 0:
        return (1.0 if u >= 0.0 else 0.0), 0.0
    s, ds = _ramp(kind, min(max(u, 0.0), 1.0), math.sin, math.cos)
    return s, (ds if 0.0 < u < 1.0 else 0.0)


@dataclass(frozen=True)
class SetpointProfile:
    """A (shaped) set-point profile from ``start`` to ``target``.

    Parameters
    ----------
    profile : {0, 1, 2}
        :data:`PROFILES`: step, cycloidal or 3-4-5 s-curve.
    start, target : float
        Angles before and after the move [rad].
    t0 : float
        Start of the move [s].
    duration : float
        Ramp duration T [s] (> 0 for the ramps; ignored by the step).
    shaper : {0, 1, 2}
        :data:`SHAPERS`.
    omega, zeta : float
        Mode the shaper cancels: natural frequency [rad/s], damping ratio.

    Raises
    ------
    ParameterError
        Naming the parameter that is impossible.

    Examples
    --------
    >>> p = SetpointProfile(profile=1, start=0.0, target=1.0, duration=2.0)
    >>> [round(float(v), 12) for v in p.evaluate(1.0)]
    [0.5, 1.0]
    """

    profile: int = 0
    start: float = 0.0
    target: float = math.pi / 2
    t0: float = 0.0
    duration: float = 1.0
    shaper: int = 0
    omega: float = 1.0
    zeta: float = 0.0

    def __post_init__(self):
        if self.profile not in PROFILES:
            raise ParameterError("profile", "0 (step), 1 (cycloidal) or 2 (scurve)", self.profile)
        for name in ("start", "target", "t0"):
            if not math.isfinite(getattr(self, name)):
                raise ParameterError(name, "a finite value", getattr(self, name))
        if self.profile != 0 and not (math.isfinite(self.duration) and self.duration > 0):
            raise ParameterError("T", "a ramp duration > 0 s", self.duration)
        amplitudes, times = shaper_impulses(self.shaper, self.omega, self.zeta)
        object.__setattr__(self, "_impulses", (amplitudes, times))
        object.__setattr__(self, "_pairs", tuple(zip(amplitudes.tolist(), times.tolist(),
                                                     strict=True)))

    @property
    def impulses(self) -> tuple[np.ndarray, np.ndarray]:
        """The shaper's amplitudes and delays [s] (one impulse of 1 at 0 without a shaper)."""
        return self._impulses

    @property
    def end_time(self) -> float:
        """When the set-point reaches ``target`` for good [s]."""
        length = 0.0 if self.profile == 0 else self.duration
        return self.t0 + float(self.impulses[1][-1]) + length

    def evaluate(self, t) -> tuple:
        """``(theta_ref, theta_ref_dot)`` at ``t`` [rad, rad/s] (float or array)."""
        T = 1.0 if self.profile == 0 else self.duration
        span = self.target - self.start
        if isinstance(t, float | int):  # one instant (a right-hand side): plain floats
            theta = rate = 0.0
            for a, d in self._pairs:
                s, ds = _base_scalar(self.profile, (t - self.t0 - d) / T)
                theta += a * s
                rate += a * ds
            return self.start + span * theta, span * rate / T
        t = np.asarray(t, dtype=float)
        theta = np.zeros_like(t)
        rate = np.zeros_like(t)
        for a, d in zip(*self.impulses, strict=True):
            s, ds = _base(self.profile, (t - self.t0 - d) / T)
            theta = theta + a * s
            rate = rate + a * ds
        return (self.start + span * theta)[()], (span * rate / T)[()]


OUTPUTS = ("theta_ref", "theta_ref_dot")
"""The Setpoint FMU's outputs: the set-point angle [rad] and its rate [rad/s]."""


@dataclass(frozen=True)
class SetpointInput:
    """One set-point input of a regulator: an output of a profile, or a constant.

    Parameters
    ----------
    profile : SetpointProfile or None
        The profile whose output feeds the input; None for an unconnected input.
    output : {"theta_ref", "theta_ref_dot"}
        Which output of the profile (:data:`OUTPUTS`).
    value : float
        The input's value when ``profile`` is None.

    Examples
    --------
    >>> rate = SetpointInput(SetpointProfile(profile=1, target=1.0, duration=2.0),
    ...                      "theta_ref_dot")
    >>> round(float(rate(1.0)), 12), float(SetpointInput(value=0.3)(5.0))
    (1.0, 0.3)
    """

    profile: SetpointProfile | None = None
    output: str = "theta_ref"
    value: float = 0.0

    def __post_init__(self):
        if self.output not in OUTPUTS:
            raise ValueError(f"output: expected one of {OUTPUTS} but found {self.output!r}")

    def __call__(self, t):
        """The input's value at ``t`` [s] (float or array)."""
        if self.profile is None:
            return (np.zeros_like(np.asarray(t, dtype=float)) + float(self.value))[()]
        return self.profile.evaluate(t)[OUTPUTS.index(self.output)]


@dataclass(frozen=True)
class ReferenceSchedule:
    """The set-point a regulator reads from its inputs, per joint: angle and rate.

    Parameters
    ----------
    angles, rates : tuple of SetpointInput
        One per joint, in joint order: the inputs ``theta_ref_in`` and ``theta_ref_dot_in``.
    t0 : float
        The time on the profiles' clock at the model's ``t = 0`` [s] (a scenario's start:
        the monolithic model integrates from 0).
    """

    angles: tuple
    rates: tuple
    t0: float = 0.0

    def __post_init__(self):
        if len(self.angles) != len(self.rates):
            raise ValueError(f"rates: expected one per joint ({len(self.angles)}) but found "
                             f"{len(self.rates)}")

    def at(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Set-point angles and rates at the model's ``t``: (n_joints,) or (n_joints, k)."""
        clock = np.asarray(t, dtype=float) + self.t0
        return (np.array([np.asarray(a(clock), dtype=float) for a in self.angles]),
                np.array([np.asarray(r(clock), dtype=float) for r in self.rates]))
