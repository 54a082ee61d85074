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
from ..errors import Problem, ScenarioError
from ..scenario import parse_scenario
from .search import objectives_of
from .section import study_objective

__all__ = ["robustness_problem", "run_robustness", "summary", "plot_robustness"]


def robustness_problem(spec, family, knee_raw: dict):
    """The design problem whose search coordinates are the draws around ``knee_raw``.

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
    values, problems = {}, []
    for i, ref in enumerate(rob["parameters"]):
        inst, _, var = ref.partition(".")
        try:
            comp = component_for(nominal_sc, inst)
            value = comp.values[var]
            if comp.port(var).causality != "parameter" or comp.port(var).type != "Real":
                raise KeyError(var)
        except (KeyError, ValueError, TypeError):
            problems.append(Problem(f"$.study.robustness.parameters[{i}]",
                                    f"expected \"instance.variable\", a Real parameter of an "
                                    f"instance of the study's scenario, but found {ref!r}"))
            continue
        if value != 0:
            values[ref] = float(value)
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
        "constraints": copy.deepcopy(list(family.problem.constraints)),
        "algorithm": {"method": "differential_evolution"}}
    for c in raw["optimize"]["constraints"]:
        c.pop("name", None)
    if "evaluation" in study:
        raw["optimize"]["evaluation"] = copy.deepcopy(study["evaluation"])
    return design_problem(parse_scenario(raw, spec.scenario.source,
                                         resolve_fmu=spec.resolve_fmu))


def run_robustness(spec, knees: dict, client, log, draws: int, progress: bool = True) -> dict:
    """Simulate every knee under ``draws`` seeded draws; family -> list of records."""
    from tqdm import tqdm

    out = {}
    rng = np.random.default_rng(int(spec.robustness["seed"]))
    for family in spec.families:
        knee = knees.get(family.name)
        if knee is None:
            continue
        problem = robustness_problem(spec, family, knee["raw"])
        points = rng.uniform(0.0, 1.0, size=(draws, len(problem.variables)))
        ev = Evaluator(problem, client, log)
        ev.progress = (tqdm(total=draws, desc=f"robustness {family.name}", unit="eval")
                       if progress else None)
        try:
            out[family.name] = ev.records(list(points))
        finally:
            if ev.progress is not None:
                ev.progress.close()
    return out


def summary(records) -> dict:
    """Mean and 5-95 % range of peak and settling time, and the feasible fraction."""
    F = np.array([objectives_of(r) for r in records if r.get("terms")], dtype=float)
    F = F[np.all(F < 1e5, axis=1)] if F.size else F
    res = {"draws": len(records), "simulated": int(len(F)),
           "feasible": sum(bool(r.get("feasible")) for r in records)}
    for j, name in enumerate(("q1_peak", "settling_time")):
        if len(F):
            col = F[:, j]
            res[name] = {"mean": float(np.mean(col)), "p5": float(np.percentile(col, 5)),
                         "p95": float(np.percentile(col, 95))}
        else:
            res[name] = {"mean": math.nan, "p5": math.nan, "p95": math.nan}
    return res


def plot_robustness(results: dict, knees: dict, path) -> None:
    """``robustness.png``: each knee and its draws, 5-95 % ranges as bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=120)
    for i, (family, recs) in enumerate(results.items()):
        F = np.array([objectives_of(r) for r in recs if r.get("terms")], dtype=float)
        F = F[np.all(F < 1e5, axis=1)] if F.size else F
        color = f"C{i}"
        if len(F):
            ax.plot(F[:, 1], F[:, 0] * 1e3, ".", color=color, alpha=0.4, ms=4)
            s = summary(recs)
            ax.errorbar([s["settling_time"]["mean"]], [s["q1_peak"]["mean"] * 1e3],
                        xerr=[[s["settling_time"]["mean"] - s["settling_time"]["p5"]],
                              [s["settling_time"]["p95"] - s["settling_time"]["mean"]]],
                        yerr=[[(s["q1_peak"]["mean"] - s["q1_peak"]["p5"]) * 1e3],
                              [(s["q1_peak"]["p95"] - s["q1_peak"]["mean"]) * 1e3]],
                        fmt="o", color=color, capsize=4, label=f"{family} (mean, 5-95 %)")
        p, t = objectives_of(knees[family]["record"])
        ax.plot([t], [p * 1e3], "*", color=color, ms=14, mec="k", mew=0.6)
    ax.set_xlabel("2 % settling time [s]")
    ax.set_ylabel("peak |q[1]| [mm]")
    ax.set_title("Knee designs under +/- spread draws of EI, rho and motor constants")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
