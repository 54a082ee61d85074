"""The answer again, between designs that settle by the compared time in every draw.

The equal-settling comparison (:func:`orchestrator.study.answer.answer`) picks at each time t
the front design of smallest peak among those that settle by t on the nominal plant. Under
the robustness draws a design picked there may settle well after t (a gear design's tip
settling spreads by 1.5 to 2.6 s over draws of +/- 10 %, a shaped command's by a few tens of
milliseconds), so a nominal win at t can be a design that an engineer could not promise for
t. Here each kind's pick at t is instead the front design of smallest nominal peak whose every
draw is feasible and settled by t.

Finding it: along one family's front the designs settled by t, in order of falling peak, settle
later and later, and so (it is assumed) do their draws; so the last design whose draws all
settle by t is found by bisection, with the draws of about log2(n) + 1 designs. The draws are
the robustness draws (the same seeded plants for every design, the accurate master), cached
by design, so a design drawn for one time serves the others. A family whose nominal best at t
is no better than the pick found so far for its kind is not drawn at all.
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


def _pick(fronts, families, limit, draw, checked):
    """The design of ``families`` with the smallest nominal peak settled by ``limit`` in every draw.

    Returns ``(family, record, summary)`` or None; ``checked`` collects the drawn keys.
    """
    def nominal_best(fam):
        rec = best_at(fronts[fam], limit)
        return math.inf if rec is None else objectives_of(rec)[0]

    order = sorted(families, key=nominal_best)
    best = None
    for fam in order:
        cands = sorted((r for r in fronts[fam] if objectives_of(r)[1] <= limit),
                       key=lambda r: objectives_of(r)[0])
        if best is not None:
            cands = [r for r in cands if objectives_of(r)[0] < objectives_of(best[1])[0]]
        if not cands:
            continue

        def settles(rec, fam=fam):
            checked.add(rec["key"])
            return worst_settling(draw(fam, rec)) <= limit

        # cands[0] has the smallest peak (and settles latest): the pick when it settles
        lo, hi = 0, len(cands)  # cands[lo] fails; cands[hi] passes (hi == len: none does)
        if settles(cands[0]):
            hi = 0
        else:
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if settles(cands[mid]):
                    hi = mid
                else:
                    lo = mid
        if hi < len(cands):
            best = (fam, cands[hi], draw(fam, cands[hi]))
    return best


def robust_answer(fronts: dict, kinds: dict, limits, draw) -> list[dict]:
    """Per settling time: the best circular and convex designs settled by then in every draw.

    Parameters
    ----------
    fronts : dict
        Family -> re-simulated front (records).
    kinds : dict
        Family -> its kind (:data:`~orchestrator.study.answer.CIRCULAR`, ...).
    limits : sequence of float
        Settling times [s].
    draw : callable
        ``draw(family, record)`` -> the design's robustness summary
        (:func:`orchestrator.study.robustness.summary`); called once per design (it should
        cache: the bisection asks again for the design it picks).

    Returns
    -------
    list of dict
        ``settling``; ``circular`` and ``convex``, each None or a dict with ``family``,
        ``key``, ``tip_peak`` (nominal) and ``draws`` (the summary); ``gain`` (the convex
        design's nominal peak relative to the circular one's, minus 1); ``drawn``: how many
        designs the bisection drew for this time.
    """
    out = []
    for lim in limits:
        row, checked = {"settling": float(lim)}, set()
        for kind, field in ((CIRCULAR, "circular"), (CONVEX, "convex")):
            fams = [f for f in fronts if kinds.get(f) == kind]
            got = _pick(fronts, fams, lim, draw, checked)
            row[field] = None if got is None else {
                "family": got[0], "key": got[1]["key"], "tip_peak": objectives_of(got[1])[0],
                "draws": got[2]}
        circ, conv = row["circular"], row["convex"]
        row["gain"] = (None if circ is None or conv is None
                       else conv["tip_peak"] / circ["tip_peak"] - 1.0)
        row["drawn"] = len(checked)
        out.append(row)
    return out
