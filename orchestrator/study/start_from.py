"""A family's first generation from the fronts of families this study searched before it.

``--warm-start`` starts a family from the fronts of an earlier study's files. A family's
``start_from`` names families of the same study, earlier in its file, whose re-simulated
fronts start it: one command then does what took a study, a file edited by hand and a
second study. The robust searches (:mod:`orchestrator.study.robust_search`) need it: from a
random first generation the two-beam free-form search had not converged after 55
generations (1.4 h) and settled in every told plant only by 11 s, where a start from the
convex hyperbolic front settled by 8 s (``docs/study.md``).

Each design of a source's front (its accurate records, in the order of the front) becomes a
design of this family:

- a variable both vary keeps its value;
- a free-form drive of this family (``gear_law`` 2, its ``knot[k]`` varied) whose law the
  source does not vary knot by knot takes the source design's gear law sampled at its knots
  (:func:`slewgear.gears.sampled_knots`): a hyperbolic design becomes the free-form law
  through its ratios at the knots, and that drive's ``c1``, ``c2`` and ``gear_law`` are
  replaced by them;
- every other variable of this family takes the source's value of it: the value this
  family's ``contains`` entry states for the source, else its scenario's parameter, else the
  FMU's start value (``shaping`` in ``shaping_ratio`` at the 1:1 drive's N_p, not the FMU's 0).

A design is left out (and counted) when a value falls outside this family's box, or when the
source varies a variable this family does not and the knots do not replace (a set-point
ramp's duration in a family without a set-point): it would be another design. A start is a
first generation, not a claim that the families hold the same designs; every design of it
is simulated again by this family's search.

Every source's front is taken whole, each design once: no design of one source is dropped
because another's dominates it nominally, since the robust search wants exactly the designs
that settle in every draw and a nominal front can drop them. Designs of a ``--warm-start``
file come first; the generation is filled at random up to a population, and one of more is
simulated whole (NSGA-II's survival keeps a population of it).
"""

from __future__ import annotations

import numpy as np

from slewgear.gears import FREEFORM_LAW, sampled_knots
from slewgear.params import ParameterError

from .search import to_unit_cube
from .warm import filled, value_in_box

__all__ = ["source_label", "labels", "knot_drives", "mapped_design", "pooled_start"]

_GEAR_PARAMETERS = ("gear_law", "c1", "c2")
"""The parameters of a drive's law that sampled knots replace."""


def source_label(name: str) -> str:
    """How a ``start_from`` family is named among a warm start's ``sources``."""
    return f"front of {name} (start_from)"


def labels(family) -> list[str]:
    """:func:`source_label` of each of ``family``'s ``start_from`` families."""
    return [source_label(name) for name in family.start_from]


def knot_drives(family) -> dict[str, list[str]]:
    """The free-form drives whose knots ``family`` varies: instance -> its knot variables.

    A drive counts when its ``gear_law`` is :data:`~slewgear.gears.FREEFORM_LAW` in every
    design of the family and the family varies each of its ``n_knots`` knots.
    """
    problem = family.problem
    varied = set(problem.names)
    out = {}
    for drive in problem.scenario.reference.get("drives", []):
        if drive + ".gear_law" in varied or problem.fixed_value(drive + ".gear_law") != \
                FREEFORM_LAW:
            continue
        n = problem.fixed_value(drive + ".n_knots")
        names = [f"{drive}.knot[{k}]" for k in range(1, int(n or 0) + 1)]
        if names and all(name in varied for name in names):
            out[drive] = names
    return out


def mapped_design(family, source, design: dict) -> dict | None:
    """``source``'s design as a design of ``family``, or None when it is not one.

    Parameters
    ----------
    family, source : Family
        This family and one of its ``start_from`` families.
    design : dict
        A design of ``source`` (variable name -> value).

    Returns
    -------
    dict or None
        A value for every variable of ``family``, each inside its box; None when a value
        falls outside it, when ``design`` varies a variable ``family`` neither varies nor
        replaces by sampled knots, or when its gear law cannot be sampled.
    """
    values = dict(design)
    source_varies = set(source.problem.names)
    replaced = set()
    for drive, knots in knot_drives(family).items():
        if all(k in source_varies for k in knots):
            continue  # the source varies the same knots: they are its values
        try:
            gear = source.problem.gears(design)[drive]
        except (ParameterError, KeyError, ValueError):
            return None
        theta_max = family.problem.fixed_value(drive + ".theta_max")
        sampled = sampled_knots(gear, len(knots), theta_max)
        values.update({name: float(v) for name, v in zip(knots, sampled, strict=True)})
        replaced |= {f"{drive}.{p}" for p in _GEAR_PARAMETERS}
    mine = {v.name: v for v in family.problem.variables}
    if set(design) - set(mine) - replaced:
        return None  # the source varies something this family holds fixed: another design
    stated = family.contains_at.get(source.name, {})  # where its own value means another
    out = {}
    for name, variable in mine.items():
        value = values.get(name, stated.get(name, source.problem.fixed_value(name)))
        value = None if value is None else value_in_box(variable, value)
        if value is None:
            return None
        out[name] = value
    return out


def pooled_start(family, sources: dict, population: int, seed: int,
                 warm: dict | None = None) -> dict:
    """The first generation of ``family`` from its ``start_from`` fronts (and a warm start).

    Parameters
    ----------
    family : Family
        A family with ``start_from``.
    sources : dict
        Each ``start_from`` family (in its order) -> ``(Family, front)``, the front being the
        accurate records this study reports for it.
    population : int
        The generation's size.
    seed : int
        The search's seed (the random fill, as :func:`~orchestrator.study.warm.first_generation`).
    warm : dict, optional
        The family's start from ``--warm-start`` files; its designs come first.

    Returns
    -------
    dict
        As :func:`~orchestrator.study.warm.first_generation`: ``sources`` (the files, then
        :func:`labels`), ``rows`` (the files' rows and the fronts' designs), ``outside_box``
        (of those, the ones left out), ``designs`` and ``X`` (the designs, then random
        points up to ``population``).
    """
    chosen = [] if warm is None else [np.asarray(x, dtype=float)
                                      for x in warm["X"][:warm["designs"]]]
    rows = 0 if warm is None else warm["rows"]
    refused = 0 if warm is None else warm["outside_box"]
    seen = {tuple(x) for x in chosen}
    for name in family.start_from:
        source, front = sources[name]
        for rec in front:
            rows += 1
            design = mapped_design(family, source, rec.get("design") or {})
            if design is None:
                refused += 1
                continue
            x = to_unit_cube(family, design)
            if tuple(x) not in seen:
                seen.add(tuple(x))
                chosen.append(x)
    X = filled(family, chosen, population, seed)
    own = labels(family)
    files = [] if warm is None else [s for s in warm["sources"] if s not in own]
    return {"sources": files + own, "rows": rows, "outside_box": refused,
            "designs": len(chosen), "X": X.tolist()}
