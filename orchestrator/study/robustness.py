"""Robustness of the knee designs: N seeded draws of the plant parameters, on Dask.

Each knee design (its gains, gear and set-point fixed) is simulated again with every parameter
of ``robustness.parameters`` (EI, rho, the motor constants) drawn independently and uniformly
within ``+/- spread`` of its value; parameters whose value is 0 (the ideal drive's K_b and I_m)
stay 0. The step-down ratio N_p, which MotorGear pins to K_t/R_a by default (so that a change of
K_t or R_a would cancel out of the drive gain), is held at its nominal value. The draws are
the search coordinates of a design problem whose variables are those parameters, so every
draw goes through the same evaluation path (cached, logged, one Dask batch per family).
"""

from __future__ import annotations

import copy
import math

import numpy as np

from ..cosim.comparison import component_for
from ..design.optimizer import Evaluator
from ..design.problem import design_problem
from ..errors import ScenarioError
from ..scenario import parse_scenario
from .fronts import save_axes
from .search import objectives_of
from .section import accurate_evaluation, robustness_values, study_objective

__all__ = ["robustness_problem", "draw_points", "corner_points", "plant_points",
           "report_points", "draw_settling", "run_robustness", "summary", "DesignDraws",
           "design_draws", "plot_robustness"]


def robustness_problem(spec, family, knee_raw: dict, evaluation: dict | None = None):
    """The design problem whose search coordinates are the draws around ``knee_raw``.

    Each draw is simulated with ``evaluation`` (an ``optimize.evaluation``; by default the
    study's accurate one).

    Raises
    ------
    ScenarioError
        A parameter of ``robustness.parameters`` that is not a Real parameter of an instance
        (at ``$.study.robustness.parameters[i]``).
    """
    study = spec.scenario.raw["study"]
    rob = spec.robustness
    raw = copy.deepcopy(knee_raw)
    nominal_sc = parse_scenario(raw, spec.scenario.source, resolve_fmu=spec.resolve_fmu)
    found, problems = robustness_values(nominal_sc, rob["parameters"])
    values = {ref: v for ref, v in found.items() if v != 0}
    if problems:
        raise ScenarioError(spec.scenario.source, problems)
    for inst_name, inst in nominal_sc.instances.items():
        if inst.builtin == "MotorGear":  # hold N_p (0 pins it to Kt/Ra, which would cancel)
            comp = component_for(nominal_sc, inst_name)
            params = raw["instances"][inst_name].setdefault("parameters", {})
            if comp.values["Np"] == 0:
                params["Np"] = comp.values["Kt"] / comp.values["Ra"]
    s = float(rob["spread"])
    raw["optimize"] = {
        "description": f"robustness of the {family.name} knee",
        "variables": [{"name": ref, "lower": v * (1 - s) if v > 0 else v * (1 + s),
                       "upper": v * (1 + s) if v > 0 else v * (1 - s), "start": v}
                      for ref, v in values.items()],
        "objective": study_objective(study),
        "constraints": copy.deepcopy(study.get("constraints", []))
        + copy.deepcopy(family.spec.get("constraints", [])),
        "algorithm": {"method": "differential_evolution"}}
    raw["optimize"]["evaluation"] = (accurate_evaluation(study) if evaluation is None
                                     else copy.deepcopy(evaluation))
    return design_problem(parse_scenario(raw, spec.scenario.source,
                                         resolve_fmu=spec.resolve_fmu))


def draw_points(seed: int, problem, draws: int) -> np.ndarray:
    """The ``draws`` points (unit cube) of ``problem`` from ``seed``: the same for every design.

    The generator's stream is extended, not redrawn, by a larger ``draws``: the first draws
    of 16 are the 8 draws of the same seed.
    """
    rng = np.random.default_rng(int(seed))
    return rng.uniform(0.0, 1.0, size=(draws, len(problem.variables)))


def corner_points(problem, corners, spread: float) -> np.ndarray:
    """The points (unit cube) of ``problem`` of the corner plants ``corners``.

    Each corner maps parameters ("instance.variable") to ``"low"`` (value x (1 - spread))
    or ``"high"`` (value x (1 + spread)); every other parameter keeps its value (the draws'
    centre, ``variable.start``). A parameter that is not a variable of ``problem`` is one
    whose value is 0 (it is not drawn) and stays 0.

    Examples
    --------
    A positive parameter's low end is the search coordinate 0, a negative one's is 1:

    >>> from orchestrator.design.problem import DesignVariable
    >>> class P:
    ...     variables = [DesignVariable("beam.EI", 0.9, 1.1, 1.0),
    ...                  DesignVariable("x.c", -1.1, -0.9, -1.0)]
    >>> corner_points(P(), [{"beam.EI": "low", "x.c": "low"}], 0.1).round(12).tolist()
    [[0.0, 1.0]]
    """
    names = [v.name for v in problem.variables]
    out = np.array([[v.to_search(v.start) for v in problem.variables]] * len(corners),
                   dtype=float).reshape(len(corners), len(names))
    for i, corner in enumerate(corners):
        for ref, end in corner.items():
            if ref not in names:
                continue
            var = problem.variables[names.index(ref)]
            out[i, names.index(ref)] = var.to_search(
                var.start * (1 - spread if end == "low" else 1 + spread))
    return np.clip(out, 0.0, 1.0)


def plant_points(seed: int, problem, draws: int, corners, spread: float) -> np.ndarray:
    """``draws`` random points of ``seed`` (:func:`draw_points`), then the ``corners``.

    A design's draw ``i < draws`` is the same plant whether corners are given or not.
    """
    return np.vstack([draw_points(seed, problem, draws),
                      corner_points(problem, corners or [], float(spread))])


def report_points(spec, problem, draws: int) -> np.ndarray:
    """The points of the report's draws of a design: ``draws`` random, then the corners.

    :func:`plant_points` of ``robustness.seed`` and ``robustness.corners``.
    """
    rob = spec.robustness
    return plant_points(rob["seed"], problem, draws, rob.get("corners"), rob["spread"])


def run_robustness(spec, subjects: dict, client, log, draws: int, progress: bool = True,
                   should_stop=None) -> dict:
    """Simulate every subject design under ``draws`` seeded draws and the corner plants.

    Every design sees the same draws (the generator restarts from ``robustness.seed`` for
    each: common random numbers, so that two designs are compared under the same plants).

    Parameters
    ----------
    subjects : dict
        Name -> ``(family, raw)``: the design's family and its scenario JSON (as
        :func:`orchestrator.study.knees.knee_scenario` writes it).

    Returns
    -------
    dict
        Name -> list of records, one per draw.
    """
    from tqdm import tqdm

    out = {}
    for name, (family, raw) in subjects.items():
        problem = robustness_problem(spec, family, raw)
        points = report_points(spec, problem, draws)
        ev = Evaluator(problem, client, log, should_stop=should_stop)
        ev.progress = (tqdm(total=len(points), desc=f"robustness {name}", unit="eval")
                       if progress else None)
        try:
            out[name] = ev.records(list(points))
        finally:
            if ev.progress is not None:
                ev.progress.close()
    return out


def draw_settling(rec: dict) -> float | None:
    """A draw's tip settling time [s]; None for a draw that is infeasible (or failed)."""
    return float(objectives_of(rec)[1]) if rec.get("feasible") and rec.get("terms") else None


def summary(records) -> dict:
    """Mean and 5-95 % range of the tip peak and tip settling time, and the feasible count.

    ``settling_times`` holds each draw's tip settling time [s] in draw order, None for a draw
    that is infeasible (or failed): what :func:`orchestrator.study.answer.settled_draws`
    counts against a settling time.
    """
    F = np.array([objectives_of(r) for r in records if r.get("terms")], dtype=float)
    F = F[np.all(F < 1e5, axis=1)] if F.size else F
    res = {"draws": len(records), "simulated": int(len(F)),
           "feasible": sum(bool(r.get("feasible")) for r in records),
           "settling_times": [draw_settling(r) for r in records]}
    for j, name in enumerate(("tip_peak", "tip_settling_time")):
        if len(F):
            col = F[:, j]
            res[name] = {"mean": float(np.mean(col)), "p5": float(np.percentile(col, 5)),
                         "p95": float(np.percentile(col, 95))}
        else:
            res[name] = {"mean": math.nan, "p5": math.nan, "p95": math.nan}
    return res


def _late(rec: dict, limit: float) -> bool:
    """Whether a draw's record is infeasible (or failed) or settles after ``limit`` [s]."""
    t = draw_settling(rec)
    return t is None or t > limit


class DesignDraws:
    """The robustness draws of front designs, run only as far as a question needs.

    For :func:`orchestrator.study.robust_answer.robust_answer`. :meth:`settles` asks whether a
    design settles by a time in every draw and stops at the first draw that does not: a
    design that fails costs one batch of draws, usually. The draws are tried in the order of
    how often each was the first to fail so far (ties in draw order), so the plant that
    breaks designs is tried first; which draws a question runs changes its cost, never its
    answer. Every draw's record is kept, so a design asked again (for another time) runs only
    the draws it has not run yet.

    Parameters
    ----------
    draws : int
        Draws per design.
    run : callable
        ``run(family, record, indices)`` -> the records of those draws of the design.
    batch : int
        Draws run together (one per Dask worker).
    """

    def __init__(self, draws: int, run, batch: int = 1):
        self.draws, self._run, self.batch = int(draws), run, max(1, int(batch))
        self._records: dict[str, dict[int, dict]] = {}
        self._first_late = [0] * self.draws
        self.runs = 0
        """Draws asked of ``run`` so far (each draw of each design once; ``run`` may read
        them from the evaluation log)."""

    def _fill(self, family, rec, indices) -> dict:
        got = self._records.setdefault(rec["key"], {})
        todo = [i for i in indices if i not in got]
        if todo:
            got.update(zip(todo, self._run(family, rec, todo), strict=True))
            self.runs += len(todo)
        return got

    def settles(self, family: str, rec: dict, limit: float) -> bool:
        """Whether ``rec`` of ``family`` is feasible and settled by ``limit`` in every draw."""
        got = self._records.setdefault(rec["key"], {})
        if any(_late(r, limit) for r in got.values()):
            return False
        order = sorted((i for i in range(self.draws) if i not in got),
                       key=lambda i: -self._first_late[i])
        for start in range(0, len(order), self.batch):
            chunk = order[start:start + self.batch]
            got = self._fill(family, rec, chunk)
            late = [i for i in chunk if _late(got[i], limit)]
            if late:
                for i in late:
                    self._first_late[i] += 1
                return False
        return True

    def summary(self, family: str, rec: dict) -> dict:
        """:func:`summary` of all the design's draws (running those not run yet)."""
        got = self._fill(family, rec, range(self.draws))
        return summary([got[i] for i in range(self.draws)])


def design_draws(spec, families: dict, client, log, draws: int, out,
                 should_stop=None) -> DesignDraws:
    """The :class:`DesignDraws` of a study's front designs (accurate master, seeded draws).

    ``draws`` random draws, then the corner plants of ``robustness.corners``
    (:func:`report_points`).

    A design's draws are those of its knee scenario
    (:func:`orchestrator.study.knees.knee_scenario`, not written): the same plants, master
    and evaluation path as the robustness table, so a design drawn there is in the log.

    Parameters
    ----------
    families : dict
        Family name -> Family.
    out : Path
        The study's knee directory (only named in the scenarios, nothing is written there).
    """
    from .knees import knee_scenario

    evaluators = {}

    def run(family: str, rec: dict, indices) -> list[dict]:
        if rec["key"] not in evaluators:
            fam = families[family]
            problem = robustness_problem(spec, fam, knee_scenario(spec, fam, rec, out))
            evaluators[rec["key"]] = (Evaluator(problem, client, log, should_stop=should_stop),
                                      report_points(spec, problem, draws))
        ev, points = evaluators[rec["key"]]
        return ev.records([points[i] for i in indices])

    batch = 1 if client is None else max(1, sum(client.nthreads().values()))
    return DesignDraws(draws + len(spec.robustness.get("corners") or []), run, batch)


def plot_robustness(results: dict, knees: dict, path) -> None:
    """``robustness.png``: each knee and its draws, 5-95 % ranges as bars.

    ``results`` may hold more designs than the knees; only the knees' are drawn.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=120)
    for i, (family, recs) in enumerate((f, results[f]) for f in knees if f in results):
        F = np.array([objectives_of(r) for r in recs if r.get("terms")], dtype=float)
        F = F[np.all(F < 1e5, axis=1)] if F.size else F
        color = f"C{i}"
        if len(F):
            ax.plot(F[:, 1], F[:, 0] * 1e3, ".", color=color, alpha=0.4, ms=4)
            s = summary(recs)
            ts, pk = s["tip_settling_time"], s["tip_peak"]
            ax.errorbar([ts["mean"]], [pk["mean"] * 1e3],
                        xerr=[[ts["mean"] - ts["p5"]], [ts["p95"] - ts["mean"]]],
                        yerr=[[(pk["mean"] - pk["p5"]) * 1e3], [(pk["p95"] - pk["mean"]) * 1e3]],
                        fmt="o", color=color, capsize=4, label=f"{family} (mean, 5-95 %)")
        p, t = objectives_of(knees[family]["record"])
        ax.plot([t], [p * 1e3], "*", color=color, ms=14, mec="k", mew=0.6)
    save_axes(fig, ax, path, "Knee designs under +/- spread draws of EI, rho and motor constants")
