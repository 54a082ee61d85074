"""One design evaluation: a simulation with the scenario's master, scored for the optimiser.

:func:`evaluate` is what a Dask worker runs. It is a pure function of its task (a plain,
picklable dict made by :func:`make_task`); each worker process keeps its parsed scenarios and
an :class:`~orchestrator.fmi.InstancePool`, so it extracts and instantiates every FMU once and
resets the instances between evaluations.

Status of an evaluation
-----------------------
``ok``
    Simulated; every constraint holds.
``infeasible``
    A constraint is violated (screened before simulating when it is a property of the
    parameters -- gear ratio, convexity, linearised stability -- or of the trajectory), or the
    FMUs refused the parameters.
``failed``
    The co-simulation stopped early (an FMU returned discard/error/fatal, the implicit coupling
    did not converge); the message names instance, function and time.
``diverged``
    The trajectory left the finite range (NaN, inf or a magnitude above :data:`BLOW_UP`).

None of these raises: a bad design is a record, never a crash. Only an environment fault raises
:class:`EvaluationError`, and it is never a record (so never logged, never served from the
cache by ``--resume``): an FMU that cannot be instantiated here (``fmi2Instantiate`` fails
before any parameter is set: a worker without the FMU's runtime), an FMU file whose sha256 is
not the client's (rebuilt during the run,
a damaged copy on a worker), an FMU file that is missing or unreadable (``build/fmus`` deleted
during a run, a worker without the shipped copy), or an evaluation scenario that no longer
loads. A design whose parameters the FMUs refuse is ``infeasible`` only when every FMU file is
still there; otherwise the refusal is the missing file's, not the design's. On a Dask worker
the task comes through :func:`orchestrator.design.cluster.evaluate_shipped`, which points it at
the worker's own copies of the FMUs.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import socket
import time

import numpy as np

from slewgear.assembly import closed_loop_from_components
from slewgear.objectives import (
    closed_loop_spectral_abscissa,
    convexity_margin,
    deflection_margin,
    joint_settling_time,
    modal_ise,
    peak_abs,
    ratio_margin,
    residual_peak,
    settling_time,
    tip_angle,
    weighted_squared_error,
)
from slewgear.params import ParameterError

from ..cosim.comparison import component_for
from ..cosim.masters import accuracy, make_master
from ..errors import CoSimulationError, DivergenceError, EvaluationError, RegulatorDesignError
from ..fmu.slave import FmuUnit, InstancePool, ModelExchangeUnit
from ..scenario import ScenarioError, parse_scenario
from .problem import constraint_names, files_resolver

__all__ = ["BLOW_UP", "FEASIBILITY_TOLERANCE", "REFUSED", "UNKEYED", "unkeyed", "make_task",
           "task_key", "evaluate", "objective_terms", "constraint_values", "static_constraints",
           "judge"]

BLOW_UP = 1e6
"""A recorded signal larger than this in magnitude marks the run as diverged."""

FEASIBILITY_TOLERANCE = 1e-9
"""Constraint values >= -this count as satisfied."""

REFUSED = "parameters refused"
"""How an infeasible record's message starts when the model did not take its parameters."""

_WORKER: dict = {"scenarios": {}, "pool": None}
_INSTANTIATE_FAILED = "fmi2Instantiate failed"  # orchestrator.fmu.slave's words for it


def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def task_key(fmu_hashes: dict, evaluation_raw: dict, metrics: dict, parameters: dict) -> str:
    """Cache key of an evaluation.

    The sha256 over the FMU hashes, the evaluation scenario, the objective and constraint
    definitions and the full parameter set (floats by their exact repr).
    """
    params = {k: repr(float(v)) if isinstance(v, float) else v for k, v in parameters.items()}
    blob = _canonical({"fmus": fmu_hashes, "evaluation": evaluation_raw, "metrics": metrics,
                       "parameters": params})
    return hashlib.sha256(blob.encode()).hexdigest()


UNKEYED = ("name", "description", "output_dir")
"""Top-level scenario fields that no result depends on, left out of the key."""


def unkeyed(raw: dict) -> dict:
    """``raw`` (a scenario's JSON) without the :data:`UNKEYED` fields (a shallow copy).

    What the evaluations' keys and the logs' fingerprints (``orchestrate optimize`` and
    ``orchestrate study``) are made of.
    """
    return {k: v for k, v in raw.items() if k not in UNKEYED}


def make_task(problem, parameters: dict, fmu_hashes: dict, refused: str | None = None) -> dict:
    """The picklable task of one evaluation of ``problem`` at ``parameters``.

    ``refused`` is why the design cannot be simulated (its LQR design failed): the task then
    carries the design variables as ``parameters`` and :func:`evaluate` records the failure
    without simulating.

    The ``key`` depends neither on where the FMU files are nor on the :data:`UNKEYED` fields,
    so an evaluation is found again in a log that was moved, or by a study file that was
    renamed. Logs written before that keyed those fields: where the key differs from the one
    such a log holds, the task also carries it as ``legacy_key``
    (:meth:`~orchestrator.design.optimizer.Evaluator.keyed` looks both up).
    """
    ev = problem.evaluation
    metrics = {"objective": list(problem.objective), "constraints": list(problem.constraints)}
    raw = ev.raw
    portable = copy.deepcopy(raw)  # the key does not depend on where the FMU files are
    for inst in portable["instances"].values():
        inst["fmu"] = ""
    legacy = task_key(fmu_hashes, portable, metrics, parameters)
    key = task_key(fmu_hashes, unkeyed(portable), metrics, parameters)
    return {"key": key, "raw": raw,
            "fmu_files": dict(problem.fmu_files), "source": str(ev.source),
            "parameters": dict(parameters), "fmu_hashes": fmu_hashes, **metrics,
            **({} if legacy == key else {"legacy_key": legacy}),
            **({} if refused is None else {"refused": refused})}


def _scenario(task):
    """The parsed evaluation scenario of ``task`` (once per worker)."""
    skey = hashlib.sha256(_canonical(task["raw"]).encode()).hexdigest()
    cache = _WORKER["scenarios"]
    if skey not in cache:
        _check_files(task["fmu_files"].values())
        try:
            cache[skey] = parse_scenario(task["raw"], task["source"],
                                         resolve_fmu=files_resolver(task["fmu_files"]))
        except ScenarioError as exc:  # it loaded on the client: this worker's environment
            raise EvaluationError(f"worker {socket.gethostname()}:{os.getpid()}: the "
                                  f"evaluation scenario does not load here: {exc}") from None
    return cache[skey]


def _check_files(paths) -> None:
    """:class:`EvaluationError` naming the first FMU file that is not a readable file."""
    for path in paths:
        if not (os.path.isfile(path) and os.access(path, os.R_OK)):
            raise EvaluationError(
                f"worker {socket.gethostname()}:{os.getpid()}: FMU file {path} is missing or "
                f"unreadable (an environment fault, not a result of the design: nothing was "
                f"logged); rebuild it with 'orchestrate build' and run again with --resume")


def worker_pool():
    """The :class:`~orchestrator.fmu.slave.InstancePool` of this process (one per Dask worker)."""
    if _WORKER["pool"] is None:
        _WORKER["pool"] = InstancePool()
    return _WORKER["pool"]


def _check_fmus(scenario, hashes: dict) -> None:
    """Every FMU file is there and is the client's (its sha256), else :class:`EvaluationError`."""
    _check_files(inst.fmu for inst in scenario.instances.values())
    unit = ModelExchangeUnit if scenario.coupling.algorithm == "model-exchange" else FmuUnit
    for name, inst in scenario.instances.items():
        sha = unit.load(inst.fmu).sha256  # the master's own unit: read and hashed once
        if hashes.get(name) not in (None, sha):
            raise EvaluationError(
                f"worker {socket.gethostname()}:{os.getpid()}: instance {name!r}: {inst.fmu} "
                f"has sha256 {sha[:12]}..., the client's has {hashes[name][:12]}... (the file "
                f"changed since the run started, or the copy is damaged: an environment fault, "
                f"nothing was logged); rebuild the FMUs and run again with --resume")


def static_constraints(scenario, constraints) -> dict[str, float]:
    """Constraints that are properties of the parameters (no simulation needed)."""
    built = {}

    def component(name):  # each instance's component is built (and validated) once
        if name not in built:
            built[name] = component_for(scenario, name)
        return built[name]

    out = {}
    loop = None
    for c in constraints:
        kind = c["type"]
        if kind == "min_ratio":
            out[c["name"]] = ratio_margin(component(c["drive"]).gear, c["minimum"])
        elif kind == "convex":
            out[c["name"]] = convexity_margin(component(c["drive"]).gear) - c["margin"]
        elif kind == "stable":
            if loop is None:

                roles = scenario.reference
                loop, _ = closed_loop_from_components(
                    component(roles["beam"]), [component(d) for d in roles["drives"]],
                    component(roles["controller"]))
            span = min(g.theta_max for g in loop.gears)
            angles = np.linspace(0.0, span, int(c["angles"]))
            abscissa = closed_loop_spectral_abscissa(loop.structure, loop.gain, loop.gears,
                                                     loop.motors, angles=angles)
            out[c["name"]] = -abscissa - c["margin"]
    return out


def _index(t, when) -> int:
    return int(np.argmin(np.abs(np.asarray(t) - when)))


def _finite_time(t, ts: float) -> float:
    """A settling time, or the run's length when the signal has not settled by its end."""
    return float(t[-1] - t[0]) if not np.isfinite(ts) else ts


def _slew(t, data: dict, term: dict) -> float:
    """A ``slew`` term: what the slew does at the beam tips (``term["measure"]``)."""
    joints, measure = term["joints"], term["measure"]
    deflections = [data[j["deflection"]] for j in joints]
    if measure == "tip_peak":
        return max(peak_abs(w) for w in deflections)
    targets = [j["target"] for j in joints]
    hub = [data[j["angle"]] for j in joints]
    if measure == "tip_settling_time":
        tips = [tip_angle(a, w, j["length"]) for a, w, j in zip(hub, deflections, joints,
                                                                strict=True)]
        return _finite_time(t, joint_settling_time(t, tips, targets, term["band"]))
    settled = joint_settling_time(t, hub, targets, term["band"])
    if measure == "hub_settling_time":
        return _finite_time(t, settled)
    return residual_peak(t, deflections, settled)  # residual_vibration


def objective_terms(t, data: dict, terms) -> dict[str, float]:
    """Value of every objective term (unweighted) on a trajectory.

    Parameters
    ----------
    t : ndarray
        Communication points [s].
    data : dict
        ``"instance.variable" -> values``.
    terms : sequence of dict
        Objective terms of a :class:`~orchestrator.design_problem.DesignProblem`.

    Notes
    -----
    A settling time (``settling_time``, ``slew`` tip or hub settling) of a signal still outside
    its band at the end of the run is the run's length. A ``slew`` term's joints carry the
    beam ``length`` the problem resolved; its ``residual_vibration`` is the largest tip
    deflection once every joint angle has settled (from the last sample if one has not).
    """
    out = {}
    for term in terms:
        kind = term["type"]
        if kind == "point":
            k = _index(t, term["time"])
            entries = term["terms"]
            out[term["name"]] = weighted_squared_error(
                [data[e["signal"]][k] for e in entries], [e["target"] for e in entries],
                [e["weight"] for e in entries], term["scale"])
        elif kind == "modal_ise":
            out[term["name"]] = modal_ise(t, [data[s] for s in term["signals"]])
        elif kind == "peak":
            out[term["name"]] = peak_abs(data[term["signal"]])
        elif kind == "settling_time":
            out[term["name"]] = _finite_time(t, settling_time(t, data[term["signal"]],
                                                              term["target"], term["band"]))
        elif kind == "slew":
            out[term["name"]] = _slew(t, data, term)
    return out


def constraint_values(t, data: dict, constraints) -> dict[str, float]:
    """Trajectory constraints (feasible when >= 0)."""
    out = {}
    for c in constraints:
        kind = c["type"]
        if kind == "signal_bounds":
            v = np.asarray(data[c["signal"]])
            if "time" in c:
                lo = hi = float(v[_index(t, c["time"])])
            else:
                lo, hi = float(np.min(v)), float(np.max(v))
            if "lower" in c:
                out[f"{c['name']}.lower"] = lo - c["lower"]
            if "upper" in c:
                out[f"{c['name']}.upper"] = c["upper"] - hi
        elif kind == "final_angle":
            v = np.asarray(data[c["signal"]])
            k = _index(t, c["time"]) if "time" in c else len(v) - 1
            out[c["name"]] = c["tolerance"] - abs(float(v[k]) - c["target"])
        elif kind == "settling_time":
            v = np.asarray(data[c["signal"]])
            ts = settling_time(t, v, c["target"], c["band"])
            if not np.isfinite(ts):  # outside the band at the end: later than the run, by how
                excess = abs(float(v[-1]) - c["target"]) / (c["band"] * abs(c["target"]))
                ts = float(t[-1]) + (excess - 1.0)  # far it still is (finite for the optimiser)
            out[c["name"]] = c["by"] - ts
        elif kind == "tip_deflection":
            out[c["name"]] = deflection_margin([data[s] for s in c["signals"]], c["lengths"],
                                               c["fraction"])
    return out


def evaluate(task: dict) -> dict:
    """Run one evaluation (on a worker) and return its record.

    Parameters
    ----------
    task : dict
        From :func:`make_task`.

    Returns
    -------
    dict
        ``key``, ``status``, ``message``, ``objective`` (None when not simulated),
        ``terms``, ``constraints`` (name -> value, feasible when >= 0), ``feasible``,
        ``master`` (the master and its accuracy settings,
        :func:`~orchestrator.cosim.masters.accuracy`), ``wall_time`` [s], ``worker``, ``fmi``
        (instantiations and reuses of this worker).

    Raises
    ------
    EvaluationError
        Only for environment faults (see the module docstring).
    """
    start = time.perf_counter()
    rec = {"key": task["key"], "status": "ok", "message": "", "objective": None, "terms": {},
           "constraints": {}, "feasible": False,
           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    base = _scenario(task)
    try:
        rec["master"] = accuracy(base)  # the design's parameters do not change it
    except CoSimulationError as exc:
        raise EvaluationError(f"the evaluation scenario cannot be run: {exc}") from None
    _check_fmus(base, task["fmu_hashes"])
    pool = worker_pool()
    values = {}
    try:
        if task.get("refused"):
            raise RegulatorDesignError(task["refused"])
        sc = base.with_parameters(task["parameters"])
        values.update(static_constraints(sc, task["constraints"]))
        _simulate(sc, pool, task, rec, values)
    except (ScenarioError, ParameterError) as exc:
        _check_files(inst.fmu for inst in base.instances.values())  # the file's, not the design's
        rec["status"], rec["message"] = "infeasible", f"{REFUSED}: {exc}"
    except RegulatorDesignError as exc:
        rec["status"], rec["message"] = "failed", str(exc)
    except (CoSimulationError, np.linalg.LinAlgError, ValueError, ArithmeticError) as exc:
        _check_files(inst.fmu for inst in base.instances.values())
        rec["status"], rec["message"] = "failed", f"{type(exc).__name__}: {exc}"
    judge(rec, values, task["constraints"])
    rec["wall_time"] = time.perf_counter() - start
    rec["fmi"] = {"instantiated": pool.instantiated, "reused": pool.reused}
    return rec


def _simulate(sc, pool, task: dict, rec: dict, values: dict) -> None:
    """Simulate one design; its objective terms into ``rec``, constraints into ``values``.

    The master is the scenario's (:func:`~orchestrator.cosim.masters.make_master`).

    Raises
    ------
    EvaluationError
        If no master can run the evaluation scenario (an unknown algorithm, a model the
        model-exchange master has no FMI 3.0 build of): a property of the problem, the same
        for every design, so never a record.
    """
    try:
        master = make_master(sc, pool)
    except CoSimulationError as exc:
        raise EvaluationError(f"the evaluation scenario cannot be run: {exc}") from None
    result = master.run()
    if isinstance(result.error, KeyboardInterrupt):
        raise KeyboardInterrupt  # the user's Ctrl-C / SIGTERM, not a bad design
    if not result.complete and _INSTANTIATE_FAILED in result.message:
        # before any parameter is set: this machine cannot run the FMU, whatever the design
        raise EvaluationError(f"worker {socket.gethostname()}:{os.getpid()}: {result.message} "
                              f"(an environment fault, not a result of the design: nothing "
                              f"was logged)")
    if isinstance(result.error, DivergenceError):  # the master stopped a blow-up early
        rec["status"], rec["message"] = "diverged", result.message
        return
    if not result.complete:
        rec["status"], rec["message"] = "failed", result.message
        return
    bad = next((k for k, v in result.data.items()
                if not (np.all(np.isfinite(v)) and np.max(np.abs(v)) <= BLOW_UP)), None)
    if bad is not None:
        rec["status"] = "diverged"
        rec["message"] = f"{bad} left the finite range (|value| > {BLOW_UP:g} or NaN)"
        return
    terms = objective_terms(result.t, result.data, task["objective"])
    rec["terms"] = terms
    rec["objective"] = float(sum(term["weight"] * terms[term["name"]]
                                 for term in task["objective"]))
    values.update(constraint_values(result.t, result.data, task["constraints"]))


def judge(rec: dict, values: dict, constraints) -> None:
    """Every constraint in the problem's order (NaN if not computed) and the verdict."""
    rec["constraints"] = {n: float(values.get(n, np.nan)) for n in constraint_names(constraints)}
    violated = [n for n, v in rec["constraints"].items()
                if not (np.isfinite(v) and v >= -FEASIBILITY_TOLERANCE)]
    rec["feasible"] = rec["status"] == "ok" and not violated
    if rec["status"] == "ok" and violated:
        rec["status"] = "infeasible"
        rec["message"] = "violated: " + ", ".join(violated)
