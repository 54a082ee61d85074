"""Band-wrapped noncircular gear pairs (seed Section 3.1 and Appendix I).

A gear law gives the ratio ``N_g(theta2) = theta2_dot / theta1_dot = r1 / r2`` (output over input
speed) over the slew range ``theta2 in [0, theta_max]``. Outside that range the ratio is held at
the nearest end and its derivative is zero (pinned). From the law follow, with centre distance
``C``:

* pitch radii ``r1 = C*N_g/(1+N_g)`` (driver) and ``r2 = C/(1+N_g)`` (driven);
* the input angle ``theta1(theta2) = integral of dtheta/N_g``;
* the two pitch curves, each the polar curve of its cylinder's contact radius against *that
  cylinder's own* rotation angle (theta1 for the driver, theta2 for the driven);
* their convexity, judged by the sign of the polar curvature numerator
  ``r**2 + 2 r'**2 - r r''`` along each curve (see :func:`convexity`).

Four laws are provided: :class:`CircularGear` (1:1), :class:`HyperbolicGear` (the seed's
``c2/(c1 + theta2)``, closed-form input angle), :class:`TabulatedGear` (any law given by points,
cubic-spline interpolated) and :class:`CallableGear` (any law given as a function); the last two
get the input angle by quadrature.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from .params import ParameterError

__all__ = [
    "GearLaw",
    "CircularGear",
    "HyperbolicGear",
    "TabulatedGear",
    "CallableGear",
    "FreeformGear",
    "knot_angles",
    "sampled_knots",
    "FREEFORM_LAW",
    "MAX_KNOTS",
    "ConvexityReport",
    "CurveConvexity",
    "convexity",
    "pitch_radii",
    "pitch_curves",
    "wrap_length",
    "gear_from_parameters",
    "GEAR_LAWS",
    "SLEW_RANGE",
    "DEFAULT_CENTRE_DISTANCE",
    "DEFAULT_MIN_RATIO",
]

SLEW_RANGE = math.pi / 2
"""Pinned slew range of the driven cylinder [rad]: the pitch curves exist on [0, pi/2]."""

DEFAULT_CENTRE_DISTANCE = 0.10
"""Pinned centre distance C [m] (the seed prints "10" without a legible unit)."""

DEFAULT_MIN_RATIO = 0.1
"""The seed's lower bound on the gear ratio over the slew range [1]."""

_PANELS = 64
_GAUSS_ORDER = 10
_GL_X, _GL_W = np.polynomial.legendre.leggauss(_GAUSS_ORDER)


class GearLaw:
    """Base class of a gear-ratio law ``N_g(theta2)`` over ``[0, theta_max]``.

    Subclasses implement :meth:`_ratio`, :meth:`_d_ratio` and :meth:`_d2_ratio` for
    ``theta2`` inside the range; this class clamps, synthesises and validates.

    Parameters
    ----------
    centre_distance : float
        Centre distance C between the cylinder axes [m].
    theta_max : float
        End of the slew range of the driven cylinder [rad].
    min_ratio : float
        Smallest admissible ratio anywhere in the range [1]; a law below it is refused.
    """

    def __init__(
        self,
        centre_distance: float = DEFAULT_CENTRE_DISTANCE,
        theta_max: float = SLEW_RANGE,
        min_ratio: float = DEFAULT_MIN_RATIO,
    ):
        if not (math.isfinite(centre_distance) and centre_distance > 0):
            raise ParameterError("C", "a centre distance > 0 m", centre_distance)
        if not (math.isfinite(theta_max) and theta_max > 0):
            raise ParameterError("theta_max", "a slew range > 0 rad", theta_max)
        if not (math.isfinite(min_ratio) and min_ratio > 0):
            raise ParameterError("min_ratio", "a minimum gear ratio > 0", min_ratio)
        self.centre_distance = float(centre_distance)
        self.theta_max = float(theta_max)
        self.min_ratio = float(min_ratio)

    # -- to implement ---------------------------------------------------------------------
    def _ratio(self, theta):
        raise NotImplementedError

    def _d_ratio(self, theta):
        raise NotImplementedError

    def _d2_ratio(self, theta):
        raise NotImplementedError

    def _input_angle(self, theta) -> np.ndarray:
        """Input angle for theta inside the range, by composite Gauss-Legendre quadrature.

        The integrand 1/N_g is integrated over panels whose edges are a fixed grid of
        ``_PANELS`` panels on the slew range merged with the law's breakpoints (spline knots)
        and the requested angles, with a
        ``_GAUSS_ORDER``-point rule per panel, then summed cumulatively: exact to rounding for
        polynomial 1/N_g up to degree 2*order - 1 and for smooth laws far below 1e-12.
        Subclasses with a closed form override it.
        """
        theta = np.asarray(theta, dtype=float)
        flat = theta.ravel()
        grid = np.union1d(np.linspace(0.0, self.theta_max, _PANELS + 1), self._breakpoints())
        edges = np.union1d(grid, flat)
        a, b = edges[:-1], edges[1:]
        half = 0.5 * (b - a)
        nodes = (0.5 * (a + b))[:, None] + half[:, None] * _GL_X[None, :]
        panel = half * ((1.0 / self._ratio(nodes)) @ _GL_W)
        cumulative = np.concatenate([[0.0], np.cumsum(panel)])
        return cumulative[np.searchsorted(edges, flat)].reshape(theta.shape)

    def _breakpoints(self) -> np.ndarray:
        """Angles where the law is not smooth (panel edges for the quadrature)."""
        return np.empty(0)

    # -- public, range-aware ----------------------------------------------------------------
    def _clamp(self, theta2):
        return np.clip(np.asarray(theta2, dtype=float), 0.0, self.theta_max)

    def _inside(self, theta2):
        t = np.asarray(theta2, dtype=float)
        return (t >= 0.0) & (t <= self.theta_max)

    def ratio(self, theta2):
        """Gear ratio N_g = theta2_dot/theta1_dot at driven angle theta2 [1].

        Parameters
        ----------
        theta2 : float or array_like
            Driven-cylinder (beam root) angle [rad]; clamped to the slew range.
        """
        return self._ratio(self._clamp(theta2))

    def ratio_derivative(self, theta2):
        """dN_g/dtheta2 [1/rad]; zero outside the slew range (pinned)."""
        return np.where(self._inside(theta2), self._d_ratio(self._clamp(theta2)), 0.0)

    def ratio_second_derivative(self, theta2):
        """d2N_g/dtheta2**2 [1/rad**2]; zero outside the slew range."""
        return np.where(self._inside(theta2), self._d2_ratio(self._clamp(theta2)), 0.0)

    def ratio_and_slope(self, theta2: float) -> tuple[float, float]:
        """Scalar ``(N_g, dN_g/dtheta2)`` at one angle, with the range rule applied (fast path)."""
        theta2 = float(theta2)
        if theta2 < 0.0:
            return float(self._ratio(0.0)), 0.0
        if theta2 > self.theta_max:
            return float(self._ratio(self.theta_max)), 0.0
        return float(self._ratio(theta2)), float(self._d_ratio(theta2))

    def input_angle(self, theta2):
        """Driver angle theta1(theta2) = integral_0^theta2 dtheta / N_g [rad].

        Outside the slew range the ratio is held at the end value, so theta1 continues linearly.
        """
        t = np.asarray(theta2, dtype=float)
        tc = self._clamp(t)
        inside = self._input_angle(tc).reshape(np.shape(tc))
        return inside + (t - tc) / self._ratio(tc)

    def pitch_radii(self, theta2):
        """Pitch radii ``(r1, r2)`` of driver and driven cylinder at theta2 [m]; r1 + r2 = C."""
        return pitch_radii(self.ratio(theta2), self.centre_distance)

    def validate(self) -> None:
        """Refuse an impossible law.

        Raises
        ------
        ParameterError
            If N_g is singular, non-finite, non-positive, or below ``min_ratio`` anywhere in the
            slew range; the message names the law's parameter and where it fails.
        """
        grid = np.linspace(0.0, self.theta_max, 2001)
        with np.errstate(all="ignore"):
            values = self._ratio(grid)
        bad = ~np.isfinite(values)
        if bad.any():
            raise ParameterError(self._law_name(), "a gear ratio finite over the slew range "
                                 f"(singular near theta2 = {grid[bad][0]:.6g} rad)",
                                 self._law_value())
        k = int(np.argmin(values))
        if values[k] <= 0:
            raise ParameterError(self._law_name(), "a positive gear ratio over the slew range "
                                 f"(N_g = {values[k]:.6g} at theta2 = {grid[k]:.6g} rad)",
                                 self._law_value())
        if values[k] < self.min_ratio:
            raise ParameterError(self._law_name(), f"N_g >= min_ratio = {self.min_ratio:g} over "
                                 f"the slew range (N_g = {values[k]:.6g} at theta2 = "
                                 f"{grid[k]:.6g} rad)", self._law_value())

    def _law_name(self) -> str:
        return "gear law"

    def _law_value(self):
        return repr(self)


class CircularGear(GearLaw):
    """The 1:1 circular pair: N_g = 1, r1 = r2 = C/2.

    Examples
    --------
    >>> CircularGear().pitch_radii(0.3)
    (0.05, 0.05)
    """

    def __init__(self, centre_distance=DEFAULT_CENTRE_DISTANCE, theta_max=SLEW_RANGE,
                 min_ratio=DEFAULT_MIN_RATIO):
        super().__init__(centre_distance, theta_max, min_ratio)
        self.validate()

    def _ratio(self, theta):
        return np.ones_like(np.asarray(theta, dtype=float))[()]

    def _d_ratio(self, theta):
        return np.zeros_like(np.asarray(theta, dtype=float))[()]

    _d2_ratio = _d_ratio

    def _input_angle(self, theta):
        return np.asarray(theta, dtype=float)

    def ratio_and_slope(self, theta2):  # noqa: D102 - constant ratio
        return 1.0, 0.0

    def pitch_radii(self, theta2):  # noqa: D102 - exact halves
        half = 0.5 * self.centre_distance
        return (half, half) if np.ndim(theta2) == 0 else (
            np.full(np.shape(theta2), half), np.full(np.shape(theta2), half))

    def _law_name(self) -> str:
        return "circular"

    def __repr__(self):
        return f"CircularGear(C={self.centre_distance!r})"


class HyperbolicGear(GearLaw):
    """The seed's hyperbolic law N_g(theta2) = c2 / (c1 + theta2) (Eq 1).

    Parameters
    ----------
    c1 : float
        Offset of the hyperbola [rad]; the law is singular where c1 + theta2 = 0.
    c2 : float
        Scale of the hyperbola [rad].
    centre_distance, theta_max, min_ratio
        See :class:`GearLaw`.

    Raises
    ------
    ParameterError
        If the law is singular, non-positive or below ``min_ratio`` on the slew range.

    Examples
    --------
    >>> g = HyperbolicGear(0.153083, 1.81478)
    >>> round(float(g.ratio(0.0)), 4)
    11.8549
    """

    def __init__(self, c1: float, c2: float, centre_distance=DEFAULT_CENTRE_DISTANCE,
                 theta_max=SLEW_RANGE, min_ratio=DEFAULT_MIN_RATIO):
        super().__init__(centre_distance, theta_max, min_ratio)
        for name, value in (("c1", c1), ("c2", c2)):
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise ParameterError(name, "a finite number [rad]", value)
        self.c1 = float(c1)
        self.c2 = float(c2)
        if -self.theta_max <= self.c1 <= 0.0:
            raise ParameterError("c1", "c1 > 0 or c1 < -theta_max so that c1 + theta2 != 0 on "
                                 f"[0, {self.theta_max:.6g}] rad", c1)
        self.validate()

    def _ratio(self, theta):
        return self.c2 / (self.c1 + theta)

    def _d_ratio(self, theta):
        return -self.c2 / (self.c1 + theta) ** 2

    def _d2_ratio(self, theta):
        return 2.0 * self.c2 / (self.c1 + theta) ** 3

    def _input_angle(self, theta):
        theta = np.asarray(theta, dtype=float)
        return (self.c1 * theta + 0.5 * theta**2) / self.c2

    def ratio_and_slope(self, theta2):  # noqa: D102 - closed form of the base rule
        t = min(max(float(theta2), 0.0), self.theta_max)
        d = self.c1 + t
        inside = 0.0 <= theta2 <= self.theta_max
        return self.c2 / d, (-self.c2 / (d * d) if inside else 0.0)

    def _law_name(self) -> str:
        return "c1, c2"

    def _law_value(self):
        return (self.c1, self.c2)

    def __repr__(self):
        return f"HyperbolicGear(c1={self.c1!r}, c2={self.c2!r}, C={self.centre_distance!r})"


GEAR_LAWS = {0: "circular", 1: "hyperbolic"}
"""The MotorGear FMU's ``gear_law`` parameter: 0 circular 1:1, 1 hyperbolic ``c2/(c1 + theta2)``."""


def gear_from_parameters(gear_law: int, c1: float = 0.0, c2: float = 1.0,
                         C: float = DEFAULT_CENTRE_DISTANCE, theta_max: float = SLEW_RANGE,
                         min_ratio: float = DEFAULT_MIN_RATIO, knots=None) -> GearLaw:
    """The gear law named by MotorGear's parameters (``gear_law``, ``c1``, ``c2``, ...).

    The one place that turns those parameters into a law: the FMU's component, the monolithic
    reference and ``orchestrate gear`` all build their gears here.

    Parameters
    ----------
    gear_law : {0, 1, 2}
        :data:`GEAR_LAWS`, or :data:`FREEFORM_LAW` (2) with ``knots``.
    c1, c2 : float
        Hyperbolic offset and scale [rad] (ignored by the other laws).
    C, theta_max, min_ratio : float
        Centre distance [m], end of the slew range [rad], smallest admissible ratio.
    knots : sequence of float, optional
        Ratios of the free-form law at equally spaced knots (:class:`FreeformGear`).

    Raises
    ------
    ParameterError
        For an unknown ``gear_law`` or an impossible law (naming the parameter).

    Examples
    --------
    >>> bool(gear_from_parameters(1, 0.14, 1.81692).ratio(0.0) > 10)
    True
    """
    if gear_law == 0:
        return CircularGear(C, theta_max, min_ratio)
    if gear_law == 1:
        return HyperbolicGear(c1, c2, C, theta_max, min_ratio)
    if gear_law == FREEFORM_LAW and knots is not None:
        return FreeformGear(knots, C, theta_max, min_ratio)
    raise ParameterError("gear_law", "0 (circular), 1 (hyperbolic) or 2 (free-form, with "
                         "knots)", gear_law)


FREEFORM_LAW = 2
"""MotorGear's ``gear_law`` of the free-form law :class:`FreeformGear` (knots ``knot[k]``).
Not in :data:`GEAR_LAWS`, whose two laws ``orchestrate gear --scenario`` reads."""

MAX_KNOTS = 8
"""Most knots of a :class:`FreeformGear` (MotorGear has ``knot[1]`` .. ``knot[MAX_KNOTS]``)."""


def knot_angles(n_knots: int, theta_max: float) -> np.ndarray:
    """The angles [rad] of a :class:`FreeformGear`'s knots: ``n_knots`` equally spaced angles.

    The first knot is at 0 and the last at ``theta_max``, so ``n_knots - 1`` equal steps
    span the slew range.

    Parameters
    ----------
    n_knots : int
        The number of knots.
    theta_max : float
        The law's slew range [rad].

    Returns
    -------
    numpy.ndarray
        ``theta_k = k theta_max / (n_knots - 1)``, k = 0 .. n_knots - 1.
    """
    return np.linspace(0.0, float(theta_max), int(n_knots))


def sampled_knots(gear: GearLaw, n_knots: int, theta_max: float | None = None) -> np.ndarray:
    """The knots of the free-form law through ``gear``'s ratio at ``n_knots`` equal angles.

    :class:`FreeformGear` puts its knots at :func:`knot_angles`; these are
    ``gear``'s ratios there, so ``FreeformGear(sampled_knots(gear, n))`` is ``gear`` at its
    knots and PCHIP between them (the free-form family's nearest design to a law of another
    family, for example a hyperbolic one, to start a search from).

    Parameters
    ----------
    gear : GearLaw
        Any law.
    n_knots : int
        2 to :data:`MAX_KNOTS`.
    theta_max : float, optional
        The free-form law's slew range [rad] (default: ``gear``'s). Beyond ``gear``'s range
        its ratio is held (the range rule of :class:`GearLaw`).

    Returns
    -------
    numpy.ndarray
        ``n_knots`` ratios, monotone when ``gear`` is.

    Examples
    --------
    >>> g = HyperbolicGear(0.14, 1.81692)
    >>> k = sampled_knots(g, 4)
    >>> bool(abs(k[0] - 1.81692 / 0.14) < 1e-9 and abs(k[3] - g.ratio(SLEW_RANGE)) < 1e-12)
    True
    """
    if not 2 <= int(n_knots) <= MAX_KNOTS or int(n_knots) != n_knots:
        raise ParameterError("n_knots", f"2 to {MAX_KNOTS} knots", n_knots)
    end = gear.theta_max if theta_max is None else float(theta_max)
    return np.asarray(gear.ratio(knot_angles(n_knots, end)), dtype=float)


class FreeformGear(GearLaw):
    """A free-form monotone law: N_g(theta2) by PCHIP through log-ratios at equally spaced knots.

    ``log N_g`` is interpolated by a piecewise cubic Hermite polynomial
    (:class:`scipy.interpolate.PchipInterpolator`) through ``(theta_k, log knots[k])`` with
    ``theta_k = k theta_max / (K - 1)``: PCHIP keeps monotone data monotone and never
    overshoots, so N_g is monotone and lies between the smallest and largest knot. It is C1 (its
    second derivative jumps at the knots, which :func:`convexity` samples as it is).

    Parameters
    ----------
    knots : sequence of float
        K ratios, 2 <= K <= :data:`MAX_KNOTS`, positive and monotone (non-increasing or
        non-decreasing), each >= ``min_ratio``.
    centre_distance, theta_max, min_ratio
        See :class:`GearLaw`.

    Raises
    ------
    ParameterError
        Naming the knot that is not finite, not positive, below ``min_ratio`` or breaks the
        monotonicity.

    Examples
    --------
    >>> g = FreeformGear([4.0, 2.0, 1.0])
    >>> round(float(g.ratio(SLEW_RANGE / 2)), 12)
    2.0
    """

    def __init__(self, knots, centre_distance=DEFAULT_CENTRE_DISTANCE, theta_max=SLEW_RANGE,
                 min_ratio=DEFAULT_MIN_RATIO):
        super().__init__(centre_distance, theta_max, min_ratio)
        values = np.asarray(knots, dtype=float).ravel()
        if not 2 <= values.size <= MAX_KNOTS:
            raise ParameterError("n_knots", f"2 to {MAX_KNOTS} knots", values.size)
        for k, v in enumerate(values, start=1):
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"knot[{k}]", "a finite gear ratio > 0", float(v))
            if v < self.min_ratio:
                raise ParameterError(f"knot[{k}]", f"a gear ratio >= min_ratio = "
                                     f"{self.min_ratio:g}", float(v))
        steps = np.diff(values)
        if (steps > 0).any() and (steps < 0).any():
            k = int(np.flatnonzero(np.sign(steps) != np.sign(steps[steps != 0][0]))[0]) + 2
            raise ParameterError(f"knot[{k}]", "monotone knots (all non-increasing or all "
                                 "non-decreasing)", float(values[k - 1]))
        self.knots = values
        self.angles = knot_angles(values.size, self.theta_max)
        from scipy.interpolate import PchipInterpolator  # imported by the laws that use it

        self._log = PchipInterpolator(self.angles, np.log(values))
        self._d1 = self._log.derivative(1)
        self._d2 = self._log.derivative(2)
        # the pieces of log N_g as Python floats, for the scalar fast path
        self._piece_x = self._log.x.tolist()
        self._piece_c = self._log.c.T.tolist()
        self.validate()

    def ratio_and_slope(self, theta2: float) -> tuple[float, float]:
        """Scalar ``(N_g, dN_g/dtheta2)`` at one angle, with the range rule applied (fast path).

        The PCHIP piece at ``theta2`` by Horner's rule on the spline's own coefficients: the
        same polynomial the vectorised :meth:`ratio` evaluates, at about a tenth of the cost of
        a scipy call for one point (a right-hand side asks for it per joint, thousands of
        times per simulation).
        """
        t = float(theta2)
        inside = 0.0 <= t <= self.theta_max
        t = min(max(t, 0.0), self.theta_max)
        x = self._piece_x
        i = min(max(bisect.bisect_right(x, t) - 1, 0), len(x) - 2)
        c3, c2, c1, c0 = self._piece_c[i]
        h = t - x[i]
        ratio = math.exp(((c3 * h + c2) * h + c1) * h + c0)
        if not inside:
            return ratio, 0.0
        return ratio, ratio * ((3.0 * c3 * h + 2.0 * c2) * h + c1)

    def _ratio(self, theta):
        return np.exp(self._log(theta))[()]

    def _d_ratio(self, theta):
        return (self._ratio(theta) * self._d1(theta))[()]

    def _d2_ratio(self, theta):
        d1 = self._d1(theta)
        return (self._ratio(theta) * (self._d2(theta) + d1 * d1))[()]

    def _breakpoints(self):
        return self.angles

    def _law_name(self) -> str:
        return "knot[1..K]"

    def _law_value(self):
        return tuple(float(v) for v in self.knots)

    def __repr__(self):
        return (f"FreeformGear(knots={[float(v) for v in self.knots]!r}, "
                f"C={self.centre_distance!r})")


class TabulatedGear(GearLaw):
    """Any gear law given by points, interpolated by a C2 cubic spline.

    Parameters
    ----------
    theta2 : array_like, shape (n,)
        Strictly increasing driven angles from 0 to ``theta_max`` [rad], n >= 4.
    ratio : array_like, shape (n,)
        Gear ratio at those angles [1].
    centre_distance, min_ratio
        See :class:`GearLaw`; ``theta_max`` is ``theta2[-1]``.
    """

    def __init__(self, theta2, ratio, centre_distance=DEFAULT_CENTRE_DISTANCE,
                 min_ratio=DEFAULT_MIN_RATIO):
        theta2 = np.asarray(theta2, dtype=float)
        ratio = np.asarray(ratio, dtype=float)
        if theta2.ndim != 1 or theta2.size < 4 or theta2.shape != ratio.shape:
            raise ParameterError("ratio", "two 1-D arrays of equal length >= 4",
                                 f"shapes {theta2.shape} and {ratio.shape}")
        if theta2[0] != 0.0 or np.any(np.diff(theta2) <= 0):
            raise ParameterError("theta2", "strictly increasing angles starting at 0", theta2[:3])
        super().__init__(centre_distance, float(theta2[-1]), min_ratio)
        self.points = (theta2, ratio)
        from scipy.interpolate import CubicSpline  # imported by the laws that use it

        self._spline = CubicSpline(theta2, ratio, bc_type="not-a-knot")
        self._d1 = self._spline.derivative(1)
        self._d2 = self._spline.derivative(2)
        self.validate()

    def _ratio(self, theta):
        return self._spline(theta)

    def _d_ratio(self, theta):
        return self._d1(theta)

    def _breakpoints(self):
        return self.points[0]

    def _d2_ratio(self, theta):
        return self._d2(theta)

    def _law_name(self) -> str:
        return "ratio"

    def _law_value(self):
        return f"{self.points[1].size} points"

    def __repr__(self):
        return f"TabulatedGear({self.points[1].size} points, C={self.centre_distance!r})"


class CallableGear(GearLaw):
    """Any gear law given as a function ``ratio(theta2)`` (vectorised over numpy arrays).

    Derivatives come from ``derivative`` / ``second_derivative`` when given, else from
    second-order finite differences (step ``1e-5 * theta_max`` for the first, ``1e-4 *
    theta_max`` for the second derivative; one-sided at the ends of the range); the input angle
    by quadrature.

    Parameters
    ----------
    ratio : callable
        ``N_g(theta2)`` on ``[0, theta_max]`` [1].
    derivative, second_derivative : callable, optional
        ``dN_g/dtheta2`` [1/rad] and ``d2N_g/dtheta2**2`` [1/rad**2].
    centre_distance, theta_max, min_ratio
        See :class:`GearLaw`.
    name : str
        Shown in messages and ``repr``.

    Examples
    --------
    >>> g = CallableGear(lambda t: 1.81478 / (0.153083 + t))
    >>> round(float(g.input_angle(1.0)), 6) == round(float(HyperbolicGear(0.153083,
    ...     1.81478).input_angle(1.0)), 6)
    True
    """

    def __init__(self, ratio, derivative=None, second_derivative=None,
                 centre_distance=DEFAULT_CENTRE_DISTANCE, theta_max=SLEW_RANGE,
                 min_ratio=DEFAULT_MIN_RATIO, name="ratio"):
        super().__init__(centre_distance, theta_max, min_ratio)
        if not callable(ratio):
            raise ParameterError(name, "a callable ratio(theta2)", ratio)
        self._f, self._df, self._d2f, self.name = ratio, derivative, second_derivative, name
        self.validate()

    def _ratio(self, theta):
        return np.asarray(self._f(np.asarray(theta, dtype=float)), dtype=float)[()]

    def _diff(self, theta, h, order):
        """Second-order finite differences, central inside and one-sided at the range ends."""
        t = np.atleast_1d(np.asarray(theta, dtype=float))
        f = self._ratio
        out = np.empty_like(t)
        central = (t - h >= 0.0) & (t + h <= self.theta_max)
        c = t[central]
        if order == 1:
            out[central] = (f(c + h) - f(c - h)) / (2 * h)
        else:
            out[central] = (f(c + h) - 2 * f(c) + f(c - h)) / h**2
        side = ~central
        if side.any():
            x = t[side]
            sgn = np.where(x - h < 0.0, 1.0, -1.0)  # forward at the start, backward at the end
            f0, f1, f2, f3 = f(x), f(x + sgn * h), f(x + 2 * sgn * h), f(x + 3 * sgn * h)
            if order == 1:
                out[side] = sgn * (-3 * f0 + 4 * f1 - f2) / (2 * h)
            else:
                out[side] = (2 * f0 - 5 * f1 + 4 * f2 - f3) / h**2
        return out.reshape(np.shape(theta))[()]

    def _d_ratio(self, theta):
        if self._df is not None:
            return np.asarray(self._df(np.asarray(theta, dtype=float)), dtype=float)[()]
        return self._diff(theta, 1e-5 * self.theta_max, 1)

    def _d2_ratio(self, theta):
        if self._d2f is not None:
            return np.asarray(self._d2f(np.asarray(theta, dtype=float)), dtype=float)[()]
        return self._diff(theta, 1e-4 * self.theta_max, 2)

    def _law_name(self) -> str:
        return self.name

    def _law_value(self):
        return getattr(self._f, "__name__", "callable")

    def __repr__(self):
        return f"CallableGear({self._law_value()}, C={self.centre_distance!r})"


def pitch_radii(ratio, centre_distance):
    """Pitch radii from the ratio: ``r1 = C N/(1+N)``, ``r2 = C/(1+N)`` [m].

    Parameters
    ----------
    ratio : float or array_like
        Gear ratio N_g = r1/r2 [1].
    centre_distance : float
        Centre distance C [m].
    """
    ratio = np.asarray(ratio, dtype=float)
    r2 = centre_distance / (1.0 + ratio)
    return centre_distance - r2, r2


@dataclass(frozen=True)
class CurveConvexity:
    """Convexity of one pitch curve ``r(phi)`` in its own cylinder's angle.

    Attributes
    ----------
    convex : bool
        True when the curvature numerator is positive everywhere on the sampled curve.
    margin : float
        Minimum of ``(r**2 + 2 r'**2 - r r'') / (r**2 + r'**2)`` (= curvature times the speed
        of the polar parametrisation; 1 for a circle, < 0 where the curve is concave) [1].
    margin_angle : float
        Cylinder angle where the margin is smallest [rad].
    min_radius_of_curvature : float
        Smallest radius of curvature along the curve [m] (``inf`` for a straight segment).
    concave_intervals : list of (float, float)
        Cylinder-angle intervals [rad] where the curve is concave.
    """

    convex: bool
    margin: float
    margin_angle: float
    min_radius_of_curvature: float
    concave_intervals: list


@dataclass(frozen=True)
class ConvexityReport:
    """Convexity of both pitch curves of a gear pair over the slew range.

    Attributes
    ----------
    driver : CurveConvexity
        Curve r1(theta1) of the driving (input) cylinder.
    driven : CurveConvexity
        Curve r2(theta2) of the driven (output) cylinder.
    """

    driver: CurveConvexity
    driven: CurveConvexity

    @property
    def convex(self) -> bool:
        """True when both curves are convex."""
        return self.driver.convex and self.driven.convex

    @property
    def margin(self) -> float:
        """The smaller of the two curves' margins [1]."""
        return min(self.driver.margin, self.driven.margin)

    def summary(self) -> str:
        """One line per curve: convex or not, margin and where it is smallest."""
        lines = []
        for name, c in (("driver r1(theta1)", self.driver), ("driven r2(theta2)", self.driven)):
            state = "convex" if c.convex else "NOT convex"
            extra = "" if c.convex else " on " + ", ".join(
                f"[{a:.4f}, {b:.4f}] rad" for a, b in c.concave_intervals)
            lines.append(f"{name}: {state}, margin {c.margin:.4g} at {c.margin_angle:.4f} rad, "
                         f"min radius of curvature {c.min_radius_of_curvature:.4g} m{extra}")
        return "\n".join(lines)


def _curve_convexity(phi, r, dr, d2r) -> CurveConvexity:
    numerator = r**2 + 2.0 * dr**2 - r * d2r
    speed2 = r**2 + dr**2
    margin_curve = numerator / speed2
    k = int(np.argmin(margin_curve))
    with np.errstate(divide="ignore"):
        radius = np.where(numerator != 0, speed2**1.5 / np.abs(numerator), np.inf)
    concave = numerator <= 0
    intervals = []
    if concave.any():
        edges = np.flatnonzero(np.diff(np.r_[0, concave.astype(int), 0]))
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            intervals.append((float(phi[start]), float(phi[stop - 1])))
    return CurveConvexity(
        convex=not concave.any(),
        margin=float(margin_curve[k]),
        margin_angle=float(phi[k]),
        min_radius_of_curvature=float(np.min(radius)),
        concave_intervals=intervals,
    )


def convexity(law: GearLaw, samples: int = 4001) -> ConvexityReport:
    """Check that both pitch curves of a gear pair are convex over the slew range.

    Each curve is the polar curve of its cylinder's contact radius against that cylinder's own
    rotation angle: ``r2(theta2)`` for the driven cylinder and ``r1(theta1)`` for the driver,
    where ``theta1 = theta1(theta2)``. With primes denoting derivatives with respect to the
    cylinder's own angle, a polar curve is convex where ``r**2 + 2 r'**2 - r r'' > 0``.
    (The two cylinders turn in opposite senses; mirroring a curve does not change its convexity.)

    Parameters
    ----------
    law : GearLaw
        The gear pair.
    samples : int
        Number of equally spaced driven angles on ``[0, theta_max]``.

    Returns
    -------
    ConvexityReport
        Per-curve verdict, margin, where it is smallest, minimum radius of curvature.

    Examples
    --------
    >>> convexity(CircularGear()).convex
    True
    """
    C = law.centre_distance
    th2 = np.linspace(0.0, law.theta_max, samples)
    n = law._ratio(th2)
    dn = law._d_ratio(th2)
    d2n = law._d2_ratio(th2)
    one_n = 1.0 + n
    # driven: r2 = C/(1+N), derivatives in theta2
    r2 = C / one_n
    dr2 = -C * dn / one_n**2
    d2r2 = -C * (d2n * one_n - 2.0 * dn**2) / one_n**3
    # driver: r1 = C N/(1+N); d/dtheta1 = N d/dtheta2 since dtheta2/dtheta1 = N
    r1 = C - r2
    dr1_dth2 = -dr2
    d2r1_dth2 = -d2r2
    dr1 = n * dr1_dth2
    d2r1 = n * (n * d2r1_dth2 + dn * dr1_dth2)
    th1 = law._input_angle(th2).reshape(th2.shape)
    return ConvexityReport(
        driver=_curve_convexity(th1, r1, dr1, d2r1),
        driven=_curve_convexity(th2, r2, dr2, d2r2),
    )


def pitch_curves(law: GearLaw, samples: int = 721) -> dict[str, np.ndarray]:
    """Both pitch curves as polar and Cartesian points, each in its own cylinder's frame.

    Each curve is ``(r cos(phi), r sin(phi))`` with ``phi`` the cylinder's own rotation angle
    (theta1 for the driver, theta2 for the driven) and the x axis pointing at the other cylinder
    when ``phi = 0``. The two cylinders turn in opposite senses, so as manufactured one profile
    is the mirror image of the curve given here; convexity and radii are unaffected.

    Parameters
    ----------
    law : GearLaw
        The gear pair.
    samples : int
        Number of points on the slew range.

    Returns
    -------
    dict of ndarray
        ``theta2``, ``theta1`` [rad]; ``r1``, ``r2`` [m]; ``x1``, ``y1``, ``x2``, ``y2`` [m].
    """
    th2 = np.linspace(0.0, law.theta_max, samples)
    th1 = np.asarray(law.input_angle(th2), dtype=float).reshape(th2.shape)
    r1, r2 = law.pitch_radii(th2)
    r1 = np.broadcast_to(r1, th2.shape).astype(float)
    r2 = np.broadcast_to(r2, th2.shape).astype(float)
    return {
        "theta2": th2,
        "theta1": th1,
        "r1": r1,
        "r2": r2,
        "x1": r1 * np.cos(th1),
        "y1": r1 * np.sin(th1),
        "x2": r2 * np.cos(th2),
        "y2": r2 * np.sin(th2),
    }


def wrap_length(x, y) -> float:
    """Arc length of a smooth curve through the points ``(x, y)`` [same unit as x, y].

    Each chord is replaced by the arc of a circle through its two ends whose curvature is the
    mean of the Menger curvatures (circle through three consecutive points) at those ends:
    exact for a circle, error O(h**4) for a smooth curve, against O(h**2) for the polygon.

    Parameters
    ----------
    x, y : array_like, shape (n,)
        Consecutive points of the curve.

    Returns
    -------
    float
        Length of the curve from the first point to the last.

    Examples
    --------
    >>> t = np.linspace(0.0, 1.0, 11)
    >>> round(wrap_length(2 * np.cos(t), 2 * np.sin(t)), 12)
    2.0
    """
    p = np.column_stack([np.asarray(x, dtype=float), np.asarray(y, dtype=float)])
    if len(p) < 2:
        return 0.0
    chord = np.hypot(*np.diff(p, axis=0).T)
    kappa = np.zeros(len(p))
    if len(p) >= 3:
        a, b, c = p[:-2], p[1:-1], p[2:]
        u, v = b - a, c - a
        cross = np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
        denom = chord[:-1] * chord[1:] * np.hypot(*(c - a).T)
        with np.errstate(divide="ignore", invalid="ignore"):
            inner = np.where(denom > 0, 2.0 * cross / denom, 0.0)
        kappa[1:-1] = inner
        kappa[0], kappa[-1] = inner[0], inner[-1]
    half = np.clip(0.25 * (kappa[:-1] + kappa[1:]) * chord, 0.0, 1.0)  # (kappa c / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.where(half > 0, np.arcsin(half) / half, 1.0)
    return float(np.sum(chord * factor))
