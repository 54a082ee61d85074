"""The answer again, between designs that settle by the compared time in every draw.

The equal-settling comparison (:func:`orchestrator.study.answer.answer`) picks at each time t
the front design of smallest peak among those that settle by t on the nominal plant. Under
the robustness draws a design picked there may settle well after t (a gear design's tip
settling spreads by 1.5 to 2.6 s over draws of +/- 10 %, a shaped command's by a few tens of
milliseconds), so a nominal win at t can be a design that an engineer could not promise for
t. Here each kind's pick at t is instead the front design of smallest nominal peak whose every
draw is feasible and settled by t.

Finding it: each family's front designs settled by t (nominally) are tried in order of rising
peak, and the first whose draws all settle by t is the family's pick; a design's draws stop at
the first that settles late (:class:`orchestrator.study.robustness.DesignDraws`), so a design
that fails costs a batch of draws, not all of them. Families are tried in order of their
nominal best, and a family tries only designs below the pick found so far for its kind. This
is exact on the front. (It replaces a bisection along the front, which assumed that the
draws' latest settling rises with the nominal settling; the 2 % settling time jumps between
neighbouring front designs, and the bisection missed picks: docs/study.md.)
The draws are the robustness draws (the same seeded plants for every design, the accurate
master), kept per design, so a design tried for one time serves the others.
"""

from __future__ import annotations

import math

from .answer import CIRCULAR, CONVEX, best_at
from .search import objectives_of

__all__ = ["robust_answer", "worst_settling"]


def worst_settling(summary: dict) -> float:
    """The latest tip settling time over a design's draws [s]; inf if a draw is infeasible."""
    times = summary.get("settling_times") or []
    if not times or any(t is None for t in times):
        return math.inf
    return max(times)


def _pick(fronts, families, limit, draws, checked):
    """The design of ``families`` with the smallest nominal peak settled by ``limit`` in every draw.

    Returns ``(family, record, summary)`` or None; ``checked`` collects the tried keys.
    """
    def nominal_best(fam):
        rec = best_at(fronts[fam], limit)
        return math.inf if rec is None else objectives_of(rec)[0]

    best = None
    for fam in sorted(families, key=nominal_best):
        cands = sorted((r for r in fronts[fam] if objectives_of(r)[1] <= limit),
                       key=lambda r: objectives_of(r)[0])
        if best is not None:
            cands = [r for r in cands if objectives_of(r)[0] < objectives_of(best[1])[0]]
        for rec in cands:
            checked.add(rec["key"])
            if draws.settles(fam, rec, limit):
                best = (fam, rec, draws.summary(fam, rec))
                break
    return best


def robust_answer(fronts: dict, kinds: dict, limits, draws) -> list[dict]:
    """Per settling time: the best circular and convex designs settled by then in every draw.

    Parameters
    ----------
    fronts : dict
        Family -> the designs it may pick from (records): its re-simulated front, or, for a
        family searched for robust settling, every re-simulated design of the set its search
        judged non-dominated (:mod:`orchestrator.study.robust_search`).
    kinds : dict
        Family -> its kind (:data:`~orchestrator.study.answer.CIRCULAR`, ...).
    limits : sequence of float
        Settling times [s].
    draws : DesignDraws
        ``draws.settles(family, record, limit)``: whether the design is feasible and settled
        by ``limit`` in every draw; ``draws.summary(family, record)``: the design's
        robustness summary (:func:`orchestrator.study.robustness.summary`).

    Returns
    -------
    list of dict
        ``settling``; ``circular`` and ``convex``, each None or a dict with ``family``,
        ``key``, ``tip_peak`` (nominal) and ``draws`` (the summary); ``gain`` (the convex
        design's nominal peak relative to the circular one's, minus 1); ``drawn``: how many
        designs were tried for this time; ``draw_runs``: the draws this time asked for that no
        earlier one had (simulated, or read from the evaluation log); ``ceiling``: the
        smallest nominal peak of the convex designs settled by then nominally, relative to
        the circular pick's, minus 1 (None without either). A design settled by then in
        every draw has settled by then nominally, so no convex pick, whatever search found
        it (one for robust settling included), has a ``gain`` below the ``ceiling`` of the
        fronts it was searched against.
    """
    out = []
    for lim in limits:
        row, checked, runs = {"settling": float(lim)}, set(), draws.runs
        for kind, field in ((CIRCULAR, "circular"), (CONVEX, "convex")):
            fams = [f for f in fronts if kinds.get(f) == kind]
            got = _pick(fronts, fams, lim, draws, checked)
            row[field] = None if got is None else {
                "family": got[0], "key": got[1]["key"], "tip_peak": objectives_of(got[1])[0],
                "draws": got[2]}
        circ, conv = row["circular"], row["convex"]
        row["gain"] = (None if circ is None or conv is None
                       else conv["tip_peak"] / circ["tip_peak"] - 1.0)
        nominal = [best_at(fronts[f], lim) for f in fronts if kinds.get(f) == CONVEX]
        nominal = [objectives_of(r)[0] for r in nominal if r is not None]
        row["ceiling"] = (None if circ is None or not nominal
                          else min(nominal) / circ["tip_peak"] - 1.0)
        row["drawn"], row["draw_runs"] = len(checked), draws.runs - runs
        out.append(row)
    return out
