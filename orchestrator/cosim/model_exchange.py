"""The model-exchange master: FMI 3.0 Model Exchange FMUs assembled into one ODE.

``coupling.algorithm: "model-exchange"`` runs the FMI 3.0 build (``orchestrate build --fmi 3``,
:mod:`orchestrator.fmu.build3`) of each built-in instance as Model Exchange and integrates all
their continuous states together with ``scipy.integrate.solve_ivp`` (LSODA, Radau or BDF at the
scenario's ``rtol`` / ``atol``), as the monolithic model does: no sampled coupling, so no
step-size limit from the loop's fast pole.

One right-hand-side evaluation is one pass of ``fmi3SetTime`` (when the time changed) and
``fmi3SetContinuousStates``, then the connections in dependency order, then
``fmi3GetContinuousStateDerivatives``. A connection from an output that is a continuous state
takes the value just set, from the state vector; every other source FMU is read once, in one
``fmi3GetFloat64``, as soon as the inputs its outputs depend on are known, and each FMU's
inputs are written in one ``fmi3SetFloat64`` right before that (see :meth:`_plan`). The FMUs'
C functions are called directly, with prebuilt ctypes arrays. An algebraic loop (outputs that
depend on each other's inputs) is refused.

The Jacobian is solve_ivp's finite difference; for Radau and BDF its sparsity pattern comes from
the FMUs' declared dependencies (derivatives and outputs on states and inputs, followed through
the connections) when it lets columns be grouped (``coupling.model_exchange.jacobian``
``"auto"``); LSODA takes no pattern. ``experiment.step`` is the output interval: the states are
returned on ``t_k = t0 + k step`` (``t_eval``) and the recorded outputs evaluated there, so the
result files are those of ``orchestrate run`` (:mod:`orchestrator.cosim.results`).
"""

from __future__ import annotations

import ctypes
import time as _time
from dataclasses import dataclass

import numpy as np

from ..errors import CoSimulationError
from ..files import private_temp_dir, sha256_file
from ..fmu.build3 import ensure_built3
from .comparison import compare, reference_for
from .comparison import run_and_compare as cosim_run_and_compare
from .energy import energy_audit
from .master import CoSimResult, Master

__all__ = ["ALGORITHM", "ModelExchangeMaster", "make_master", "run_and_compare",
           "column_groups"]

ALGORITHM = "model-exchange"
"""The value of ``coupling.algorithm`` that selects this master."""


def make_master(scenario):
    """The master for ``scenario``: :class:`ModelExchangeMaster` or the co-simulation Master."""
    if scenario.coupling.algorithm == ALGORITHM:
        return ModelExchangeMaster(scenario)
    return Master(scenario)


def run_and_compare(scenario):
    """Run ``scenario`` with its master and compare it with the monolithic reference.

    Returns
    -------
    tuple
        ``(result, reference, table)`` as :func:`orchestrator.cosim.comparison.run_and_compare`.
    """
    if scenario.coupling.algorithm != ALGORITHM:
        return cosim_run_and_compare(scenario)
    result = ModelExchangeMaster(scenario).run()
    ref = reference_for(scenario)
    return result, ref, compare(result.t, result.data, ref.t, ref.data)


@dataclass(frozen=True)
class _Var:
    name: str
    vr: int
    type: str
    unit: str


@dataclass
class _Link:
    """A connection resolved to instance indices (what :func:`energy_audit` reads)."""

    src: int
    src_var: _Var
    dst: int
    dst_var: _Var
    ref_src: str
    ref_dst: str


class _Unit:
    """An FMI 3.0 FMU file read and extracted once: what :mod:`.results` records of it."""

    def __init__(self, path):
        from fmpy import extract, read_model_description

        self.path = path
        self.sha256 = sha256_file(path)
        md = read_model_description(str(path))
        if not md.fmiVersion.startswith("3.") or md.modelExchange is None:
            raise CoSimulationError(f"model-exchange: expected an FMI 3.0 Model Exchange FMU "
                                    f"at {path} but found FMI {md.fmiVersion}"
                                    f"{'' if md.modelExchange else ' without Model Exchange'}")
        self.md = md
        self.identifier = md.modelExchange.modelIdentifier
        self.variables = {v.name: _Var(v.name, v.valueReference, v.type, v.unit or "")
                          for v in md.modelVariables}
        self.state_vrs = [d.variable.derivative.valueReference for d in md.derivatives]
        by_vr = {v.valueReference: v.name for v in md.modelVariables}
        inputs = {v.name for v in md.modelVariables if v.causality == "input"}
        states = {by_vr[vr] for vr in self.state_vrs}
        self.input_deps, self.state_deps = {}, {}
        for u in md.outputs:
            deps = u.dependencies
            names = None if deps is None else [d.name for d in deps]
            self.input_deps[u.variable.name] = (sorted(inputs) if names is None
                                                else [n for n in names if n in inputs])
            self.state_deps[u.variable.name] = (
                [u.variable.name] if u.variable.name in states  # the output is the state
                else sorted(states) if names is None else [n for n in names if n in states])
        self.derivative_deps = []
        for d in md.derivatives:
            names = (sorted(inputs | states) if d.dependencies is None
                     else [v.name for v in d.dependencies])
            self.derivative_deps.append(names)
        self.state_names = [by_vr[vr] for vr in self.state_vrs]
        self.unzipdir = extract(str(path), unzipdir=str(private_temp_dir("slewgear-fmu3-")))


class _Instance:
    """One Model Exchange instance: its raw FMI functions and buffers for states and derivatives.

    A pass calls the FMU's C functions directly (fmpy's ctypes functions with their argument
    types, without fmpy's per-call wrapper, which cost about 4.5 us a call); every status is
    checked by :func:`_check`.
    """

    def __init__(self, name, unit, messages):
        from fmpy.fmi3 import FMU3Model

        self.name, self.unit = name, unit
        self.fmu = FMU3Model(guid=unit.md.guid, unzipDirectory=unit.unzipdir,
                             modelIdentifier=unit.identifier, instanceName=name)

        def log(env, status, category, message):
            messages.append((name, int(status), message.decode("utf-8", "replace")))

        self.fmu.instantiate(loggingOn=False, logMessage=log)
        self.c = self.fmu.component
        raw = self.fmu._functions
        self.get_float64 = raw["fmi3GetFloat64"]
        self.set_float64 = raw["fmi3SetFloat64"]
        self._set_time = raw["fmi3SetTime"]
        self._set_states = raw["fmi3SetContinuousStates"]
        self._derivatives = raw["fmi3GetContinuousStateDerivatives"]
        self.time = None  # the time last set, so that a pass at the same t sets none
        self.nx = len(unit.state_vrs)
        self._x = (ctypes.c_double * max(self.nx, 1))()
        self._dx = (ctypes.c_double * max(self.nx, 1))()
        self.x = np.frombuffer(self._x)[: self.nx]
        self.dx = np.frombuffer(self._dx)[: self.nx]

    def set_time(self, t):
        if t != self.time:
            _check(self, "fmi3SetTime", self._set_time(self.c, t))
            self.time = t

    def set_states(self, x):
        self.x[:] = x
        _check(self, "fmi3SetContinuousStates", self._set_states(self.c, self._x, self.nx))

    def derivatives(self):
        _check(self, "fmi3GetContinuousStateDerivatives",
               self._derivatives(self.c, self._dx, self.nx))
        return self.dx

    def states(self):
        self.fmu.fmi3GetContinuousStates(self.fmu.component, self._x, self.nx)
        return self.x.copy()

    def nominals(self):
        self.fmu.fmi3GetNominalsOfContinuousStates(self.fmu.component, self._x, self.nx)
        return self.x.copy()

    def close(self):
        for call in (self.fmu.terminate, self.fmu.freeInstance):
            try:
                call()
            except Exception:  # noqa: BLE001 - releasing never stops the run
                pass


def _check(inst, function, status):
    if status > 1:  # worse than fmi3Warning
        raise CoSimulationError(f"model-exchange: {inst.name}: {function} returned status "
                                f"{status}")


class _Batch:
    """A get or set of Float64 values of one instance, with its ctypes buffers."""

    def __init__(self, inst, vrs, positions):
        self.inst, self.n = inst, len(vrs)
        self.vrs = (ctypes.c_uint32 * self.n)(*vrs)
        self.buf = (ctypes.c_double * self.n)()
        self.values = np.frombuffer(self.buf)
        self.positions = np.array(positions, dtype=int)

    def get(self, into):
        inst = self.inst
        _check(inst, "fmi3GetFloat64", inst.get_float64(inst.c, self.vrs, self.n, self.buf,
                                                        self.n))
        into[self.positions] = self.values

    def set(self, source):
        self.values[:] = source[self.positions]
        inst = self.inst
        _check(inst, "fmi3SetFloat64", inst.set_float64(inst.c, self.vrs, self.n, self.buf,
                                                        self.n))


class ModelExchangeMaster:
    """Runs one scenario whose ``coupling.algorithm`` is ``"model-exchange"``.

    Parameters
    ----------
    scenario : Scenario
        Validated scenario; every instance a built-in model (its FMI 3.0 build is used).
    resolve_fmu : callable, optional
        ``resolve_fmu(model) -> Path`` of the FMI 3.0 FMU; default
        :func:`orchestrator.fmu.build3.ensure_built3` (builds on demand).

    Attributes
    ----------
    names : list of str
        Instance names; ``units`` their FMI 3.0 FMUs (``path``, ``sha256``), as the
        co-simulation master has them for the result files.
    links : list
        The connections, resolved.
    """

    def __init__(self, scenario, resolve_fmu=None):
        self.scenario = scenario
        self.options = scenario.model_exchange
        resolve = resolve_fmu or ensure_built3
        self.names = list(scenario.instances)
        self.units = []
        for name, inst in scenario.instances.items():
            if inst.builtin is None:
                raise CoSimulationError(f"model-exchange: instance {name!r} is not a built-in "
                                        f"model ({inst.fmu}); this master runs the FMI 3.0 "
                                        f"build of the built-in models")
            self.units.append(_Unit(resolve(inst.builtin)))
        index = {n: i for i, n in enumerate(self.names)}
        self.links = []
        for c in scenario.connections:
            i, j = index[c.source], index[c.target]
            self.links.append(_Link(i, self._var(i, c.source_var), j, self._var(j, c.target_var),
                                    c.source_ref, c.target_ref))
        self.recorded = []
        for ref in scenario.outputs:
            inst, var = ref.split(".", 1)
            self.recorded.append((index[inst], self._var(index[inst], var), ref))
        self.waves = self._schedule()
        self._record_plan = None
        self.stats = {"rhs_evaluations": 0, "jacobians": 0, "lu_decompositions": 0,
                      "output_points": 0}

    def _var(self, i, name) -> _Var:
        try:
            return self.units[i].variables[name]
        except KeyError:
            raise CoSimulationError(f"model-exchange: {self.names[i]}: the FMI 3.0 FMU has no "
                                    f"variable {name!r}") from None

    def _schedule(self) -> list:
        """The connections in dependency order, as waves of ``(reads, writes)``.

        Raises
        ------
        CoSimulationError
            For an algebraic loop (outputs that wait on each other's inputs).
        """
        pending = list(range(len(self.links)))
        set_inputs = set()  # (instance, input name) already set in this pass
        waves = []
        while pending:
            ready = [k for k in pending if all(
                (self.links[k].src, u) in set_inputs or not self._connected(self.links[k].src, u)
                for u in self.units[self.links[k].src].input_deps.get(
                    self.links[k].src_var.name, []))]
            if not ready:
                loop = sorted({self.links[k].ref_src for k in pending})
                raise CoSimulationError(f"model-exchange: algebraic loop through {', '.join(loop)}"
                                        f" (outputs that depend on each other's inputs)")
            waves.append(ready)
            for k in ready:
                set_inputs.add((self.links[k].dst, self.links[k].dst_var.name))
            pending = [k for k in pending if k not in ready]
        return waves

    def _connected(self, i, input_name) -> bool:
        return any(k.dst == i and k.dst_var.name == input_name for k in self.links)

    # -- the assembled ODE -------------------------------------------------------------------
    def _plan(self, instances):
        """The operations of one pass: ``(from_states, to_links, ops)``.

        A connection whose source output is one of its FMU's continuous states (the beams'
        angles and rates) takes the value the pass has just set, from the state vector: no
        get. The other sources are read in dependency order, each instance once, all its
        outputs in one ``fmi3GetFloat64`` as soon as every input they depend on is known;
        inputs are written lazily, each instance's in one ``fmi3SetFloat64`` right before its
        outputs are read, and whatever is left before the derivatives. So each FMU sees at
        most one get and one set a pass. If outputs of one instance wait on each other through
        other FMUs (no order by instance exists), the reads follow :attr:`waves` instead (one
        get per instance and wave).
        """
        offsets = np.cumsum([0, *[inst.nx for inst in instances]])
        from_states, to_links = [], []
        for k, link in enumerate(self.links):
            unit = self.units[link.src]
            name = link.src_var.name
            if name in unit.state_names and unit.state_deps.get(name) == [name]:
                from_states.append(int(offsets[link.src]) + unit.state_names.index(name))
                to_links.append(k)
        direct = set(to_links)
        order = self._instance_order(direct)
        rounds = ([[k for k in range(len(self.links)) if self.links[k].src == i]
                   for i in order] if order is not None else self.waves)
        ops, pending = [], {}
        for k in sorted(direct):
            pending.setdefault(self.links[k].dst, []).append(k)
        for wave in rounds:
            reads = {}
            for k in wave:
                if k not in direct:
                    reads.setdefault(self.links[k].src, []).append(k)
            for src, ks in reads.items():
                if pending.get(src):
                    ops.append(("set", self._batch(instances[src], pending.pop(src), "dst")))
                ops.append(("get", self._batch(instances[src], ks, "src")))
            for k in wave:
                if k not in direct:
                    pending.setdefault(self.links[k].dst, []).append(k)
        for dst, ks in pending.items():
            if ks:
                ops.append(("set", self._batch(instances[dst], ks, "dst")))
        return np.array(from_states, dtype=int), np.array(to_links, dtype=int), ops

    def _instance_order(self, direct):
        """Instances whose outputs are read, in an order that reads each once; None if none."""
        known = set(direct)  # links whose value is known
        feeds = {(k.dst, k.dst_var.name): n for n, k in enumerate(self.links)}
        waiting = {}
        for n, k in enumerate(self.links):
            if n not in direct:
                waiting.setdefault(k.src, set()).add(k.src_var.name)
        order = []
        while waiting:
            ready = [i for i, outs in waiting.items() if all(
                feeds.get((i, u)) is None or feeds[(i, u)] in known
                for out in outs for u in self.units[i].input_deps.get(out, []))]
            if not ready:
                return None
            for i in sorted(ready):
                order.append(i)
                known |= {n for n, k in enumerate(self.links) if k.src == i}
                del waiting[i]
        return order

    def _batch(self, inst, links, end):
        var = [getattr(self.links[k], f"{end}_var").vr for k in links]
        return _Batch(inst, var, links)

    def _propagate(self, x) -> None:
        values = self._link_values
        from_states, to_links, ops = self._waves_plan
        if to_links.size:
            values[to_links] = x[from_states]
        for kind, batch in ops:
            if kind == "get":
                batch.get(values)
            else:
                batch.set(values)

    def _put_states(self, t, x) -> None:
        for inst, sl in zip(self.instances, self.slices, strict=True):
            inst.set_time(t)
            if inst.nx:
                inst.set_states(x[sl])
        self._propagate(x)

    def rhs(self, t, x) -> np.ndarray:
        """The assembled right-hand side: one pass over states, connections, derivatives."""
        self.stats["rhs_evaluations"] += 1
        self._put_states(t, x)
        out = np.empty(self.n_states)
        for inst, sl in zip(self.instances, self.slices, strict=True):
            if inst.nx:
                out[sl] = inst.derivatives()
        return out

    def sparsity(self) -> np.ndarray:
        """Which derivatives depend on which states, from the declared dependencies.

        An input stands for the source output it is connected to, whose own dependencies (its
        FMU's states, and its inputs in turn) are followed through the connections.
        """
        offsets = {i: sl.start for i, sl in enumerate(self.slices)}
        state_index = {(i, n): offsets[i] + k for i, u in enumerate(self.units)
                       for k, n in enumerate(u.state_names)}
        feeds = {(k.dst, k.dst_var.name): (k.src, k.src_var.name) for k in self.links}

        def closure(i, name, seen):
            if (i, name) in state_index:
                return {state_index[(i, name)]}
            if (i, name) in seen:
                return set()
            seen.add((i, name))
            if (i, name) in feeds:  # an input: follow its source output
                src, out = feeds[(i, name)]
                unit = self.units[src]
                found = {state_index[(src, s)] for s in unit.state_deps.get(out, [])}
                for u in unit.input_deps.get(out, []):
                    found |= closure(src, u, seen)
                return found
            return set()  # an unconnected input: constant

        pattern = np.zeros((self.n_states, self.n_states), dtype=bool)
        for i, unit in enumerate(self.units):
            for k, deps in enumerate(unit.derivative_deps):
                for name in deps:
                    for col in closure(i, name, set()):
                        pattern[offsets[i] + k, col] = True
        return pattern

    # -- life cycle --------------------------------------------------------------------------
    def _initialize(self) -> np.ndarray:
        sc = self.scenario
        self.messages = []
        self.instances = []
        for name, unit, inst in zip(self.names, self.units, sc.instances.values(), strict=True):
            me = _Instance(name, unit, self.messages)
            self.instances.append(me)
            for pname, value in inst.parameters.items():
                v = unit.variables[pname]
                if v.type == "Int32":
                    me.fmu.setInt32([v.vr], [int(value)])
                else:
                    me.fmu.setFloat64([v.vr], [float(value)])
        sizes = [u.nx for u in self.instances]
        bounds = np.cumsum([0, *sizes])
        self.slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:],
                                                             strict=True)]
        self.n_states = int(bounds[-1])
        self._link_values = np.zeros(len(self.links))
        self._waves_plan = self._plan(self.instances)
        self._record_plan = None
        t0 = float(sc.start)
        for me in self.instances:
            me.fmu.enterInitializationMode(startTime=t0, stopTime=float(sc.stop))
        for me in self.instances:
            me.set_time(t0)
        x_start = np.concatenate([me.states() for me in self.instances if me.nx]
                                 or [np.zeros(0)])
        self._propagate(x_start)
        for me in self.instances:
            me.fmu.exitInitializationMode()
        errors = [f"{n}: {m}" for n, status, m in self.messages if status >= 3]
        if errors:
            raise CoSimulationError("model-exchange: initialisation failed: "
                                    + " | ".join(errors))
        for me in self.instances:
            me.fmu.enterContinuousTimeMode()
        x0 = np.concatenate([me.states() for me in self.instances if me.nx] or [np.zeros(0)])
        self.nominals = np.concatenate([me.nominals() for me in self.instances if me.nx]
                                       or [np.zeros(0)])
        return x0

    def _release(self) -> None:
        for me in getattr(self, "instances", []):
            me.close()

    def run(self, progress=None, should_stop=None) -> CoSimResult:
        """Integrate the assembled ODE from start to stop and record the outputs.

        Parameters
        ----------
        progress : callable, optional
            ``progress(k, n)`` for each output point recorded.
        should_stop : callable, optional
            Asked before integrating and between recorded points; True ends the run,
            incomplete.

        Returns
        -------
        CoSimResult
            As the co-simulation master's; ``stats`` holds the solver's counts.
        """
        from scipy.integrate import solve_ivp

        sc, opt = self.scenario, self.options
        n = sc.n_steps
        grid = sc.start + sc.coupling.step * np.arange(n + 1)
        grid[-1] = sc.stop
        start = _time.perf_counter()
        times, rows = [], []
        status, message, error = "complete", f"reached t = {sc.stop:g} s", None
        try:
            x0 = self._initialize()
            if should_stop is not None and should_stop():
                raise KeyboardInterrupt
            kwargs = {}
            if opt["method"] in ("Radau", "BDF") and opt["jacobian"] != "dense":
                pattern = self.sparsity()
                groups = column_groups(pattern)
                self.stats["jacobian_groups"] = groups
                if opt["jacobian"] == "sparse" or groups < self.n_states:
                    kwargs["jac_sparsity"] = pattern
            sol = solve_ivp(self.rhs, (sc.start, sc.stop), x0, method=opt["method"],
                            t_eval=grid, rtol=opt["rtol"], atol=opt["atol"] * self.nominals,
                            **kwargs)
            self.stats.update(jacobians=int(sol.njev), lu_decompositions=int(sol.nlu),
                              solver_rhs_evaluations=int(sol.nfev))
            for k, t in enumerate(sol.t):
                x = sol.y[:, k]
                self._put_states(t, x)
                times.append(float(t))
                rows.append(self._record(x))
                self.stats["output_points"] += 1
                if progress is not None:
                    progress(k, n)
            if not sol.success:
                status, message = "incomplete", f"solve_ivp ({opt['method']}): {sol.message}"
        except CoSimulationError as exc:
            status, error, message = "incomplete", exc, str(exc)
        except KeyboardInterrupt as exc:
            status, error = "incomplete", exc
            message = f"interrupted at t = {times[-1] if times else sc.start:.9g} s"
        except Exception as exc:  # an FMI call that failed (fmpy raises its own exceptions)
            status, error = "incomplete", CoSimulationError(f"model-exchange: {exc}")
            message = str(error)
        finally:
            self._release()
        self.stats["wall_time"] = _time.perf_counter() - start
        self.stats["steps"] = max(len(times) - 1, 0)
        data = {ref: np.array([r[c] for r in rows]) for c, (_, _, ref) in enumerate(self.recorded)}
        units = {ref: v.unit for _, v, ref in self.recorded}
        result = CoSimResult(np.array(times), data, units, status, message, [],
                             dict(self.stats, method=opt["method"], rtol=opt["rtol"],
                                  atol=opt["atol"]), error=error)
        result.energy = energy_audit(self.links, sc.coupling.step, result)
        return result

    def _record(self, x) -> list[float]:
        """The recorded outputs after :meth:`_put_states` at ``x``.

        States come from ``x``, the others with one ``fmi3GetFloat64`` per instance.
        """
        if self._record_plan is None:
            offsets = np.cumsum([0, *[inst.nx for inst in self.instances]])
            by_instance, columns, positions = {}, [], []
            for c, (i, var, _) in enumerate(self.recorded):
                if var.type != "Float64":
                    raise CoSimulationError(f"model-exchange: can record Float64 variables "
                                            f"only, not {self.recorded[c][2]} ({var.type})")
                unit = self.units[i]
                if var.name in unit.state_names and unit.state_deps.get(var.name) == [var.name]:
                    columns.append(c)
                    positions.append(int(offsets[i]) + unit.state_names.index(var.name))
                    continue
                by_instance.setdefault(i, ([], []))
                by_instance[i][0].append(var.vr)
                by_instance[i][1].append(c)
            self._record_plan = (np.array(columns, dtype=int), np.array(positions, dtype=int),
                                 [_Batch(self.instances[i], v, p)
                                  for i, (v, p) in by_instance.items()])
        columns, positions, batches = self._record_plan
        out = np.empty(len(self.recorded))
        out[columns] = x[positions]
        for batch in batches:
            batch.get(out)
        return out.tolist()


def column_groups(pattern: np.ndarray) -> int:
    """Number of finite-difference groups of a Jacobian pattern (greedy, in column order).

    Columns that share no row can be perturbed together: a pattern with ``g`` groups costs
    ``g`` right-hand-side evaluations per Jacobian instead of one per column.
    """
    groups = []  # rows touched by each group
    for col in pattern.T:
        for rows in groups:
            if not np.any(rows & col):
                rows |= col
                break
        else:
            groups.append(col.copy())
    return len(groups)
