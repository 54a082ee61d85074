"""Stability limit of explicit coupling: the largest stable communication step of a scenario.

A sampled (zero-order-hold) co-simulation of the slewgear loop is a discrete-time system: one
communication step maps the components' states and held inputs ``z_k`` to ``z_{k+1}``. This
module builds that map from the components the FMUs wrap (the same step functions, in
process), for the two explicit schemes of :class:`~orchestrator.cosim.master.Master`:

``jacobi``
    every instance takes the outputs of ``t_k`` and steps (libcosim's fixed-step algorithm);
``gauss-seidel``
    instances step in the master's order, each taking the newest outputs (OMSimulator's
    fixed-step master).

It linearises the map by central differences and finds, by bisection on ``H``, where its
spectral radius ``rho(H)`` starts to grow faster than the continuous loop's own (``rho(H) = 1``
at an equilibrium). The loop is nonlinear (the gear ratio changes along the slew), so
the map is linearised at the initial point and at points along the monolithic reference
trajectory, and the limit is the smallest over them (a frozen-point estimate, not a proof).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slewgear.assembly import closed_loop_from_components
from slewgear.components import Component
from slewgear.reference import simulate

from ..errors import CoSimulationError, FmuDescriptionError
from ..fmu.description import read_description
from .comparison import component_for
from .exchange import Link, gauss_seidel_order

__all__ = ["StepLimit", "explicit_step_limit", "explicit_step_warning", "stable_export_step",
           "spectral_radius"]

ALGORITHMS = ("jacobi", "gauss-seidel")


@dataclass(frozen=True)
class StepLimit:
    """The explicit-coupling stability limit of a scenario.

    Attributes
    ----------
    limits : dict
        Algorithm -> largest stable communication step [s] (smallest over the points).
    times : tuple of float
        Times [s] of the points the map was linearised at.
    """

    limits: dict
    times: tuple

    @property
    def limit(self) -> float:
        """The smallest limit over the algorithms [s]."""
        return min(self.limits.values())


class _SampledLoop:
    """The one-step map of a scenario's sampled co-simulation, on the components."""

    def __init__(self, scenario):
        self.names = list(scenario.instances)
        index = {n: i for i, n in enumerate(self.names)}
        self.links = [(index[c.source], c.source_var, index[c.target], c.target_var)
                      for c in scenario.connections]
        # the master's Gauss-Seidel order, from the model descriptions (no FMU is extracted)
        try:
            descriptions = [read_description(i.fmu) for i in scenario.instances.values()]
        except FmuDescriptionError as exc:
            raise CoSimulationError(str(exc)) from None
        self.order = gauss_seidel_order(
            self.names, descriptions, [Link(s, None, d, None, "", "") for s, _, d, _ in self.links],
            strict=scenario.coupling.algorithm == "gauss-seidel")
        self.comps = [component_for(scenario, n) for n in self.names]
        self.into = {}
        for src, svar, dst, dvar in self.links:
            self.into.setdefault(dst, []).append((src, svar, dvar))
        # z: the states of the components that integrate, then every connected input
        self.dynamic = [i for i, c in enumerate(self.comps)
                        if type(c)._advance is not Component._advance]
        self.inputs = list(dict.fromkeys((dst, dvar) for _, _, dst, dvar in self.links))
        self.base = [c.get_state() for c in self.comps]
        self.t0 = float(scenario.start)

    def pack(self) -> np.ndarray:
        xs = [self.comps[i].x for i in self.dynamic]
        us = [self.comps[i].values[v] for i, v in self.inputs]
        return np.concatenate([*xs, np.asarray(us, dtype=float)])

    def unpack(self, z) -> None:
        pos = 0
        states = [dict(b, values=dict(b["values"])) for b in self.base]
        for i in self.dynamic:
            n = self.comps[i].x.size
            states[i]["x"] = np.array(z[pos:pos + n])
            pos += n
        for (i, v), value in zip(self.inputs, z[pos:], strict=True):
            states[i]["values"][v] = float(value)
        for c, s in zip(self.comps, states, strict=True):
            c.set_state(s)

    def sweep(self) -> None:
        """Make every input consistent with the outputs (a Gauss-Seidel pass, no step)."""
        for i in self.order:
            for src, svar, dvar in self.into.get(i, ()):
                self.comps[i].set(dvar, self.comps[src].get(svar))

    def step(self, z, t, h, algorithm) -> np.ndarray:
        self.unpack(z)
        if algorithm == "jacobi":
            values = [self.comps[s].get(sv) for s, sv, _, _ in self.links]
            for (_, _, d, dv), value in zip(self.links, values, strict=True):
                self.comps[d].set(dv, value)
            for c in self.comps:
                c.step(t, h)
        else:
            for i in self.order:
                for src, svar, dvar in self.into.get(i, ()):
                    self.comps[i].set(dvar, self.comps[src].get(svar))
                self.comps[i].step(t, h)
        return self.pack()


def spectral_radius(loop: _SampledLoop, z, t, h, algorithm) -> float:
    """Spectral radius of the one-step map linearised at ``z`` (central differences)."""
    n = z.size
    J = np.empty((n, n))
    with np.errstate(all="ignore"):
        for j in range(n):
            d = 1e-6 * max(1.0, abs(z[j]))
            zp, zm = z.copy(), z.copy()
            zp[j] += d
            zm[j] -= d
            J[:, j] = (loop.step(zp, t, h, algorithm) - loop.step(zm, t, h, algorithm)) / (2 * d)
    if not np.all(np.isfinite(J)):
        return math.inf
    return float(np.max(np.abs(np.linalg.eigvals(J))))


def _limit_at(loop, z, t, algorithm, h_min, h_max, rel) -> float:
    # The continuous loop linearised at a point away from equilibrium may itself grow slowly
    # (the gear-ratio slope times a large command acts as a negative stiffness): that growth,
    # alpha = ln(rho(h_min)) / h_min with h_min far below any sampling effect, is physics, not
    # coupling. The sampled loop is stable at H when it grows no faster than that.
    alpha = math.log(spectral_radius(loop, z, t, h_min, algorithm)) / h_min
    allowed = max(alpha, 0.0) + 0.05 * max(1.0, abs(alpha))  # [1/s]

    def stable(h):
        rho = spectral_radius(loop, z, t, h, algorithm)
        return math.isfinite(rho) and math.log(rho) / h <= allowed

    lo = hi = h_min
    while hi < h_max:
        hi = min(2.0 * hi, h_max)
        if not stable(hi):
            break
        lo = hi
    else:
        return h_max
    while hi / lo > 1.0 + rel:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def _points(loop, scenario, n_points):
    """(t, z) to linearise at: the initial point, then points of the reference trajectory."""
    loop.sweep()
    points = [(loop.t0, loop.pack())]
    if not scenario.reference or n_points <= 1:
        return points

    roles = scenario.reference
    index = {n: i for i, n in enumerate(loop.names)}
    beam = loop.comps[index[roles["beam"]]]
    drives = [loop.comps[index[d]] for d in roles["drives"]]
    controller = loop.comps[index[roles["controller"]]]
    model, x0 = closed_loop_from_components(beam, drives, controller)
    span = scenario.stop - scenario.start
    res = simulate(model, t_end=span, dt_out=span / (n_points - 1), x0=x0, rtol=1e-6,
                   atol=1e-9)
    for k in range(1, res.t.size):
        state = dict(beam.get_state())
        state["x"] = res.x[:, k].copy()
        beam.set_state(state)
        loop.base[index[roles["beam"]]] = beam.get_state()
        loop.sweep()
        points.append((loop.t0 + float(res.t[k]), loop.pack()))
    loop.base = [c.get_state() for c in loop.comps]
    return points


def explicit_step_limit(scenario, algorithms=ALGORITHMS, n_points: int = 5,
                        h_min: float = 1e-6, h_max: float = 0.1,
                        rel: float = 0.01) -> StepLimit:
    """The largest communication step at which explicit coupling of ``scenario`` is stable.

    Parameters
    ----------
    scenario : Scenario
        A scenario of built-in slewgear FMUs.
    algorithms : sequence of str
        Any of ``"jacobi"``, ``"gauss-seidel"``.
    n_points : int
        Linearisation points: the initial point and ``n_points - 1`` equally spaced points of
        the monolithic reference (when the scenario names its roles).
    h_min, h_max : float
        Search range [s]; a limit above it is reported as ``h_max``. At ``h_min`` the map's
        growth is taken as the continuous loop's own (see the module notes).
    rel : float
        Relative precision of the bisection.

    Returns
    -------
    StepLimit

    Raises
    ------
    CoSimulationError
        If an instance is not a built-in slewgear FMU (the map needs the physics).
    """
    loop = _SampledLoop(scenario)
    points = _points(loop, scenario, n_points)
    limits = {}
    for algorithm in algorithms:
        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm: expected one of {ALGORITHMS} but found {algorithm!r}")
        limits[algorithm] = min(_limit_at(loop, z, t, algorithm, h_min, h_max, rel)
                                for t, z in points)
    return StepLimit(limits, tuple(t for t, _ in points))


_NICE = (1.0, 2.0, 2.5, 5.0)


def stable_export_step(limit: float, span: float, margin: float = 2.0) -> float:
    """A round communication step at most ``limit / margin`` that divides ``span`` evenly.

    Examples
    --------
    >>> stable_export_step(4.7e-4, 8.0)
    0.0002
    """
    target = limit / margin
    exponent = math.floor(math.log10(target))
    for e in range(exponent, exponent - 12, -1):
        for m in reversed(_NICE):
            h = float(f"{m}e{e}")
            if h <= target and abs(span / h - round(span / h)) < 1e-9 * span / h:
                return h
    return target


def explicit_step_warning(scenario) -> str:
    """A warning when the scenario's explicit coupling step is above its stability limit.

    Checked for ``jacobi`` and ``gauss-seidel`` at a fixed step, on built-in FMUs only, with
    the map linearised at the initial point (about a second); "" when the step is stable, the
    coupling is implicit or adaptive, or the limit cannot be computed.
    """
    c = scenario.coupling
    if c.algorithm not in ALGORITHMS or c.adaptive:
        return ""
    try:
        limit = explicit_step_limit(scenario, algorithms=[c.algorithm], n_points=1).limit
    except (CoSimulationError, ValueError, ArithmeticError, np.linalg.LinAlgError):
        return ""
    if c.step <= limit:
        return ""
    return (f"{c.algorithm} coupling at a step of {c.step * 1e3:.4g} ms is above this "
            f"loop's explicit stability limit of about {limit * 1e3:.3g} ms (the sampled loop "
            f"linearised at the start), so the run will likely diverge: use a step below "
            f"{stable_export_step(limit, scenario.stop - scenario.start) * 1e3:.4g} ms or "
            f"'implicit' coupling")
