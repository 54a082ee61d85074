"""Parameter sets as frozen dataclasses, in SI units, with defaults from ``shared/spec/model.md``.

Every field carries ``unit`` and ``doc`` in its metadata, so the FMU facades and the
documentation read units from one place (:func:`describe`). Values are validated in
``__post_init__``; an invalid value raises :class:`ParameterError` (a :class:`ValueError`)
whose message says what was expected and what was found.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

__all__ = [
    "ParameterError",
    "BeamParams",
    "MotorParams",
    "describe",
    "TABLE1A_MOTOR",
    "TABLE4A_MOTOR1",
    "TABLE4A_MOTOR2",
]


class ParameterError(ValueError):
    """A parameter value that the model cannot accept.

    Parameters
    ----------
    name : str
        Name of the offending parameter (as the user would spell it).
    expected : str
        What a valid value looks like.
    found : object
        The value that was given.
    """

    def __init__(self, name: str, expected: str, found: object):
        self.name = name
        self.expected = expected
        self.found = found
        super().__init__(f"{name}: expected {expected} but found {found!r}")


def _p(default, unit: str, doc: str):
    return field(default=default, metadata={"unit": unit, "doc": doc})


def _require_positive(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ParameterError(name, "a finite value > 0", value)


def _require_nonnegative(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
            raise ParameterError(name, "a finite value >= 0", value)


def describe(params) -> list[dict]:
    """List the fields of a parameter dataclass with value, unit and meaning.

    Parameters
    ----------
    params : dataclass instance
        A :class:`BeamParams` or :class:`MotorParams` (or any dataclass using the same metadata).

    Returns
    -------
    list of dict
        One ``{"name", "value", "unit", "doc"}`` per field, in declaration order.
    """
    return [
        {
            "name": f.name,
            "value": getattr(params, f.name),
            "unit": f.metadata.get("unit", ""),
            "doc": f.metadata.get("doc", ""),
        }
        for f in dataclasses.fields(params)
    ]


@dataclass(frozen=True)
class BeamParams:
    """A uniform flexible cantilever beam (seed Table 1b / 4b, with L read as 1.0 m).

    Examples
    --------
    >>> BeamParams().length
    1.0
    >>> BeamParams(n_modes=2).n_modes
    2
    """

    length: float = _p(1.0, "m", "beam length L (Table 1b prints 10 m; pinned 1.0 m)")
    EI: float = _p(0.71, "N.m2", "flexural rigidity EI")
    rho: float = _p(0.47916, "kg/m", "mass per unit length rho")
    half_thickness: float = _p(0.041e-2, "m", "half thickness h used by the strain gauges")
    n_modes: int = _p(3, "1", "number of clamped-free assumed modes")
    hub_inertia: float = _p(0.0, "kg.m2", "rigid hub inertia added at the root (pinned 0)")
    gauge_stations: tuple[float, ...] = _p(
        (0.1, 0.4, 0.7), "1", "strain-gauge stations as fractions of L"
    )
    gauge_factors: tuple[float, ...] = _p(
        (1.0, 1.0, 1.0), "V", "strain-to-voltage conversion factor c_s per gauge (pinned 1)"
    )

    def __post_init__(self):
        _require_positive(self, "length", "EI", "rho", "half_thickness")
        _require_nonnegative(self, "hub_inertia")
        if not (isinstance(self.n_modes, int) and 1 <= self.n_modes <= 10):
            raise ParameterError("n_modes", "an integer from 1 to 10", self.n_modes)
        stations = tuple(self.gauge_stations)
        if any(not (0.0 <= s <= 1.0) for s in stations):
            raise ParameterError("gauge_stations", "fractions of L in [0, 1]", stations)
        if len(self.gauge_factors) != len(stations):
            raise ParameterError(
                "gauge_factors", f"{len(stations)} factors, one per station", self.gauge_factors
            )
        object.__setattr__(self, "gauge_stations", stations)
        object.__setattr__(self, "gauge_factors", tuple(float(c) for c in self.gauge_factors))


@dataclass(frozen=True)
class MotorParams:
    """DC motor with a constant step-down box (seed Eqs 4-8, Table 1a / 4a).

    With ``N = N_g * Np`` the overall output/input speed ratio, the generalised torque on the
    driven angle is ``tau = b*E - c*theta_dot - j*theta_ddot`` with ``b = Kt/(Ra*N)``,
    ``c = (Kt*Kb/Ra + Cv - Im*dN_g/dt / N_g)/N**2`` and ``j = Im/N**2`` (see
    :mod:`slewgear.drive`).

    ``Np=None`` pins ``Np = Kt/Ra``, so that one volt of command is one N.m at the gear input
    shaft. :meth:`ideal` gives the pinned "ideal drive" (no rotor inertia, back-emf or drag),
    for which ``tau = E / N_g``.

    Examples
    --------
    >>> m = MotorParams()
    >>> round(m.step_down, 6)
    0.008455
    >>> m.ideal().is_ideal
    True
    """

    Kt: float = _p(9.3e-3, "N.m/A", "motor torque constant K_t")
    Kb: float = _p(9.2e-3, "V.s/rad", "back-emf constant K_b")
    Ra: float = _p(1.1, "Ohm", "armature resistance R_a")
    Im: float = _p(2.3e-6, "kg.m2", "rotor inertia I_m")
    Cv: float = _p(0.0, "N.m.s/rad", "viscous drag at the motor shaft C_v (not given; pinned 0)")
    Np: float | None = _p(
        None, "1", "step-down box output/input speed ratio N_p (None: pinned Kt/Ra)"
    )

    def __post_init__(self):
        _require_positive(self, "Kt", "Ra")
        _require_nonnegative(self, "Kb", "Im", "Cv")
        if self.Np is not None:
            _require_positive(self, "Np")

    @property
    def step_down(self) -> float:
        """Step-down ratio N_p actually used (output/input speed ratio) [1]."""
        return self.Kt / self.Ra if self.Np is None else float(self.Np)

    @property
    def is_ideal(self) -> bool:
        """True when rotor inertia, back-emf and drag are all zero."""
        return self.Im == 0.0 and self.Kb == 0.0 and self.Cv == 0.0

    def ideal(self) -> MotorParams:
        """Return the pinned ideal drive: same ``Kt``, ``Ra``, ``Np``; no ``Im``, ``Kb``, ``Cv``."""
        return dataclasses.replace(self, Im=0.0, Kb=0.0, Cv=0.0)


TABLE1A_MOTOR = MotorParams()
"""Table 1a: the single-beam motor."""

TABLE4A_MOTOR1 = MotorParams(Kt=0.0346, Kb=0.0342, Ra=4.0, Im=4.7e-6)
"""Table 4a (1): the beam-1 motor of the articulated structure."""

TABLE4A_MOTOR2 = MotorParams(Kt=9.3e-3, Kb=9.2e-3, Ra=1.1, Im=2.3e-6)
"""Table 4a (2): the beam-2 motor (R_a printed "11", read as 1.1 Ohm)."""
