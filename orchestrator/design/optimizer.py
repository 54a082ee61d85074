"""The outer design loop: scipy.optimize over FMU parameters, evaluations on Dask distributed.

:class:`Evaluator` turns batches of design points into evaluation records: it looks each one up
in the cache (keyed by FMU hashes, evaluation settings and parameters; filled from the log on
``--resume``), submits the rest to the Dask cluster in parallel (one co-simulation per task,
:func:`orchestrator.design.cluster.evaluate_shipped`: the FMUs shipped to each worker once, no
client path in a task), and appends every completed one to the
:class:`~orchestrator.design.evaluation_log.EvaluationLog` before the optimiser sees its value.

A task that comes back with an exception instead of a record -- a lost worker (``KilledWorker``
once the scheduler has retried it on ``distributed.scheduler.allowed-failures`` workers), a
closed connection, a worker without the shipped FMUs or with another slewgear -- is an
environment fault: the run stops with :class:`~orchestrator.errors.EvaluationError` and
nothing is logged for that design, so ``--resume`` simulates it again.

:func:`optimize` runs the problem's method:

``SLSQP`` (default) and ``trust-constr``
    Gradient-based, constrained: the modern counterparts of the seed's GRG. Gradients of the
    objective and of every constraint come from one batch of forward differences (n + 1
    co-simulations evaluated in parallel), so the optimiser's calls for f, grad f, c and
    grad c at one point cost one batch.
``differential_evolution``
    Global search; the population of each generation is one parallel batch (scipy's
    ``vectorized`` mode, no polishing).

The optimisers are deterministic given their inputs, so a resumed run replays the same points,
finds them in the cache and continues where the crashed one stopped.

A design whose evaluation failed or diverged has no objective value: the gradient methods see
:data:`FAILED_VALUE` and violated constraints (their line search backs off), differential
evolution sees ``inf``.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import numpy as np

from ..errors import EvaluationError, RegulatorDesignError
from ..files import sha256_file
from . import cluster
from .evaluation import evaluate, make_task

__all__ = ["FAILED_VALUE", "LOCAL_DASHBOARD", "BudgetExhausted", "Evaluator", "LogEnded",
           "OptimizeResult", "fd_points", "optimize", "start_client",
           "close_client"]

FAILED_VALUE = 1e10
"""Objective the gradient methods see for a design that could not be simulated."""


class BudgetExhausted(Exception):  # noqa: N818 - a signal, not an error
    """The evaluation budget (``algorithm.max_evaluations``) is used up."""


class LogEnded(Exception):  # noqa: N818 - a signal, not an error
    """A log-only evaluator was asked for a design its log does not hold."""


LOCAL_DASHBOARD = "127.0.0.1:0"
"""Where a local cluster's dashboard listens by default: a free port, this machine only."""


def start_client(scheduler: str | None = None, workers: int | None = None,
                 dashboard: str | None = LOCAL_DASHBOARD):
    """A Dask client: to ``scheduler`` if given, else to a new local cluster.

    A local cluster listens on 127.0.0.1 only: its scheduler, its workers and nannies, and
    the dashboard unless ``dashboard`` says otherwise.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running scheduler (``tcp://host:8786``). Its workers need this package
        installed (the same version, see :func:`~orchestrator.design.cluster.check_workers`);
        the FMUs are shipped to them.
    workers : int, optional
        Local workers (processes, one thread each); default one per core.
    dashboard : str or None
        ``HOST:PORT`` of the local cluster's dashboard (port 0: a free one); None: none.

    Returns
    -------
    distributed.Client
        ``client.cluster`` is the local cluster when one was started (close both).

    Raises
    ------
    ValueError
        ``scheduler`` is not an address (``notaurl``, a port out of range).
    OSError
        No scheduler answers at ``scheduler`` (within 20 s).
    """
    import logging
    import os

    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout=20)
        except (ValueError, TypeError, OverflowError) as exc:  # not an address at all
            raise ValueError(f"expected a scheduler address such as tcp://host:8786 but found "
                             f"{scheduler!r} ({exc})") from None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address=dashboard,
                           worker_dashboard_address=None, silence_logs=logging.ERROR)
    return Client(cluster)


def close_client(client) -> None:
    """Close a client of :func:`start_client`, and the local cluster it started (if any).

    ``None`` (no cluster: evaluations in this process) is accepted and does nothing.
    """
    if client is not None:
        local = client.cluster
        client.close()
        if local is not None:
            local.close()


def fmu_hashes(scenario) -> dict[str, str]:
    """sha256 of every instance's FMU file.

    Raises
    ------
    EvaluationError
        If an FMU file cannot be read (deleted, unreadable): an environment fault.
    """
    out = {}
    for n, i in scenario.instances.items():
        try:
            out[n] = sha256_file(i.fmu)
        except OSError as exc:
            raise EvaluationError(f"instance {n!r}: cannot read {i.fmu} "
                                  f"({exc.strerror or exc}); rebuild it with 'orchestrate "
                                  f"build' and run again with --resume") from None
    return out


def _fault(key: str, exc: BaseException) -> str:
    """The one line of an evaluation that did not come back as a record."""
    detail = " ".join(f"{type(exc).__name__}: {exc}".split())
    return (f"the evaluation {key[:12]}... did not complete ({detail}): an environment fault "
            f"(a lost worker, a closed connection, a full disk), not a result of the design; "
            f"nothing was logged for it: fix the cause and run again with --resume")


def _value(rec) -> float:
    f = rec.get("objective")
    return math.nan if f is None else float(f)


@dataclass
class Evaluator:
    """Cached, logged, parallel evaluation of design points.

    Parameters
    ----------
    problem : DesignProblem
        The problem.
    client : distributed.Client or None
        Where to run; None evaluates in this process (tests, debugging).
    log : EvaluationLog
        Where completed evaluations go; its records pre-fill the cache.
    progress : tqdm or None
        Updated per requested evaluation, postfix the best feasible objective.
    budget : int or None
        Most distinct designs to request in this run (log replays included).
    should_stop : callable or None
        Checked before each batch and after each completed evaluation (once it is logged);
        when it returns True the evaluator raises KeyboardInterrupt.
    log_only : bool
        Simulate nothing: a batch with a design the log does not hold raises
        :class:`LogEnded` (a report of what a stopped search found, without searching on).
    """

    problem: object
    client: object
    log: object
    progress: object = None
    budget: int | None = None
    should_stop: object = None
    log_only: bool = False
    cache: dict = field(default_factory=dict)
    requested: dict = field(default_factory=dict)  # key -> record, in request order
    new: int = 0
    hits: int = 0
    best: dict | None = None

    def __post_init__(self):
        self.hashes = fmu_hashes(self.problem.evaluation)
        self.shipment = (None if self.client is None else
                         cluster.ship(self.client, cluster.fmu_paths(self.problem.evaluation)))
        for rec in self.log.records:
            self.cache[rec["key"]] = rec

    def task(self, x) -> dict:
        """The task of search point ``x``."""
        design = self.problem.design(x)
        try:
            parameters = self.problem.parameters(design)
        except RegulatorDesignError as exc:  # a failed design, keyed on its variables
            return self.keyed(make_task(self.problem, design, self.hashes, refused=str(exc)))
        return self.keyed(make_task(self.problem, parameters, self.hashes))

    def keyed(self, task: dict) -> dict:
        """``task`` under the key its evaluation has in the log.

        That is its ``legacy_key`` when only that is logged (a log written before the key
        left out the scenario's name, description and output directory:
        :func:`~orchestrator.design.evaluation.make_task`), else its key; a new evaluation is
        logged under the key.
        """
        legacy = task.pop("legacy_key", None)
        if legacy is not None and task["key"] not in self.cache and legacy in self.cache:
            task["key"] = legacy
        return task

    def records(self, points) -> list[dict]:
        """Records of ``points`` (search coordinates), evaluating the uncached in parallel."""
        self._check_stop()
        tasks = [self.task(np.asarray(x, dtype=float)) for x in points]
        if self.log_only:
            missing = sum(t["key"] not in self.cache for t in tasks)
            if missing:
                raise LogEnded(f"{missing} of the {len(tasks)} designs asked for are not in "
                               f"the log")
        fresh = [t["key"] for t in tasks if t["key"] not in self.requested]
        fresh = list(dict.fromkeys(fresh))
        short = None
        if self.budget is not None and len(self.requested) + len(fresh) > self.budget:
            room = max(0, self.budget - len(self.requested))
            short = self._exhausted(len(fresh), room)
            fresh = fresh[:room]  # the budget is spent: as many new designs as it has room for
        allowed = set(fresh) | set(self.requested)
        todo = {}
        for x, t in zip(points, tasks, strict=True):
            key = t["key"]
            if key in self.cache or key in todo or key not in allowed:
                continue
            todo[key] = (x, t)
        for key in fresh:
            if key in self.cache:
                self.hits += 1
                self._requested(self.cache[key])
        if todo:
            self._run(todo)
        if short is not None:
            raise BudgetExhausted(short)
        return [self._at(self.cache[t["key"]], x) for x, t in zip(points, tasks, strict=True)]

    @staticmethod
    def _at(rec: dict, x) -> dict:
        """``rec`` with the search coordinates ``x`` it was asked for at.

        A design logged by a run whose box was narrower (or whose problem mapped it
        otherwise) has the same key at other search coordinates, and a caller that simulates
        it again from ``x`` (the study's accurate re-simulation) must get this design, not
        the one the logged coordinates now map to.
        """
        x = [float(v) for v in x]
        return rec if rec.get("x") == x else {**rec, "x": x}

    def _exhausted(self, asked: int, room: int) -> str:
        """Why the budget stops the run: exactly what was asked for and what fitted."""
        text = (f"evaluation budget of {self.budget} distinct designs used up: the next batch "
                f"asked for {asked} new design{'s' if asked != 1 else ''}")
        if room:
            return text + (f" with room for {room} in the budget; the {room} that fitted "
                           f"{'was' if room == 1 else 'were'} requested (evaluated or taken "
                           f"from the log), the rest of the batch was not, so the method "
                           f"stopped there")
        return text + f" with all {self.budget} designs of the budget already requested"

    def _requested(self, rec) -> None:
        self.requested[rec["key"]] = rec
        if rec.get("feasible") and (self.best is None or _value(rec) < _value(self.best)):
            self.best = rec
        if self.progress is not None:
            self.progress.update(1)
            best = "-" if self.best is None else f"{_value(self.best):.6g}"
            self.progress.set_postfix(best=best, cached=self.hits, refresh=False)

    def _complete(self, x, task, rec) -> None:
        design = self.problem.design(x)
        rec = dict(rec)
        rec["id"] = len(self.log.records)
        rec["design"] = design
        rec["x"] = [float(v) for v in x]
        rec["parameters"] = task["parameters"]
        rec["time"] = _time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self.log.append(rec)
        self.cache[rec["key"]] = rec
        self.new += 1
        self._requested(rec)
        self._check_stop()

    def _check_stop(self) -> None:
        if self.should_stop is not None and self.should_stop():
            raise KeyboardInterrupt

    def _run(self, todo) -> None:
        if self.client is None:
            for x, t in todo.values():
                try:
                    rec = evaluate(t)
                except OSError as exc:  # a full disk, a vanished temporary directory
                    raise EvaluationError(_fault(t["key"], exc)) from None
                self._complete(x, t, rec)
            return

        futures = {}
        for key, (x, t) in todo.items():
            fut = self.client.submit(cluster.evaluate_shipped,
                                     cluster.portable_task(t, self.shipment),
                                     key=f"slewgear-eval-{key[:24]}-{_time.time_ns()}",
                                     pure=False, retries=0)
            futures[fut] = (x, t)
        try:
            self._gather(futures)
        except BaseException:
            for f in futures:
                f.cancel()
            raise

    def _gather(self, futures) -> None:
        from asyncio import CancelledError

        from distributed import as_completed

        for fut in as_completed(list(futures)):
            x, t = futures[fut]
            try:
                rec = fut.result()
            except EvaluationError:
                raise
            except (Exception, CancelledError) as exc:  # a bad design is a record, never this
                raise EvaluationError(_fault(t["key"], exc)) from None
            self._complete(x, t, rec)

    # -- what the optimisers see ---------------------------------------------------------------
    def objective(self, rec) -> float:
        """Objective for the gradient methods (:data:`FAILED_VALUE` if not simulated)."""
        v = _value(rec)
        return FAILED_VALUE if not math.isfinite(v) else v

    def constraints(self, rec) -> np.ndarray:
        """Constraint values (>= 0 feasible); -1 where unknown."""
        names = self.problem.constraint_names()
        vals = [rec.get("constraints", {}).get(n, math.nan) for n in names]
        return np.array([-1.0 if v is None or not math.isfinite(v) else v for v in vals])


@dataclass
class OptimizeResult:
    """Outcome of :func:`optimize`, in the manner of scipy's OptimizeResult.

    Attributes
    ----------
    success : bool
        The method reported success and a feasible design was found.
    status : str
        ``"converged"``, ``"not converged"``, ``"budget"`` (budget used up) or ``"no feasible
        design"``.
    message : str
        The method's message, or why it stopped.
    best : dict or None
        Record of the best feasible evaluation.
    start : dict
        Record of the start point.
    nit : int or None
        Iterations (generations) of the method; when the budget stopped it, those it
        completed. None only for a method that reports none.
    evaluations : int
        Distinct designs requested in this run.
    new, cached : int
        Of which simulated in this run / taken from the cache.
    wall_time : float
        [s].
    method : str
        The method.
    """

    success: bool
    status: str
    message: str
    best: dict | None
    start: dict
    nit: int | None
    evaluations: int
    new: int
    cached: int
    wall_time: float
    method: str
    history: list = field(default_factory=list)


def fd_points(problem, x):
    """The points of the forward-difference gradient at ``x`` and the signed steps.

    Each variable moves by ``fd_step`` times its box width, backwards where forwards would
    leave the box; the first point is ``x`` itself.
    """
    lb, ub = np.array(problem.bounds()).T
    h = problem.fd_step * (ub - lb)
    steps = np.where(x + h <= ub, h, -h)
    pts = [x]
    for i in range(x.size):
        xp = x.copy()
        xp[i] += steps[i]
        pts.append(xp)
    return pts, steps


def _gradient_fns(ev, problem, scale: float):
    """f, grad f, c, grad c for scipy; f divided by ``scale`` (its magnitude at the start).

    SLSQP starts from an identity Hessian: with the seed's Omega = 1e4 an unscaled objective
    makes the first step jump to a corner of the box.
    """
    def fun(x):
        return ev.objective(ev.records([x])[0]) / scale

    def batch(x):
        pts, steps = fd_points(problem, np.asarray(x, dtype=float))
        recs = ev.records(pts)
        f0, c0 = ev.objective(recs[0]), ev.constraints(recs[0])
        pairs = list(zip(recs[1:], steps, strict=True))
        g = np.array([(ev.objective(r) - f0) / s for r, s in pairs]) / scale
        J = np.array([(ev.constraints(r) - c0) / s for r, s in pairs]).T
        return g, J

    def jac(x):
        return batch(x)[0]

    def cons(x):
        return ev.constraints(ev.records([x])[0])

    def cons_jac(x):
        return batch(x)[1]

    return fun, jac, cons, cons_jac


def optimize(problem, evaluator: Evaluator) -> OptimizeResult:
    """Run the problem's method with ``evaluator``.

    Returns
    -------
    OptimizeResult
        Also when the budget runs out. Exceptions other than the budget (an environment
        fault, Ctrl-C) propagate; the log keeps every completed evaluation.
    """
    from scipy import optimize as so

    start = _time.perf_counter()
    x0 = problem.x0()
    lb, ub = np.array(problem.bounds()).T
    start_rec = evaluator.records([x0])[0]
    method = problem.method
    opts = dict(problem.options)
    nit, message, converged = None, "", False
    done = [0]  # iterations (generations) the method completed, counted by its callback

    def completed(*_args, **_kwargs):
        done[0] += 1
    n_con = len(problem.constraint_names())
    try:
        if method in ("SLSQP", "trust-constr"):
            f0 = _value(start_rec)
            scale = abs(f0) if math.isfinite(f0) and f0 != 0 else 1.0
            fun, jac, cons, cons_jac = _gradient_fns(evaluator, problem, scale)
            if method == "SLSQP":
                constraints = ([{"type": "ineq", "fun": cons, "jac": cons_jac}]
                               if n_con else [])
                res = so.minimize(fun, x0, jac=jac, method="SLSQP", bounds=so.Bounds(lb, ub),
                                  constraints=constraints, options=opts, callback=completed)
            else:
                constraints = ([so.NonlinearConstraint(cons, 0.0, np.inf, jac=cons_jac,
                                                       hess=so.BFGS())] if n_con else [])
                res = so.minimize(fun, x0, jac=jac, hess=so.BFGS(), method="trust-constr",
                                  bounds=so.Bounds(lb, ub), constraints=constraints,
                                  options=opts, callback=completed)
            nit, message, converged = int(getattr(res, "nit", 0)), str(res.message), res.success
        elif method == "differential_evolution":
            def fvec(X):
                recs = evaluator.records(list(np.atleast_2d(X.T)))
                return np.array([_value(r) if math.isfinite(_value(r)) else np.inf
                                 for r in recs])

            def cvec(X):
                recs = evaluator.records(list(np.atleast_2d(X.T)))
                return np.array([evaluator.constraints(r) for r in recs]).T

            kw = {"maxiter": 20, "popsize": 5, "tol": 1e-3}
            kw.update(opts)
            constraints = (so.NonlinearConstraint(cvec, 0.0, np.inf),) if n_con else ()
            res = so.differential_evolution(
                fvec, list(zip(lb, ub, strict=True)), constraints=constraints, x0=x0,
                vectorized=True, updating="deferred", polish=False, rng=problem.seed,
                callback=completed, **kw)
            nit, message, converged = int(res.nit), str(res.message), bool(res.success)
        else:  # the schema admits no other
            raise ValueError(f"algorithm.method: unknown method {method!r}")
        status = "converged" if converged else "not converged"
    except BudgetExhausted as exc:
        status, message, nit = "budget", str(exc), done[0]
    best = evaluator.best
    if best is None:
        status = "no feasible design"
    history = [{"id": r.get("id"), "objective": _value(r), "feasible": bool(r.get("feasible")),
                "status": r.get("status")} for r in evaluator.requested.values()]
    return OptimizeResult(
        success=bool(converged and best is not None), status=status, message=message,
        best=best, start=start_rec, nit=nit, evaluations=len(evaluator.requested),
        new=evaluator.new, cached=evaluator.hits, wall_time=_time.perf_counter() - start,
        method=method, history=history)
