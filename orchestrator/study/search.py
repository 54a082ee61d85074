"""NSGA-II (pymoo) over one design family, each generation one batch of the evaluation path.

The search runs pymoo's ask-and-tell loop: every generation's designs go to
:meth:`orchestrator.design.optimizer.Evaluator.records` as one batch (the uncached ones in
parallel on Dask, every completed one appended to ``evaluations.jsonl`` before the search sees
it). NSGA-II is deterministic given its seed and the values it is told, so a resumed run asks
for the same designs, finds the completed ones in the log and simulates only the rest.

Search space: the unit cube, one coordinate per design variable, mapped to the family
problem's search coordinates; variables named in ``monotone`` are searched as fractions, each
of the previous one's value (non-increasing knots of a free-form gear law by construction).

What NSGA-II is told of a record: the objectives peak and settling time, and the constraints
(feasible when >= 0 in the log, ``-value`` for pymoo); a design not simulated (refused,
failed, diverged) gets :data:`PENALTY` objectives and a violation of 1 on every unknown
constraint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .section import PEAK, SETTLING

__all__ = ["PENALTY", "FamilyRun", "to_problem_coordinates", "objectives_of", "run_family"]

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
    """

    family: object
    records: list = field(default_factory=list)
    generations: int = 0


def to_problem_coordinates(family, x) -> np.ndarray:
    """NSGA-II's point ``x`` (unit cube) -> the family problem's search coordinates."""
    u = np.array(x, dtype=float)
    variables = family.problem.variables
    previous = None
    for i in family.monotone:
        if previous is not None:
            cap = min(max(variables[i].to_search(previous), 0.0), 1.0)
            u[i] = u[i] * cap
        previous = variables[i].from_search(u[i])
    return u


def objectives_of(rec) -> tuple[float, float]:
    """(peak, settling time) of a record, or :data:`PENALTY` for a design not simulated."""
    terms = rec.get("terms") or {}
    peak, settle = terms.get(PEAK), terms.get(SETTLING)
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


def run_family(family, evaluator, search: dict, progress: bool = True) -> FamilyRun:
    """Run NSGA-II on ``family`` with ``evaluator`` (one batch per generation).

    Parameters
    ----------
    family : Family
        From :func:`orchestrator.study.section.study_spec`.
    evaluator : Evaluator
        The family problem's evaluator (cache, log, Dask client).
    search : dict
        ``population``, ``generations``, ``seed``.
    progress : bool
        A tqdm bar per generation.

    Returns
    -------
    FamilyRun
    """
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.evaluator import Evaluator as PymooEvaluator
    from pymoo.core.problem import Problem
    from pymoo.problems.static import StaticProblem
    from tqdm import tqdm

    problem = family.problem
    names = problem.constraint_names()
    n = len(problem.variables)
    space = Problem(n_var=n, n_obj=2, n_ieq_constr=len(names), xl=np.zeros(n),
                    xu=np.ones(n))
    algorithm = NSGA2(pop_size=int(search["population"]), eliminate_duplicates=True)
    generations = int(search["generations"])
    algorithm.setup(space, termination=("n_gen", generations), seed=int(search["seed"]),
                    verbose=False)
    run = FamilyRun(family)
    while algorithm.has_next():
        pop = algorithm.ask()
        X = pop.get("X")
        bar = (tqdm(total=len(X), desc=f"{family.name} generation {run.generations + 1}/"
                    f"{generations}", unit="eval", leave=True, dynamic_ncols=True)
               if progress else None)
        evaluator.progress = bar
        try:
            recs = evaluator.records([to_problem_coordinates(family, x) for x in X])
        finally:
            if bar is not None:
                bar.close()
            evaluator.progress = None
        told = [_told(r, names) for r in recs]
        F = np.array([t[0] for t in told], dtype=float)
        G = np.array([t[1] for t in told], dtype=float).reshape(len(recs), len(names))
        static = StaticProblem(space, F=F, G=G) if names else StaticProblem(space, F=F)
        PymooEvaluator().eval(static, pop)
        algorithm.tell(infills=pop)
        run.records.extend(recs)
        run.generations += 1
    return run
