"""A family searched for robust settling: every design told with its own draws of the plant.

A nominal search finds the designs that settle fastest on the nominal plant; under the
report's robustness draws many of them settle seconds later (a gear design's tip settling
spreads by 1.5 to 2.6 s over draws of +/- 10 %), and the nominal front can drop the designs
that would settle by a time in every draw. A family with ``robust_settling`` (``draws``,
``seed``) is searched for that instead: every nominally feasible design of a generation is
simulated again under ``draws`` seeded draws of the plant (the parameters and spread of
``study.robustness``, the search's master), and NSGA-II is told

- the nominal peak tip deflection (what the report's settled-in-every-draw answer compares),
- the latest tip settling time over the nominal plant and the draws,
- one more constraint, the fraction of draws that are infeasible (the design is infeasible
  unless it is 0).

The draws come from ``robust_settling.seed``, never ``study.robustness.seed``: the report's
draws then check the designs this search finds out of sample. ``robust_settling.corners``
adds plants told to every design besides the random draws, parameters at an end of their
spread (:func:`~orchestrator.study.robustness.corner_points`): random draws can miss the plant
that breaks a design (4 uniform draws hold no beam 4 % or more soft with a probability of
0.25 to 0.46, and a gear design's settling jumps by 1.2 to 1.9 s on such a beam), a corner
cannot. The nominal records stay in the
evaluation log as they are (each draw is logged under its own key), and the told values ride
on the records the search holds (:data:`ROBUST`), so a resumed run tells NSGA-II the same
values and asks for the same designs.

Downstream (:mod:`orchestrator.study.command`), the family's front for the robust answer is
the set non-dominated on the told objectives (:func:`told_view`), each simulated again
nominally with the accurate master; its nominal front is what the nominal tables show.
"""

from __future__ import annotations

from ..design.optimizer import Evaluator
from .robustness import draw_settling, plant_points, robustness_problem
from .search import objectives_of
from .section import TIP_SETTLING

__all__ = ["ROBUST", "ROBUST_CONSTRAINT", "told_view", "judged_front", "SearchDraws"]

ROBUST = "robust"
"""The field of a search record that holds what its draws told (:meth:`SearchDraws.__call__`)."""

ROBUST_CONSTRAINT = "robust_draws_feasible"
"""The constraint NSGA-II is told: minus the fraction of the design's draws that are
infeasible (>= 0 feasible)."""


def told_view(rec: dict) -> dict:
    """``rec`` as a robust search judges it (``rec`` itself when it holds no :data:`ROBUST`).

    The tip settling time is the latest over the nominal plant and the draws; the design is
    feasible when it is nominally and in every draw; the constraints hold
    :data:`ROBUST_CONSTRAINT`.

    Examples
    --------
    >>> rec = {"key": "a", "feasible": True, "constraints": {"c": 0.1},
    ...        "terms": {"tip_peak": 0.02, "tip_settling_time": 3.0},
    ...        "robust": {"draws": 4, "infeasible": 1, "settling": 3.6}}
    >>> v = told_view(rec)
    >>> v["terms"]["tip_settling_time"], v["feasible"], v["constraints"]["robust_draws_feasible"]
    (3.6, False, -0.25)
    """
    told = rec.get(ROBUST)
    if told is None:
        return rec
    terms = dict(rec.get("terms") or {})
    if told.get("settling") is not None:
        terms[TIP_SETTLING] = told["settling"]
    share = told["infeasible"] / told["draws"] if told["draws"] else 0.0
    return {**rec, "terms": terms,
            "feasible": bool(rec.get("feasible")) and told["infeasible"] == 0,
            "constraints": {**(rec.get("constraints") or {}), ROBUST_CONSTRAINT: -share}}


def judged_front(records) -> list[dict]:
    """The records on the front as the search judged them (told values for a robust search).

    The records themselves (nominal values) are returned, sorted as
    :func:`orchestrator.study.fronts.front` sorts the told views.
    """
    from .fronts import front

    nominal = {r["key"]: r for r in records}
    return [nominal[r["key"]] for r in front([told_view(r) for r in records])]


class SearchDraws:
    """The draws a robust search tells NSGA-II of (see the module docstring).

    Parameters
    ----------
    spec : StudySpec
        The study.
    family : Family
        A family with ``robust`` set.
    client, log, should_stop, log_only
        As for :class:`~orchestrator.design.optimizer.Evaluator`.
    out : Path
        The study's knee directory (only named in the draws' scenarios; nothing is written).

    Attributes
    ----------
    runs : int
        Draws asked for so far (simulated, or read from the log).
    """

    def __init__(self, spec, family, client, log, out, should_stop=None, log_only=False):
        self.spec, self.family, self.out = spec, family, out
        self.client, self.log = client, log
        self.should_stop, self.log_only = should_stop, log_only
        self.draws, self.seed = int(family.robust["draws"]), int(family.robust["seed"])
        self.corners = list(family.robust.get("corners") or [])
        self.evaluation = spec.scenario.raw["study"].get("evaluation")
        self._told: dict[str, dict] = {}
        self.runs = 0

    def _draw(self, rec: dict, progress) -> dict:
        from .knees import knee_scenario

        raw = knee_scenario(self.spec, self.family, rec, self.out, accurate=False)
        problem = robustness_problem(self.spec, self.family, raw,
                                     evaluation=self.evaluation or {})
        ev = Evaluator(problem, self.client, self.log, progress=progress,
                       should_stop=self.should_stop, log_only=self.log_only)
        points = list(plant_points(self.seed, problem, self.draws, self.corners,
                                   self.spec.robustness["spread"]))
        draws = ev.records(points)
        self.runs += len(draws)
        times = [draw_settling(d) for d in draws]
        late = [t for t in times if t is not None]
        return {"draws": len(points), "seed": self.seed, "corners": len(self.corners),
                "infeasible": sum(t is None for t in times),
                "settling": max([objectives_of(rec)[1], *late]),
                "settling_times": times}

    def __call__(self, records, progress=None) -> list[dict]:
        """``records`` (a generation's nominal ones) each with its :data:`ROBUST` field.

        A design that is not nominally feasible is not drawn (it is infeasible whatever its
        draws); its field says 0 draws.
        """
        drawn = {r["key"] for r in records if r.get("feasible") and r.get("terms")}
        if progress is not None:
            progress.total += ((self.draws + len(self.corners))
                               * len(drawn - set(self._told)))
            progress.refresh()
        out = []
        for rec in records:
            if rec["key"] in drawn:
                if rec["key"] not in self._told:
                    self._told[rec["key"]] = self._draw(rec, progress)
                told = self._told[rec["key"]]
            else:
                told = {"draws": 0, "seed": self.seed, "corners": 0, "infeasible": 0,
                        "settling": None, "settling_times": []}
            out.append({**rec, ROBUST: told})
        return out
