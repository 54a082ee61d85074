"""NSGA-II (pymoo) over one design family, each generation one batch of the evaluation path.

The search runs pymoo's ask-and-tell loop: every generation's designs go to
:meth:`orchestrator.design.optimizer.Evaluator.records` as one batch (the uncached ones in
parallel on Dask, every completed one appended to ``evaluations.jsonl`` before the search sees
it). NSGA-II is deterministic given its seed and the values it is told, so a resumed run asks
for the same designs, finds the completed ones in the log and simulates only the rest.

Search space: the unit cube, one coordinate per design variable, mapped to the family
problem's search coordinates; variables named in ``monotone`` are searched as fractions, each
of the previous one's value (non-increasing knots of a free-form gear law by construction), each
sequence of ``monotone`` on its own.

What NSGA-II is told of a record: the objectives peak tip deflection and tip settling time,
and the constraints (feasible when >= 0 in the log, ``-value`` for pymoo); a design not
simulated (refused, failed, diverged) gets :data:`PENALTY` objectives and a violation of 1 on
every unknown constraint.

Convergence: after every generation the hypervolume (pymoo's indicator) of the family's front
so far -- the non-dominated feasible designs of every generation -- is recorded, with both
objectives divided by the study's reference point (so it is the fraction of the box from 0 to
the reference that the front dominates), and so are the front's smallest peaks among the
designs settled by each compared settling time (what the report's answer compares). A family
stops when the hypervolume changed by less than ``convergence.tolerance`` (relative) over the
last ``convergence.window`` generations -- and, with ``convergence.compared``, every compared
peak by less than that (relative) too -- or at ``generations``. The hypervolume alone can
settle while the peaks the answer reads still move: it is an area over the whole box, to which
a better design at one settling time adds little. The rule reads only the values of the
designs, so a resumed run stops where the first would have; a resumed run with a larger
``generations`` replays the designs of the first from the log and goes on.

Warm start: the first generation may instead hold the designs of earlier fronts
(:mod:`orchestrator.study.warm`, ``--warm-start``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .section import TIP_PEAK, TIP_SETTLING

__all__ = ["PENALTY", "FamilyRun", "to_problem_coordinates", "to_unit_cube", "objectives_of",
           "run_family", "hypervolume", "feasible_front", "compared_peaks", "compared_change",
           "converged_at", "search_label", "searches"]

PENALTY = 1e6
"""Objective values NSGA-II sees for a design that has none (not simulated)."""


@dataclass
class FamilyRun:
    """The evaluations of one family's search.

    Attributes
    ----------
    family : Family
        The family.
    records : list of dict
        Every record the search requested, in request order (cached ones included).
    generations : int
        Generations run.
    history : list of dict
        Per generation: ``generation``, ``evaluations`` (distinct designs so far),
        ``front`` (its size), ``hypervolume`` and ``compared`` (:func:`compared_peaks` at the
        compared settling times).
    converged : int or None
        The generation at which the convergence rule stopped the family (None: the cap, or
        the end of the log).
    log_ended : bool
        A log-only search (``--replay-only``) stopped where the log ends.
    warm_start : dict or None
        Where the first generation came from (:mod:`orchestrator.study.warm`): ``sources``,
        ``rows``, ``outside_box``, ``designs``; None for a random one.
    seed : int or None
        NSGA-II's seed.
    restarts : list of FamilyRun
        The family's further independent searches (``search.restarts``: the next seeds, each
        from a random first generation), whose designs the family's front pools.
    """

    family: object
    records: list = field(default_factory=list)
    generations: int = 0
    history: list = field(default_factory=list)
    converged: int | None = None
    log_ended: bool = False
    warm_start: dict | None = None
    seed: int | None = None
    restarts: list = field(default_factory=list)

    @property
    def pooled(self) -> list:
        """The records of this search and of every restart, in that order."""
        return self.records + [r for again in self.restarts for r in again.records]


def to_problem_coordinates(family, x) -> np.ndarray:
    """NSGA-II's point ``x`` (unit cube) -> the family problem's search coordinates."""
    u = np.array(x, dtype=float)
    variables = family.problem.variables
    for sequence in family.monotone:
        previous = None
        for i in sequence:
            if previous is not None:
                cap = min(max(variables[i].to_search(previous), 0.0), 1.0)
                u[i] = u[i] * cap
            previous = variables[i].from_search(u[i])
    return u


def to_unit_cube(family, design: dict) -> np.ndarray:
    """A design of ``family`` -> NSGA-II's point in the unit cube.

    The inverse of :func:`to_problem_coordinates` (a warm start's designs).
    """
    variables = family.problem.variables
    u = np.array([v.to_search(design[v.name]) for v in variables], dtype=float)
    x = u.copy()
    for sequence in family.monotone:
        previous = None
        for i in sequence:
            if previous is not None:
                cap = min(max(variables[i].to_search(previous), 0.0), 1.0)
                x[i] = u[i] / cap if cap > 0.0 else 0.0
            previous = design[variables[i].name]
    return np.clip(x, 0.0, 1.0)


def objectives_of(rec) -> tuple[float, float]:
    """(peak tip deflection, tip settling time) of a record, or :data:`PENALTY` if none.

    A design not simulated (refused, failed, diverged) has none.
    """
    terms = rec.get("terms") or {}
    peak, settle = terms.get(TIP_PEAK), terms.get(TIP_SETTLING)
    if peak is None or settle is None or not (math.isfinite(peak) and math.isfinite(settle)):
        return PENALTY, PENALTY
    return float(peak), float(settle)


def _told(rec, names) -> tuple[list, list]:
    f = list(objectives_of(rec))
    cons = rec.get("constraints") or {}
    g = []
    for n in names:
        v = cons.get(n)
        g.append(1.0 if v is None or not math.isfinite(v) else -float(v))
    return f, g


def feasible_front(records) -> np.ndarray:
    """The objectives of the non-dominated feasible records, shape (n, 2) (each design once).

    As the search judges them: a robust search's records by their told values
    (:func:`orchestrator.study.robust_search.told_view`).
    """
    from pymoo.util.nds.non_dominated_sorting import find_non_dominated

    from .robust_search import told_view

    records = [told_view(r) for r in records]
    F = np.array(sorted({objectives_of(r) for r in records if r.get("feasible")}),
                 dtype=float).reshape(-1, 2)
    return F[find_non_dominated(F)] if len(F) else F


def hypervolume(F, reference) -> float:
    """Hypervolume of the points ``F`` (minimised) with both objectives divided by ``reference``.

    The fraction of the box ``[0, reference]`` that the points dominate (pymoo's indicator
    with the reference point (1, 1)); points outside the box do not count.

    Examples
    --------
    >>> hypervolume([[0.5, 0.5]], (1.0, 1.0))
    0.25
    >>> hypervolume([[0.05, 2.0], [0.02, 4.0]], (0.1, 8.0))  # 0.5*0.75 + 0.3*0.5
    0.525
    """
    from pymoo.indicators.hv import HV

    G = np.asarray(F, dtype=float).reshape(-1, 2) / np.asarray(reference, dtype=float)
    G = G[np.all(G < 1.0, axis=1)]
    return float(HV(ref_point=np.ones(2))(G)) if len(G) else 0.0


def compared_peaks(F, times) -> list:
    """The smallest peak among the points ``F`` settled by each of ``times`` (None: none is).

    Parameters
    ----------
    F : array_like, shape (n, 2)
        (peak tip deflection [m], tip settling time [s]) of a front.
    times : sequence of float
        Settling times [s], e.g. the study's ``comparison.settling_times``.

    Examples
    --------
    >>> compared_peaks([[0.05, 3.0], [0.03, 4.5]], (2.0, 3.0, 4.0, 5.0))
    [None, 0.05, 0.05, 0.03]
    """
    F = np.asarray(F, dtype=float).reshape(-1, 2)
    out = []
    for t in times:
        settled = F[F[:, 1] <= t, 0]
        out.append(float(settled.min()) if settled.size else None)
    return out


def compared_change(history, window: int) -> tuple[float, int | None]:
    """The largest relative change of the compared peaks over the last ``window`` generations.

    Returns
    -------
    change : float
        ``|now - then| / now`` at its largest over the compared times; ``inf`` when a time that
        no design had settled by ``window`` generations ago now has one; 0 when no time has
        a design at either end; NaN when ``history`` is not longer than ``window`` or holds no
        compared peaks (a record written before they were kept).
    time : int or None
        The index of the compared time where it is largest (None when the change is 0 or
        NaN).

    Examples
    --------
    >>> h = [{"compared": c} for c in ([None, 0.08], [None, 0.05], [0.08, 0.05])]
    >>> compared_change(h, 1), compared_change(h[:2], 1)
    ((inf, 0), (0.6, 1))
    """
    if len(history) <= window or any("compared" not in h for h in (history[-1],
                                                                    history[-1 - window])):
        return math.nan, None
    now, then = history[-1]["compared"], history[-1 - window]["compared"]
    worst, where = 0.0, None
    for j, (a, b) in enumerate(zip(now, then, strict=True)):
        change = (0.0 if a is None and b is None else math.inf if b is None or a is None
                  else abs(a - b) / a)
        if change > worst:
            worst, where = change, j
    return worst, where


def converged_at(history, tolerance: float, window: int, compared: float | None = None) -> bool:
    """Whether the last generation of ``history`` meets the convergence rule.

    True when there are more than ``window`` generations and the hypervolume changed by less
    than ``tolerance`` relative to its value over the last ``window`` of them (a front that
    is still empty never converges); with ``compared``, the compared peaks
    (:func:`compared_change`) must also have changed by less than ``compared`` (relative).

    Examples
    --------
    >>> h = [{"hypervolume": v} for v in (0.2, 0.5, 0.6, 0.601, 0.602, 0.602)]
    >>> converged_at(h[:5], 0.005, 3), converged_at(h, 0.005, 3)
    (False, True)
    """
    if len(history) <= window:
        return False
    now, then = history[-1]["hypervolume"], history[-1 - window]["hypervolume"]
    if not (now > 0 and abs(now - then) < tolerance * now):
        return False
    return compared is None or compared_change(history, window)[0] < compared


def run_family(family, evaluator, search: dict, reference, progress: bool = True,
               on_generation=None, warm_start=None, draws=None, comparison=()) -> FamilyRun:
    """Run NSGA-II on ``family`` with ``evaluator`` (one batch per generation).

    Parameters
    ----------
    family : Family
        From :func:`orchestrator.study.section.study_spec`.
    evaluator : Evaluator
        The family problem's evaluator (cache, log, Dask client).
    search : dict
        ``population``, ``generations`` (the cap), ``seed``, ``convergence``.
    reference : tuple of float
        The hypervolume's reference point (peak [m], settling time [s]).
    progress : bool
        A tqdm bar per generation.
    on_generation : callable, optional
        Called with the :class:`FamilyRun` after every generation.
    warm_start : dict, optional
        The first generation (``X``: at least a population of points in the unit cube, one
        column per variable; NSGA-II's survival keeps a population of a larger one) and where
        it came from (:func:`orchestrator.study.warm.load_or_make`); random without it.
    draws : callable, optional
        A robust search's draws (:class:`orchestrator.study.robust_search.SearchDraws`):
        ``draws(records, bar)`` returns each record with what its draws told, and NSGA-II
        is told those values (:func:`~orchestrator.study.robust_search.told_view`) with one
        more constraint.
    comparison : sequence of float
        The compared settling times [s] (the study's ``comparison.settling_times``): every
        generation records the front's :func:`compared_peaks` at them, which the rule's
        ``convergence.compared`` reads.

    Returns
    -------
    FamilyRun
    """
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.evaluator import Evaluator as PymooEvaluator
    from pymoo.core.problem import Problem
    from pymoo.problems.static import StaticProblem
    from tqdm import tqdm

    from ..design.optimizer import LogEnded
    from .robust_search import ROBUST_CONSTRAINT, told_view

    problem = family.problem
    names = problem.constraint_names() + ([ROBUST_CONSTRAINT] if draws is not None else [])
    n = len(problem.variables)
    space = Problem(n_var=n, n_obj=2, n_ieq_constr=len(names), xl=np.zeros(n),
                    xu=np.ones(n))
    extra = {} if warm_start is None else {"sampling": np.asarray(warm_start["X"], dtype=float)}
    algorithm = NSGA2(pop_size=int(search["population"]), eliminate_duplicates=True, **extra)
    generations = int(search["generations"])
    rule = search["convergence"]
    algorithm.setup(space, termination=("n_gen", generations), seed=int(search["seed"]),
                    verbose=False)
    run = FamilyRun(family, seed=int(search["seed"]))
    if warm_start is not None:
        run.warm_start = {k: warm_start[k] for k in ("sources", "rows", "outside_box",
                                                      "designs")}
    while algorithm.has_next() and run.converged is None:
        pop = algorithm.ask()
        X = pop.get("X")
        bar = (tqdm(total=len(X), desc=f"{family.name} (seed {run.seed}) generation "
                    f"{run.generations + 1}/{generations}", unit="eval", leave=True,
                    dynamic_ncols=True)
               if progress else None)
        evaluator.progress = bar
        try:
            recs = evaluator.records([to_problem_coordinates(family, x) for x in X])
            if draws is not None:
                recs = draws(recs, bar)
        except LogEnded:
            run.log_ended = True
            break
        finally:
            if bar is not None:
                bar.close()
            evaluator.progress = None
        told = [_told(told_view(r), names) for r in recs]
        F = np.array([t[0] for t in told], dtype=float)
        G = np.array([t[1] for t in told], dtype=float).reshape(len(recs), len(names))
        static = StaticProblem(space, F=F, G=G) if names else StaticProblem(space, F=F)
        PymooEvaluator().eval(static, pop)
        algorithm.tell(infills=pop)
        run.records.extend(recs)
        run.generations += 1
        front = feasible_front(run.records)
        run.history.append({"generation": run.generations,
                            "evaluations": len({r["key"] for r in run.records}),
                            "front": len(front), "hypervolume": hypervolume(front, reference),
                            "compared": compared_peaks(front, comparison)})
        if converged_at(run.history, float(rule["tolerance"]), int(rule["window"]),
                        None if rule.get("compared") is None else float(rule["compared"])):
            run.converged = run.generations
        if on_generation is not None:
            on_generation(run)
    return run


def search_label(name: str, seed, several: bool) -> str:
    """A search's label in the report and plots.

    ``name``, or ``"name (seed s)"`` when the family was searched more than once
    (``search.restarts``).
    """
    return f"{name} (seed {seed})" if several else name


def searches(name: str, run: FamilyRun) -> list:
    """``(label, FamilyRun)`` of each search of family ``name`` (:func:`search_label`)."""
    return [(search_label(name, r.seed, bool(run.restarts)), r)
            for r in [run] + run.restarts]
