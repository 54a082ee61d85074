"""A family's designs that earlier runs logged: another seed, a narrower box.

The log is a cache keyed by everything an evaluation depends on, so a design of this family
that an earlier run of the study searched (with another ``--seed``, or before its box was
widened) is in the log with this family's key. Its front is drawn from those designs as well
as from this run's: a front is the best the study has found in the family's box, and a second
seed is how a user tests whether a converged front is the family's front or one search's.

A logged record counts for the family when its design has exactly the family's variables,
lies in the family's current box, and gives this family's key (the same evaluation master,
constraints and LQR design: ``hyperbolic`` and ``hyperbolic_convex`` share their variables but
not their constraints, ``regulator`` and ``regulator_drive`` not their gains).
"""

from __future__ import annotations

from ..design.evaluation import make_task
from ..errors import RegulatorDesignError
from .answer import best_at
from .fronts import dominates, front
from .search import objectives_of

__all__ = ["logged_designs", "logged_told_designs", "run_alone"]


def logged_designs(family, evaluator, records) -> list[dict]:
    """The feasible search records of ``family`` in the log that ``records`` do not hold.

    Parameters
    ----------
    family : Family
        The family (its search problem).
    evaluator : Evaluator
        Its search evaluator (the log and the FMUs' sha256 the keys are made of).
    records : list of dict
        This run's records of the family.

    Returns
    -------
    list of dict
        Copies of the logged records, each with ``x`` in the family's current search
        coordinates (the box may have changed since it was logged).
    """
    problem = family.problem
    names = set(problem.names)
    have = {r["key"] for r in records}
    out = []
    for rec in evaluator.log.records:
        design = rec.get("design")
        if not rec.get("feasible") or rec["key"] in have or not design or set(design) != names:
            continue
        if not all(v.holds(design[v.name]) for v in problem.variables):
            continue
        try:
            key = evaluator.keyed(make_task(problem, problem.parameters(design),
                                            evaluator.hashes))["key"]
        except RegulatorDesignError:
            continue
        if key != rec["key"]:
            continue  # another family's design with the same variables
        have.add(rec["key"])
        out.append({**rec, "x": [float(v.to_search(design[v.name])) for v in problem.variables]})
    return out


def logged_told_designs(family, evaluator, records, draws) -> list[dict]:
    """The designs of a robust family that earlier runs logged with every one of their draws.

    A robust search (another seed, another warm start) logged each design it drew and each of
    its draws under its own key, so the log tells them again: ``draws`` is the family's
    :class:`~orchestrator.study.robust_search.SearchDraws` in log-only mode, and a design whose
    draws are not all in the log (a nominal family's design with the same variables and key)
    is left out, since the family's front is judged by the draws.

    Only the designs whose nominal point is not dominated by a told point found so far are
    looked up: a design's told peak is its nominal peak and its told settling is at least its
    nominal one, so from a dominated nominal point no told point can reach the front.

    Parameters
    ----------
    family, evaluator, records
        As for :func:`logged_designs`; ``records`` are this run's, with their told values.
    draws : SearchDraws
        With ``log_only=True``.

    Returns
    -------
    list of dict
        Copies of the logged records with ``x`` and their told values
        (:data:`~orchestrator.study.robust_search.ROBUST`).
    """
    from ..design.optimizer import LogEnded
    from .robust_search import told_view

    told = [objectives_of(r) for r in front([told_view(r) for r in records])]
    out = []
    for rec in sorted(logged_designs(family, evaluator, records),
                      key=lambda r: objectives_of(r)):
        if any(dominates(point, objectives_of(rec)) for point in told):
            continue
        try:
            (drawn,) = draws([rec])
        except LogEnded:
            continue  # not drawn by an earlier run: not a design of this family's front
        view = told_view(drawn)
        if view.get("feasible"):
            told.append(objectives_of(view))
        out.append(drawn)
    return out


def run_alone(records, earlier, limits) -> list[dict]:
    """At each settling time, the smallest peak of this run alone and with the earlier designs.

    Search values (not re-simulated: the accurate master moves them by about 0.1 %).

    Returns
    -------
    list of dict
        ``settling``, ``alone`` and ``with_earlier`` [m] (None where nothing settles by then).
    """
    mine, both = front(records), front(list(records) + list(earlier))
    out = []
    for lim in limits:
        a, b = best_at(mine, lim), best_at(both, lim)
        out.append({"settling": float(lim),
                    "alone": None if a is None else objectives_of(a)[0],
                    "with_earlier": None if b is None else objectives_of(b)[0]})
    return out
