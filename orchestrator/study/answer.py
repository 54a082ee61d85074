"""What the fronts answer: families compared at equal settling times, and under the draws.

"Is a noncircular gear worth it, and when": at each settling time of the comparison, the
smallest peak tip deflection of each family's (re-simulated) front among its designs settled
by then, and the best manufacturable noncircular gear (a family whose every drive is
noncircular and must be convex) against the best circular one (every drive's law 0). A
family with neither property (a noncircular law without the convexity constraint) is shown
but is not a gear one can cut.
"""

from __future__ import annotations

import math

from ..cosim.comparison import component_for
from .search import objectives_of

__all__ = ["CIRCULAR", "CONVEX", "NONCIRCULAR", "family_kind", "best_at", "equal_settling",
           "answer", "nesting", "NESTING_TOLERANCE", "moved",
           "peak_order", "ORDER_WORDS", "robust_verdict", "settled_draws"]

CIRCULAR, CONVEX, NONCIRCULAR = "circular", "noncircular, convex", "noncircular, not convex"
"""The kinds of family: circular gears; noncircular and manufacturable; noncircular only."""


def family_kind(spec, family) -> str:
    """:data:`CIRCULAR`, :data:`CONVEX` or :data:`NONCIRCULAR` for ``family``."""
    drives = (spec.scenario.reference or {}).get("drives", [])
    names = family.problem.names
    laws = [component_for(family.problem.scenario, d).values["gear_law"] for d in drives]
    if all(law == 0 for law in laws) and not any(f"{d}.gear_law" in names for d in drives):
        return CIRCULAR
    convex = {c["drive"] for c in family.problem.constraints if c["type"] == "convex"}
    return CONVEX if all(d in convex for d in drives) else NONCIRCULAR


def best_at(front, limit: float):
    """The record of ``front`` with the smallest peak among those settled by ``limit`` (or None)."""
    settled = [r for r in front if objectives_of(r)[1] <= limit]
    return min(settled, key=lambda r: objectives_of(r)[0]) if settled else None


def equal_settling(fronts: dict, limits) -> dict:
    """Settling time (text) -> family -> smallest front peak settled by then (None if none)."""
    out = {}
    for lim in limits:
        row = {}
        for fam, recs in fronts.items():
            rec = best_at(recs, lim)
            row[fam] = None if rec is None else objectives_of(rec)[0]
        out[f"{lim:g}"] = row
    return out


def answer(fronts: dict, kinds: dict, limits) -> list[dict]:
    """Per settling time: the best circular and the best convex noncircular design.

    Returns
    -------
    list of dict
        ``settling``; ``circular`` and ``convex``, each None or a dict with ``family``,
        ``tip_peak`` and ``key`` (the design); ``gain``: the convex gear's peak relative to the
        circular one's, minus 1 (negative: the noncircular gear is better), or None when one
        of them has no design settled by then.
    """
    out = []
    for lim in limits:
        row = {"settling": float(lim)}
        for kind, field in ((CIRCULAR, "circular"), (CONVEX, "convex")):
            cands = [(f, best_at(recs, lim)) for f, recs in fronts.items()
                     if kinds.get(f) == kind]
            cands = [(f, r) for f, r in cands if r is not None]
            f, r = min(cands, key=lambda c: objectives_of(c[1])[0]) if cands else (None, None)
            row[field] = None if r is None else {"family": f, "tip_peak": objectives_of(r)[0],
                                                 "key": r["key"]}
        circ, conv = row["circular"], row["convex"]
        row["gain"] = (None if circ is None or conv is None
                       else conv["tip_peak"] / circ["tip_peak"] - 1.0)
        out.append(row)
    return out


NESTING_TOLERANCE = 1e-4
"""Relative peak difference below which a containing family is not behind: the same design
simulated twice at a ratio equal to the last digit (shaping's at N_p = K_t/R_a through
shaping_ratio's unit cube) gives peaks 6e-8 apart with the accurate master at rtol 1e-8."""


def nesting(families, fronts: dict, limits) -> list[dict]:
    """Where a family's front lies above the front of a family its box holds.

    A family that ``contains`` another can reach every design of the other's, so at every
    settling time its smallest peak should be at most the other's. Where it is larger (or
    where only the other has a design settled by then), its search has not found designs in
    its own box: its front is not converged there, whatever the hypervolume rule says. Larger
    means by more than :data:`NESTING_TOLERANCE`.

    Parameters
    ----------
    families : sequence of Family
        The study's families (their ``contains``).
    fronts : dict
        Family -> re-simulated front; a pair is checked only when both were run.
    limits : sequence of float
        Settling times [s].

    Returns
    -------
    list of dict
        One per checked pair: ``outer``, ``inner`` and ``behind``, a list of ``settling``,
        ``outer`` (its smallest peak, None if none settled by then) and ``inner`` [m].
    """
    out = []
    for fam in families:
        for inner in fam.contains:
            if fam.name not in fronts or inner not in fronts:
                continue
            behind = []
            for lim in limits:
                b = best_at(fronts[inner], lim)
                if b is None:
                    continue
                a = best_at(fronts[fam.name], lim)
                peak_a = None if a is None else objectives_of(a)[0]
                if peak_a is None or peak_a > objectives_of(b)[0] * (1.0 + NESTING_TOLERANCE):
                    behind.append({"settling": float(lim), "outer": peak_a,
                                   "inner": objectives_of(b)[0]})
            out.append({"outer": fam.name, "inner": inner, "behind": behind})
    return out


def moved(pairs) -> dict:
    """How far the accurate simulation moved the search's values of the same designs.

    Parameters
    ----------
    pairs : sequence of (dict, dict)
        (search record, accurate record) of each re-simulated design.

    Returns
    -------
    dict
        ``tip_peak``: the largest relative change of the peak [1]; ``tip_settling_time``: the
        largest change of the settling time [s]; ``changed_feasibility``: designs whose
        verdict changed (NaN changes when nothing was simulated on both sides).
    """
    dp, ds, flips = [], [], 0
    for search, accurate in pairs:
        flips += bool(search.get("feasible")) != bool(accurate.get("feasible"))
        (p0, s0), (p1, s1) = objectives_of(search), objectives_of(accurate)
        if max(p0, s0, p1, s1) < 1e5 and p0 > 0:
            dp.append(abs(p1 / p0 - 1.0))
            ds.append(abs(s1 - s0))
    return {"tip_peak": max(dp) if dp else math.nan,
            "tip_settling_time": max(ds) if ds else math.nan, "changed_feasibility": flips}


def peak_order(robustness: dict, a: str, b: str) -> str | None:
    """How knee ``a``'s peak compares with knee ``b``'s over their 5-95 % draw ranges.

    Returns
    -------
    str or None
        ``"holds"`` (``a``'s 95th percentile below ``b``'s 5th), ``"reversed"`` (the other
        way round), ``"overlap"``; None when either has no finite range.
    """
    ra, rb = robustness.get(a), robustness.get(b)
    if not ra or not rb:
        return None
    pa, pb = ra["tip_peak"], rb["tip_peak"]
    if not all(math.isfinite(x) for x in (pa["p95"], pb["p5"], pa["p5"], pb["p95"])):
        return None
    if pa["p95"] < pb["p5"]:
        return "holds"
    return "reversed" if pb["p95"] < pa["p5"] else "overlap"


ORDER_WORDS = {"holds": "holds", "reversed": "reversed",
               "overlap": "does not hold for every draw"}
"""The first words of :func:`robust_verdict` (before its colon) for each :func:`peak_order`."""


def robust_verdict(robustness: dict, a: str, b: str) -> str | None:
    """Whether knee ``a``'s smaller peak than knee ``b``'s holds in every 5-95 % draw range."""
    order = peak_order(robustness, a, b)
    if order is None:
        return None
    pa, pb = robustness[a]["tip_peak"], robustness[b]["tip_peak"]
    if order == "holds":
        why = (f"{a}'s knee peak stays below {b}'s in the draws ({pa['p95']:.4g} m at its 95th "
               f"percentile against {pb['p5']:.4g} m at {b}'s 5th)")
    elif order == "reversed":
        why = f"{b}'s knee peak stays below {a}'s in the draws"
    else:
        why = (f"the 5-95 % peak ranges of {a} ({pa['p5']:.4g}-{pa['p95']:.4g} m) and {b} "
               f"({pb['p5']:.4g}-{pb['p95']:.4g} m) overlap")
    return f"{ORDER_WORDS[order]}: {why}"


def settled_draws(entry: dict, limit: float) -> tuple[int, int] | None:
    """How many of a design's draws are feasible and settled by ``limit``, of how many.

    Parameters
    ----------
    entry : dict
        The design's robustness summary (:func:`orchestrator.study.robustness.summary`).
    limit : float
        The settling time the design is compared at [s].

    Returns
    -------
    tuple of int or None
        ``(settled, draws)``; None for a summary without the draws' settling times.
    """
    times = entry.get("settling_times")
    if times is None:
        return None
    return sum(t is not None and t <= limit for t in times), len(times)
