"""The co-simulation master: FMI 2.0 co-simulation on fmpy, fixed communication step.

State machine, exactly: instantiate -> parameters and start values -> fmi2SetupExperiment ->
fmi2EnterInitializationMode -> exchange connected values (sweeps until consistent) ->
fmi2ExitInitializationMode -> exchange again -> step loop on the integer grid
``t_k = t0 + k H`` -> terminate / free every instance, whatever happened.

Coupling algorithms
-------------------
``jacobi``
    All instances take their inputs from the outputs at ``t_k`` and step in parallel.
``gauss-seidel``
    Instances without direct feedthrough (declared ``dependencies=""`` on all outputs) step
    first with the inputs of ``t_k``; the others follow in dependency order, each taking the
    newest outputs. With our FMUs this is the sampled (zero-order-hold) loop.
``implicit``
    Each macro step is repeated with rollback (get/setFMUstate) until the held inputs equal the
    outputs they produce at the end of the step, ``u = Y(u)``: Newton on the interface with a
    Jacobian estimated by perturbation and reused across steps while it converges, or plain
    fixed-point iteration. This is the zero-order-hold analogue of backward Euler: stable for
    the stiff controller-beam loop at steps far above the explicit limit (first order).

Failures: a status worse than warning stops the run with a :class:`~orchestrator.fmi.
FMIStatusError` naming instance, function, time and status; the results up to the failure are
kept and marked incomplete.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import numpy as np

from ..errors import CoSimulationError, FMIStatusError
from ..fmu.slave import FmuUnit, InstancePool, Slave

__all__ = ["CoSimResult", "Master", "run_scenario"]


@dataclass
class CoSimResult:
    """Outcome of a co-simulation run, in the manner of scipy's OdeResult.

    Attributes
    ----------
    t : ndarray, shape (k,)
        Communication points reached [s].
    data : dict
        ``"instance.variable" -> ndarray`` of the recorded outputs at those points.
    units : dict
        ``"instance.variable" -> unit``.
    status : str
        ``"complete"`` or ``"incomplete"``.
    message : str
        What happened.
    trace : list of dict
        Per implicit step: ``t``, ``iterations``, ``residual``, ``jacobians``.
    stats : dict
        Steps, FMI step calls, rollbacks, wall time.
    energy : dict
        Power-bond audit per torque/speed connection pair (see :func:`energy_audit`).
    """

    t: np.ndarray
    data: dict
    units: dict
    status: str
    message: str
    trace: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    energy: dict = field(default_factory=dict)
    error: Exception | None = None

    @property
    def complete(self) -> bool:
        """True when the run reached the stop time."""
        return self.status == "complete"


class _Link:
    """One connection resolved to instance indices and variables."""

    __slots__ = ("src", "src_var", "dst", "dst_var", "ref_src", "ref_dst")

    def __init__(self, src, src_var, dst, dst_var, ref_src, ref_dst):
        self.src, self.src_var, self.dst, self.dst_var = src, src_var, dst, dst_var
        self.ref_src, self.ref_dst = ref_src, ref_dst


class Master:
    """Runs one scenario (a :class:`orchestrator.scenario.Scenario`).

    Parameters
    ----------
    scenario : Scenario
        Validated scenario.
    pool : InstancePool, optional
        Take instances from (and give them back to) this pool instead of instantiating and
        freeing them in every :meth:`run`: repeated runs then reset the FMUs (fmi2Reset).
    """

    def __init__(self, scenario, pool: InstancePool | None = None):
        self.scenario = scenario
        self.pool = pool
        c = scenario.coupling
        self.algorithm = c.algorithm
        self.H = float(c.step)
        self.names = list(scenario.instances)
        self.units = [FmuUnit.load(inst.fmu) for inst in scenario.instances.values()]
        index = {n: i for i, n in enumerate(self.names)}
        self.links = []
        for conn in scenario.connections:
            i, j = index[conn.source], index[conn.target]
            self.links.append(_Link(i, self.units[i].variable(conn.source_var), j,
                                    self.units[j].variable(conn.target_var),
                                    f"{conn.source}.{conn.source_var}",
                                    f"{conn.target}.{conn.target_var}"))
        self.recorded = []
        for ref in scenario.outputs:
            inst, var = ref.split(".", 1)
            self.recorded.append((index[inst], self.units[index[inst]].variable(var), ref))
        if self.algorithm == "implicit" or c.adaptive:
            lacking = [n for n, u in zip(self.names, self.units, strict=True)
                       if not u.can_rollback]
            if lacking:
                raise CoSimulationError(
                    f"coupling {self.algorithm!r} needs get/set FMU state, which "
                    f"{', '.join(lacking)} do(es) not declare (canGetAndSetFMUstate)")
        self.order = self._gauss_seidel_order()
        self._plan_batches()
        self.slaves: list[Slave] = []
        self.trace: list[dict] = []
        self.stats = {"steps": 0, "do_step_calls": 0, "rollbacks": 0, "jacobians": 0}
        self._J, self._J_h = None, None
        self._J_cache = {}
        self._depth = 0
        self._peaks = None

    # -- graph -------------------------------------------------------------------------------
    def _gauss_seidel_order(self) -> list[int]:
        n = len(self.names)
        feed = [u.has_feedthrough for u in self.units]
        first = [i for i in range(n) if not feed[i]]
        rest = [i for i in range(n) if feed[i]]
        edges = {i: set() for i in rest}
        for link in self.links:
            if link.src in edges and link.dst in edges and link.src != link.dst:
                edges[link.dst].add(link.src)
        order = []
        while edges:
            ready = [i for i in rest if i in edges and not (edges[i] - set(order))]
            if not ready:
                if self.algorithm == "gauss-seidel":
                    loop = ", ".join(self.names[i] for i in edges)
                    raise CoSimulationError(f"algebraic loop between direct-feedthrough "
                                            f"instances {loop}: use 'implicit' coupling")
                order.extend(sorted(edges))
                break
            for i in ready:
                order.append(i)
                del edges[i]
        return first + order

    # -- value exchange ------------------------------------------------------------------------
    def _plan_batches(self) -> None:
        """Group value references so each exchange is one get/set call per instance and type."""
        def groups(items):
            # items: (instance, variable, position) -> {(instance, type): (vars, positions)}
            out = {}
            for inst, var, pos in items:
                vars_, poss = out.setdefault((inst, var.type), ([], []))
                vars_.append(var)
                poss.append(pos)
            return [(inst, vars_, np.array(poss)) for (inst, _), (vars_, poss) in out.items()]

        self._src_groups = groups((k.src, k.src_var, n) for n, k in enumerate(self.links))
        self._dst_groups = groups((k.dst, k.dst_var, n) for n, k in enumerate(self.links))
        self._rec_groups = groups((i, v, n) for n, (i, v, _) in enumerate(self.recorded))
        self._links_into = {}
        for n, k in enumerate(self.links):
            self._links_into.setdefault(k.dst, []).append(n)
        self._pull_plan = {}
        for dst, idx in self._links_into.items():
            sub_links = [self.links[n] for n in idx]
            self._pull_plan[dst] = (
                groups((k.src, k.src_var, m) for m, k in enumerate(sub_links)),
                groups((k.dst, k.dst_var, m) for m, k in enumerate(sub_links)), len(idx))

    def _gather(self, plan, size) -> np.ndarray:
        values = np.empty(size)
        for inst, vars_, pos in plan:
            values[pos] = self.slaves[inst].get(vars_)
        return values

    def _scatter(self, plan, values) -> None:
        for inst, vars_, pos in plan:
            self.slaves[inst].set(vars_, values[pos])

    def _outputs_of_links(self) -> np.ndarray:
        return self._gather(self._src_groups, len(self.links))

    def _set_inputs(self, values) -> None:
        self._scatter(self._dst_groups, np.asarray(values, dtype=float))

    def _pull_inputs(self, dst: int) -> None:
        if dst in self._pull_plan:
            src_plan, dst_plan, n = self._pull_plan[dst]
            self._scatter(dst_plan, self._gather(src_plan, n))

    def _exchange_gauss_seidel(self) -> None:
        for i in self.order:
            self._pull_inputs(i)

    def _record(self) -> list[float]:
        return self._gather(self._rec_groups, len(self.recorded)).tolist()

    # -- life cycle ----------------------------------------------------------------------------
    def _instantiate_and_initialize(self) -> None:
        sc = self.scenario
        for name, unit, inst in zip(self.names, self.units, sc.instances.values(), strict=True):
            slave = Slave(unit, name) if self.pool is None else self.pool.acquire(unit, name)
            self.slaves.append(slave)
            for pname, value in inst.parameters.items():
                slave.set([unit.variable(pname)], [value])
        t0 = float(sc.start)
        for s in self.slaves:
            s.time = t0
            s.call("setupExperiment", startTime=t0, stopTime=float(sc.stop))
        marks = [len(s.messages) for s in self.slaves]
        for s in self.slaves:
            s.call("enterInitializationMode")
            s.state = "initializing"
        previous = None
        for _ in range(max(1, sc.coupling.init_sweeps)):
            self._exchange_gauss_seidel()
            values = self._outputs_of_links()
            if previous is not None and np.allclose(values, previous, rtol=1e-12, atol=1e-14):
                break
            previous = values
        for s in self.slaves:
            s.call("exitInitializationMode")
        for s, mark in zip(self.slaves, marks, strict=True):
            errors = s.errors_logged_since(mark)
            if errors:
                raise FMIStatusError(s.name, "fmi2ExitInitializationMode", t0, 3,
                                     " | ".join(errors))
            s.state = "stepping"
        self._exchange_gauss_seidel()

    def _step_all(self, t: float, h: float, order=None) -> None:
        for i in order if order is not None else range(len(self.slaves)):
            s = self.slaves[i]
            s.time = t
            s.call("doStep", t, h, True)
            self.stats["do_step_calls"] += 1

    def _step_jacobi(self, t: float, h: float) -> None:
        values = self._outputs_of_links()
        self._set_inputs(values)
        self._step_all(t, h)

    def _step_gauss_seidel(self, t: float, h: float) -> None:
        for i in self.order:
            self._pull_inputs(i)
            s = self.slaves[i]
            s.time = t
            s.call("doStep", t, h, True)
            self.stats["do_step_calls"] += 1

    def _save_states(self) -> list:
        return [s.call("getFMUstate") for s in self.slaves]

    def _restore_states(self, states) -> None:
        for s, st in zip(self.slaves, states, strict=True):
            s.call("setFMUstate", st)
        self.stats["rollbacks"] += 1

    def _free_states(self, states) -> None:
        for s, st in zip(self.slaves, states, strict=True):
            if s.state not in ("fatal", "error", "closed"):
                try:
                    s.fmu.freeFMUstate(st)
                except Exception:  # noqa: BLE001 - freeing a state never stops the run
                    pass

    def _step_implicit(self, t: float, h: float) -> None:
        c = self.scenario.coupling
        if self._J_h != h:  # one Jacobian per substep size, kept while it converges
            self._J_cache[self._J_h] = self._J
            self._J, self._J_h = self._J_cache.get(h), h
        states = self._save_states()
        try:
            u = self._outputs_of_links()
            scale = 1.0 + np.abs(u)

            def Y(values):
                self._restore_states(states)
                self._set_inputs(values)
                self._step_all(t, h)
                return self._outputs_of_links()

            iterations, jacobians = 0, 0
            residual = math.inf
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
                if self._J is None or not c.reuse_jacobian or iterations > 3:
                    self._J = self._jacobian(Y, u, r)
                    jacobians += 1
                u = u - np.linalg.solve(self._J, r)
            self.trace.append({"t": t, "h": h, "iterations": iterations, "residual": residual,
                               "jacobians": jacobians})
            self.stats["jacobians"] += jacobians
        finally:
            self._free_states(states)

    def _step_adaptive(self, t: float, h: float) -> None:
        """One communication step split into 2**d equal substeps, d by step doubling.

        The macro step is run with 2**d and 2**(d+1) substeps from the same saved state; when
        the recorded signals differ by at most ``tolerance`` times their running peak the finer
        run is kept, otherwise d grows (down to ``min_step``). The next step starts one level
        coarser. Substep times stay on the integer grid ``t_k + i H / 2**d``.
        """
        ad = self.scenario.coupling.adaptive
        tol = float(ad["tolerance"])
        h_max = min(h, float(ad.get("max_step", h)))
        d_min = max(0, math.ceil(math.log2(h / h_max) - 1e-12))
        d_max = max(d_min, math.floor(math.log2(h / float(ad["min_step"])) + 1e-12))
        d = min(max(d_min, self._depth - 1), d_max)
        states = self._save_states()
        try:
            def run(depth):
                self._restore_states(states)
                n = 2**depth
                for i in range(n):
                    self._substep(t + i * h / n, h / n)
                return np.array(self._record())

            coarse = run(d)
            used = d
            while d < d_max:
                fine = run(d + 1)
                used = d + 1
                self._peaks = np.maximum(self._peaks, np.abs(fine))
                err = float(np.max(np.abs(fine - coarse) / np.maximum(self._peaks, 1e-12)))
                if err <= tol:
                    break  # level d was good enough; the finer run is kept
                coarse = fine
                d += 1
            self._depth = d  # the next step starts one level coarser than d
            self.stats["substeps"] = self.stats.get("substeps", 0) + 2**used
            self.stats["max_depth"] = max(self.stats.get("max_depth", 0), used)
        finally:
            self._free_states(states)

    def _jacobian(self, Y, u, r) -> np.ndarray:
        n = u.size
        J = np.empty((n, n))
        for i in range(n):
            d = 1e-7 * max(1.0, abs(u[i]))
            up = u.copy()
            up[i] += d
            J[:, i] = ((up - Y(up)) - r) / d
        return J

    def run(self, progress=None) -> CoSimResult:
        """Run the scenario from start to stop.

        Parameters
        ----------
        progress : callable, optional
            ``progress(k, n)`` after each communication step (e.g. a tqdm update).

        Returns
        -------
        CoSimResult
            Always returned, also when a step fails (then ``status == "incomplete"``).
        """
        sc = self.scenario
        n = sc.n_steps
        t0, H = float(sc.start), self.H
        times, rows = [], []
        status, message, error = "complete", f"reached t = {sc.stop:g} s", None
        self._substep = {"jacobi": self._step_jacobi, "gauss-seidel": self._step_gauss_seidel,
                         "implicit": self._step_implicit}[self.algorithm]
        step = self._step_adaptive if sc.coupling.adaptive else self._substep
        start = _time.perf_counter()
        k = 0
        try:
            self._instantiate_and_initialize()
            times.append(t0)
            rows.append(self._record())
            self._peaks = np.abs(np.array(rows[0]))
            for k in range(n):
                t = t0 + k * H
                step(t, H)
                self.stats["steps"] += 1
                times.append(t0 + (k + 1) * H)
                rows.append(self._record())
                if progress is not None:
                    progress(k + 1, n)
        except (CoSimulationError, np.linalg.LinAlgError) as exc:
            status, error = "incomplete", exc
            message = str(exc)
        except KeyboardInterrupt as exc:
            status, error = "incomplete", exc
            message = f"interrupted at t = {times[-1] if times else t0:.9g} s"
        finally:
            for s in self.slaves:
                if self.pool is None:
                    s.close()
                else:
                    self.pool.release(s)
        self.stats["wall_time"] = _time.perf_counter() - start
        data = {ref: np.array([r[c] for r in rows]) for c, (_, _, ref) in
                enumerate(self.recorded)}
        units = {ref: v.unit for _, v, ref in self.recorded}
        result = CoSimResult(np.array(times), data, units, status, message, self.trace,
                             dict(self.stats), error=error)
        result.energy = energy_audit(self, result)
        return result


def energy_audit(master: Master, result: CoSimResult) -> dict:
    """Integrated power mismatch of every torque/speed connection pair.

    A pair is a connection of unit ``N.m`` from instance A to B together with a connection of
    unit ``rad/s`` from B back to A (the drive and the beam joint). With zero-order hold, A
    computes its power as ``tau_k * omega_k`` (the speed it was given) while B absorbs
    ``tau_k`` times its own speed over the step (trapezoidal mean); the difference integrated
    over the run is the energy the coupling created or destroyed.

    Returns
    -------
    dict
        ``"A.tau -> B.tau_in": {"speed": "B.omega", "energy_error": [J], "energy_b": [J]}``;
        only pairs whose three signals are recorded appear.
    """
    out = {}
    H = master.H
    for tl in master.links:
        if tl.src_var.unit != "N.m":
            continue
        for sl in master.links:
            if sl.src == tl.dst and sl.dst == tl.src and sl.src_var.unit == "rad/s":
                tau = result.data.get(tl.ref_src)
                omega = result.data.get(sl.ref_src)
                if tau is None or omega is None or tau.size < 2:
                    continue
                with np.errstate(over="ignore", invalid="ignore"):  # a diverged run
                    side_a = H * np.sum(tau[:-1] * omega[:-1])
                    side_b = H * np.sum(tau[:-1] * 0.5 * (omega[:-1] + omega[1:]))
                out[f"{tl.ref_src} -> {tl.ref_dst}"] = {
                    "speed": sl.ref_src, "energy_source_side": float(side_a),
                    "energy_sink_side": float(side_b),
                    "energy_error": float(side_b - side_a)}
    return out


def run_scenario(scenario, progress=None) -> CoSimResult:
    """Build a :class:`Master` for ``scenario`` and run it."""
    return Master(scenario).run(progress=progress)
