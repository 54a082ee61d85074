"""Design variables on a bound of their box, and what lies beyond it.

A front point whose variable sits on a bound says the box may have cut the search short. The
report lists those variables (:func:`at_bounds`) and tries each binding one: the front's
designs at the bound, with that one variable moved :data:`PROBE_STEP` of its search range
past the bound and nothing else changed, simulated by the accurate master
(:func:`probe_points`, :func:`beyond`). The verdict says whether widening the box would move
what the study answers (the compared peaks), so that a bound is either widened or shown to
be the box's edge rather than the search's.
"""

from __future__ import annotations

import math
from collections import Counter

from ..design.evaluation import FEASIBILITY_TOLERANCE, REFUSED
from ..design.optimizer import Evaluator, LogEnded
from ..errors import RegulatorDesignError
from .answer import best_at
from .fronts import front as non_dominated
from .search import objectives_of

__all__ = ["BOUND_FRACTION", "PROBE_STEP", "PROBE_POINTS", "at_bounds", "probe_points",
           "beyond", "probe_bounds", "probe_summary", "VERDICTS"]

BOUND_FRACTION = 0.01
"""A variable within this fraction of its search range from a bound sits on that bound."""

PROBE_STEP = 0.02
"""How far past a bound a probe moves the variable, as a fraction of its search range (twice
the band of :data:`BOUND_FRACTION` that flags it: 0.32 decades of a 16-decade weight box,
a factor of 2.1; 0.2 s of the 0.2 to 10 s ramp)."""

PROBE_POINTS = 8
"""At most this many front designs are probed per bound (the compared picks first)."""

VERDICTS = {
    "edge": "no design is feasible beyond: the bound is the edge of what works",
    "dominated": "feasible beyond, but none joins the front",
    "between": "designs beyond join the front, but no compared peak falls by more than the "
               "stopping rule's tolerance for them (they join between the compared times, "
               "or by less)",
    "widen": "a compared peak falls beyond the bound: widen the box",
}
"""What each verdict of :func:`beyond` means (the report's legend)."""


def _near(v, side: str, front) -> list[dict]:
    return [r for r in front if v.name in r.get("design", {}) and
            (v.to_search(r["design"][v.name]) <= BOUND_FRACTION if side == "lower"
             else v.to_search(r["design"][v.name]) >= 1.0 - BOUND_FRACTION)]


def at_bounds(family, front) -> list[dict]:
    """The design variables within :data:`BOUND_FRACTION` of a bound on the front.

    Categorical variables have no bounds to sit on. Each entry: ``variable``, ``bound``
    ("lower" or "upper"), its ``value``, the number of front ``points`` there, and
    ``binding``: False for an LQR weight at its lower bound on every such point when a
    thousand times smaller a weight gives the same gains (to 1e-6 of the largest): the weight
    is zero in effect, and nothing lies beyond the bound.
    """
    out = []
    for v in family.problem.variables:
        if v.choices:
            continue
        for side, bound in (("lower", v.lower), ("upper", v.upper)):
            near = _near(v, side, front)
            if near:
                binding = not (side == "lower" and v.name.startswith("lqr.") and all(
                    _zero_weight(family.problem, r["design"], v.name) for r in near))
                out.append({"variable": v.name, "bound": side, "value": bound,
                            "points": len(near), "binding": binding})
    return out


def _zero_weight(problem, design: dict, name: str) -> bool:
    """Whether the LQR weight ``name`` of ``design`` no longer changes the gains."""
    a = problem.parameters(design)
    try:
        b = problem.parameters(dict(design, **{name: design[name] * 1e-3}))
    except RegulatorDesignError:  # a smaller weight has no LQR: the weight matters
        return False
    gains = [k for k in a if ".G[" in k]
    scale = max((abs(a[k]) for k in gains), default=0.0)
    return bool(gains) and max(abs(a[k] - b[k]) for k in gains) <= 1e-6 * scale


def probe_points(family, front, entry: dict, limits, most: int = PROBE_POINTS):
    """The designs that try what lies past the bound of ``entry`` (from :func:`at_bounds`).

    Parameters
    ----------
    family : Family
        The family (its search problem's variables and box).
    front : list of dict
        Its re-simulated front.
    entry : dict
        One bound of :func:`at_bounds`.
    limits : sequence of float
        The compared settling times [s].
    most : int
        The most front designs to move.

    Returns
    -------
    value : float
        The variable's value past the bound (:data:`PROBE_STEP` of its search range).
    points : list of list of float
        Search coordinates of the problem (not NSGA-II's unit cube) of each probe: a front
        design at the bound with only this variable moved. The designs are the front's
        compared picks that sit at the bound (in order of the compared times), then others
        at the bound spread evenly over the settling times, ``most`` in all.
    """
    variables = family.problem.variables
    i = next(k for k, v in enumerate(variables) if v.name == entry["variable"])
    v = variables[i]
    near = _near(v, entry["bound"], front)
    keys = {r["key"] for r in near}
    chosen = []
    for lim in limits:
        pick = best_at(front, lim)
        if pick is not None and pick["key"] in keys:
            keys.discard(pick["key"])  # each design once
            chosen.append(pick)
    rest = sorted((r for r in near if r["key"] in keys), key=lambda r: objectives_of(r)[1])
    room = max(0, most - len(chosen))
    if rest and room:
        step = len(rest) / min(room, len(rest))
        chosen += [rest[int(k * step)] for k in range(min(room, len(rest)))]
    u = -PROBE_STEP if entry["bound"] == "lower" else 1.0 + PROBE_STEP
    points = []
    for rec in chosen[:most]:
        x = [float(w.to_search(rec["design"][w.name])) for w in variables]
        x[i] = u
        points.append(x)
    return v.from_search(u), points


def beyond(front, probed, limits, tolerance: float) -> dict:
    """What the probes of one bound found, against the family's front.

    Parameters
    ----------
    front : list of dict
        The family's re-simulated front.
    probed : list of dict
        The accurate records of the probes (:func:`probe_points`).
    limits : sequence of float
        The compared settling times [s].
    tolerance : float
        A compared peak that falls by more than this fraction "falls" (the stopping rule's
        tolerance for the compared peaks).

    Returns
    -------
    dict
        ``tried``, ``feasible``: probes, and those feasible; ``joined``: feasible probes on the
        front pooled with them; ``fall`` [1] and ``at`` [s]: the largest fall of a compared
        peak and its time (0 and None when none falls); ``broken``: why the infeasible ones
        are (violated constraint, ``refused`` for parameters the model does not take, or the
        status of a failed run -> probes); ``verdict``: a key of :data:`VERDICTS`.
    """
    feasible = [r for r in probed if r.get("feasible")]
    pooled = non_dominated(list(front) + feasible)
    keys = {r["key"] for r in feasible}
    joined = sum(r["key"] in keys for r in pooled)
    fall, at = 0.0, None
    for lim in limits:
        before, after = best_at(front, lim), best_at(pooled, lim)
        if after is None:
            continue
        p1 = objectives_of(after)[0]
        change = 1.0 if before is None else 1.0 - p1 / objectives_of(before)[0]
        if change > fall:
            fall, at = change, float(lim)
    broken = Counter()
    for r in probed:
        if r.get("feasible"):
            continue
        if str(r.get("message", "")).startswith(REFUSED):
            broken.update(["refused"])  # the FMU or the gear law takes no such value
            continue
        cons = r.get("constraints") or {}
        names = [n for n, c in cons.items()
                 if not (math.isfinite(c) and c >= -FEASIBILITY_TOLERANCE)]
        broken.update(names if r.get("status") == "infeasible" and names
                      else [r.get("status", "failed")])
    if not feasible:
        verdict = "edge"
    elif not joined:
        verdict = "dominated"
    elif fall <= tolerance:
        verdict = "between"
    else:
        verdict = "widen"
    return {"tried": len(probed), "feasible": len(feasible), "joined": joined,
            "fall": fall, "at": at,
            "broken": dict(broken.most_common()), "verdict": verdict}


def probe_summary(entry: dict) -> str:
    """``entry``'s probe in words for a table cell (``-`` when it was not probed)."""
    p = entry.get("probe")
    if not p:
        return "-"
    if p["verdict"] == "widen":
        return f"**widen**: {100 * p['fall']:.1f} % at {p['at']:g} s"
    if p["verdict"] == "between" and p["at"] is not None:
        return f"between ({100 * p['fall']:.2g} % at {p['at']:g} s)"
    return p["verdict"]


def probe_bounds(spec, fronts: dict, client, log, should_stop=None, progress: bool = True,
                 log_only: bool = False) -> dict:
    """Every family's variables on a bound (:func:`at_bounds`), each binding one probed.

    The probes of a family run as one batch of its accurate evaluation (in parallel, logged,
    so a resumed report replays them). A robust family's bounds are listed, not probed: its
    front was chosen by its draws, which a nominal probe does not see.

    Parameters
    ----------
    spec : StudySpec
        The study (its families, compared times and stopping rule).
    fronts : dict
        Family -> its re-simulated front.
    client, log, should_stop
        As for :class:`~orchestrator.design.optimizer.Evaluator`.
    progress : bool
        A progress bar per family with probes.
    log_only : bool
        A replay (``--replay-only``): probes the log does not hold leave the family's
        bounds listed but not probed.

    Returns
    -------
    dict
        Family -> entries of :func:`at_bounds`, a probed one with ``probed_value`` and
        ``probe`` (:func:`beyond`).
    """
    from tqdm import tqdm

    limits = list(spec.comparison)
    conv = spec.search["convergence"]
    tolerance = conv["compared"] if conv.get("compared") is not None else conv["tolerance"]
    out = {}
    for fam in spec.families:
        entries = out[fam.name] = at_bounds(fam, fronts[fam.name])
        if fam.robust is not None:
            continue
        todo = []
        for e in (e for e in entries if e["binding"]):
            e["probed_value"], points = probe_points(fam, fronts[fam.name], e, limits)
            todo.append((e, points))
        asked = [x for _, points in todo for x in points]
        if not asked:
            continue
        bar = (tqdm(total=len(asked), desc=f"{fam.name} probing past its bounds", unit="eval",
                    dynamic_ncols=True) if progress else None)
        ev = Evaluator(fam.accurate, client, log, progress=bar, should_stop=should_stop,
                       log_only=log_only)
        try:
            records = ev.records(asked)
        except LogEnded:
            continue
        finally:
            if bar is not None:
                bar.close()
        k = 0
        for e, points in todo:
            e["probe"] = beyond(fronts[fam.name], records[k:k + len(points)], limits,
                                tolerance)
            k += len(points)
    return out
