"""Coupling algorithms: how a master advances all instances over one communication step.

Each algorithm is an object with ``step(master, t, h)``; the master owns the instances, the
:class:`~orchestrator.cosim.exchange.Exchange` and the statistics.

:class:`Jacobi`
    All instances take their inputs from the outputs at ``t_k`` and step (in parallel, in
    principle).
:class:`GaussSeidel`
    Instances without direct feedthrough step first with the inputs of ``t_k``; the others
    follow in dependency order, each taking the newest outputs. With our FMUs this is the
    sampled (zero-order-hold) loop.
:class:`Implicit`
    Each macro step is repeated with rollback (get/setFMUstate) until the held inputs equal the
    outputs they produce at the end of the step, ``u = Y(u)``: Newton on the interface with a
    Jacobian estimated by perturbation and reused across steps while it converges, or plain
    fixed-point iteration. The zero-order-hold analogue of backward Euler: stable for the stiff
    controller-beam loop at steps far above the explicit limit (first order).
:class:`StepDoubling`
    Wraps any of them: splits a communication step into ``2**d`` substeps, ``d`` chosen by step
    doubling against a tolerance on the recorded signals.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import CoSimulationError

__all__ = ["Jacobi", "GaussSeidel", "Implicit", "StepDoubling", "coupling_for"]


class Jacobi:
    """Every instance steps with the inputs of ``t_k``."""

    def step(self, m, t: float, h: float) -> None:
        """One communication step of master ``m`` from ``t`` by ``h``."""
        m.exchange.set_inputs(m.slaves, m.exchange.outputs(m.slaves))
        m.step_all(t, h)


class GaussSeidel:
    """Instances step in the master's order, each with the newest outputs."""

    def step(self, m, t: float, h: float) -> None:
        """One communication step of master ``m`` from ``t`` by ``h``."""
        for i in m.order:
            m.exchange.pull_inputs(m.slaves, i)
            m.step_one(i, t, h)


class Implicit:
    """Newton (or fixed-point) iteration on the coupled inputs, with rollback.

    Parameters
    ----------
    coupling : Coupling
        The scenario's settings: ``method``, ``tolerance``, ``max_iterations``,
        ``reuse_jacobian``.
    """

    def __init__(self, coupling):
        self.c = coupling
        self.J, self.J_h = None, None
        self.cache = {}  # one Jacobian per substep size, kept while it converges

    def step(self, m, t: float, h: float) -> None:
        """One communication step of master ``m`` from ``t`` by ``h``."""
        c = self.c
        if self.J_h != h:
            self.cache[self.J_h] = self.J
            self.J, self.J_h = self.cache.get(h), h
        states = m.save_states()
        try:
            u = m.exchange.outputs(m.slaves)
            scale = 1.0 + np.abs(u)

            def Y(values):
                m.restore_states(states)
                m.exchange.set_inputs(m.slaves, values)
                m.step_all(t, h)
                return m.exchange.outputs(m.slaves)

            iterations, jacobians = 0, 0
            while True:
                y = Y(u)
                r = u - y
                iterations += 1
                residual = float(np.max(np.abs(r) / scale))
                if residual <= c.tolerance:
                    break
                if iterations > c.max_iterations:
                    raise CoSimulationError(
                        f"implicit coupling did not converge at t = {t:.9g} s: residual "
                        f"{residual:.3g} after {c.max_iterations} iterations (tolerance "
                        f"{c.tolerance:g})")
                if c.method == "fixed-point":
                    u = y
                    continue
                if self.J is None or not c.reuse_jacobian or iterations > 3:
                    self.J = _interface_jacobian(Y, u, r)
                    jacobians += 1
                u = u - np.linalg.solve(self.J, r)
            m.trace.append({"t": t, "h": h, "iterations": iterations, "residual": residual,
                            "jacobians": jacobians})
            m.stats["jacobians"] += jacobians
        finally:
            m.free_states(states)


def _interface_jacobian(Y, u, r) -> np.ndarray:
    """Forward-difference Jacobian of ``u - Y(u)`` at ``u`` (``r`` its value there)."""
    n = u.size
    J = np.empty((n, n))
    for i in range(n):
        d = 1e-7 * max(1.0, abs(u[i]))
        up = u.copy()
        up[i] += d
        J[:, i] = ((up - Y(up)) - r) / d
    return J


class StepDoubling:
    """A communication step split into ``2**d`` equal substeps, ``d`` by step doubling.

    The macro step is run with ``2**d`` and ``2**(d+1)`` substeps from the same saved state;
    when the recorded signals differ by at most ``tolerance`` times their running peak the
    finer run is kept, otherwise ``d`` grows (down to ``min_step``). The next step starts one
    level coarser. Substep times stay on the integer grid ``t_k + i H / 2**d``.

    Parameters
    ----------
    inner : Jacobi, GaussSeidel or Implicit
        The algorithm of each substep.
    adaptive : dict
        ``tolerance``, ``min_step`` and optionally ``max_step`` [s].
    """

    def __init__(self, inner, adaptive: dict):
        self.inner = inner
        self.tol = float(adaptive["tolerance"])
        self.min_step = float(adaptive["min_step"])
        self.max_step = adaptive.get("max_step")
        self.depth = 0

    def step(self, m, t: float, h: float) -> None:
        """One communication step of master ``m`` from ``t`` by ``h``."""
        h_max = min(h, float(self.max_step if self.max_step is not None else h))
        d_min = max(0, math.ceil(math.log2(h / h_max) - 1e-12))
        d_max = max(d_min, math.floor(math.log2(h / self.min_step) + 1e-12))
        d = min(max(d_min, self.depth - 1), d_max)
        states = m.save_states()
        try:
            def run(depth):
                m.restore_states(states)
                n = 2**depth
                for i in range(n):
                    self.inner.step(m, t + i * h / n, h / n)
                return np.array(m.record())

            coarse = run(d)
            used = d
            while d < d_max:
                fine = run(d + 1)
                used = d + 1
                m.peaks = np.maximum(m.peaks, np.abs(fine))
                err = float(np.max(np.abs(fine - coarse) / np.maximum(m.peaks, 1e-12)))
                if err <= self.tol:
                    break  # level d was good enough; the finer run is kept
                coarse = fine
                d += 1
            self.depth = d  # the next step starts one level coarser than d
            m.stats["substeps"] = m.stats.get("substeps", 0) + 2**used
            m.stats["max_depth"] = max(m.stats.get("max_depth", 0), used)
        finally:
            m.free_states(states)


def coupling_for(coupling):
    """The algorithm object of a scenario's :class:`~orchestrator.scenario.Coupling`."""
    inner = {"jacobi": Jacobi, "gauss-seidel": GaussSeidel}.get(coupling.algorithm)
    algorithm = inner() if inner is not None else Implicit(coupling)
    return StepDoubling(algorithm, coupling.adaptive) if coupling.adaptive else algorithm
