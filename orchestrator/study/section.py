"""The ``study`` section of a scenario, checked and resolved into one design problem per family.

The JSON Schema (``scenario.schema.json``, ``$.study``) checks the shape when the scenario is
loaded. :func:`study_spec` then builds, for every family, the scenario of that family (the
file's instances and connections, plus the family's, with the family's parameters set) with an
``optimize`` section made of the study's objectives and constraints, and resolves it with
:func:`orchestrator.design.problem.design_problem`: each family is checked exactly like an
``optimize`` section (variables, bounds, signals, roles) and evaluated by the same path.
Problems are reported at their place in ``$.study``, all at once.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field

from ..design.problem import design_problem
from ..errors import Problem, ScenarioError
from ..fmu import build
from ..scenario import Scenario, parse_scenario

__all__ = ["PEAK", "SETTLING", "TORQUE", "Family", "StudySpec", "study_spec",
           "family_raw", "fmu_resolver", "study_objective", "SEARCH_DEFAULTS",
           "ROBUSTNESS_DEFAULTS"]

PEAK, SETTLING, TORQUE = "q1_peak", "settling_time", "peak_torque"
"""Names of the objective terms every family's problem records."""

SEARCH_DEFAULTS = {"method": "NSGA-II", "population": 16, "generations": 10, "seed": 1}
ROBUSTNESS_DEFAULTS = {"draws": 0, "spread": 0.1, "seed": 1,
                       "parameters": ["beam.EI", "beam.rho", "drive.Kt", "drive.Ra",
                                      "drive.Kb", "drive.Im"]}


@dataclass(frozen=True)
class Family:
    """One design family: its name, spec and resolved design problem.

    Attributes
    ----------
    name : str
        Family name (file names in ``knees/``).
    spec : dict
        The family's entry of ``$.study.families``.
    problem : DesignProblem
        The family as a design problem (variables in search coordinates [0, 1]).
    monotone : tuple of int
        Indices of the variables searched as a non-increasing sequence.
    """

    name: str
    spec: dict
    problem: object
    monotone: tuple = ()


@dataclass(frozen=True)
class StudySpec:
    """A checked study.

    Attributes
    ----------
    scenario : Scenario
        The scenario file as loaded.
    families : tuple of Family
        In the order of the file.
    search, robustness : dict
        The sections with defaults filled in.
    seed_cases : dict
        Case name -> parameters of the scenario's ``cases`` (the seed's designs, marked on
        the fronts).
    """

    scenario: Scenario
    families: tuple
    search: dict
    robustness: dict
    seed_cases: dict = field(default_factory=dict)
    resolve_fmu: object = None
    """Built-in model name -> FMU file, resolved once per run (see :func:`fmu_resolver`)."""


def fmu_resolver(scenario: Scenario):
    """``resolve_fmu`` for the study's scenarios: each built-in FMU resolved (built) once.

    The families, the seed's cases and the robustness draws are all parsed from the same
    file; resolving a model once keeps every one of them on the same FMU file (and sha256),
    even when the sources change while the study runs.
    """
    known = {inst.builtin: inst.fmu for inst in scenario.instances.values() if inst.builtin}

    def resolve(name: str):
        if name not in known:
            known[name] = build.ensure_built(name)
        return known[name]

    return resolve


def family_raw(base_raw: dict, fam: dict, parameters: dict | None = None) -> dict:
    """The scenario JSON of one family: base + its instances, connections and parameters.

    Parameters
    ----------
    base_raw : dict
        The scenario file's JSON.
    fam : dict
        The family's entry of ``$.study.families`` (an empty dict for the base scenario).
    parameters : dict, optional
        More ``"instance.variable" -> value`` to set (a design), after the family's.

    Returns
    -------
    dict
        Without ``study``, ``optimize`` and ``cases``.
    """
    raw = copy.deepcopy(base_raw)
    for key in ("study", "optimize", "cases"):
        raw.pop(key, None)
    raw["instances"].update(copy.deepcopy(fam.get("instances", {})))
    raw["connections"] = list(raw["connections"]) + copy.deepcopy(fam.get("connections", []))
    for ref, value in {**fam.get("parameters", {}), **(parameters or {})}.items():
        inst, _, var = ref.partition(".")
        if inst in raw["instances"]:
            raw["instances"][inst].setdefault("parameters", {})[var] = value
    return raw


def study_objective(study: dict) -> list[dict]:
    """The objective terms every family records: peak, settling time, peak torque."""
    obj = study["objectives"]
    settle = obj["settling"]
    terms = [{"type": "peak", "name": PEAK, "signal": obj["peak"], "weight": 1.0},
             {"type": "settling_time", "name": SETTLING, "signal": settle["signal"],
              "target": settle["target"], "band": settle.get("band", 0.02), "weight": 0.0}]
    if "torque" in obj:
        terms.append({"type": "peak", "name": TORQUE, "signal": obj["torque"], "weight": 0.0})
    return terms


class _Paths:
    """Where a problem of a family's synthesised scenario lies in the study section."""

    def __init__(self, name: str, base_raw: dict, study: dict, fam: dict):
        f = f"$.study.families.{name}"
        n_base = len(base_raw["connections"])
        n_common = len(study.get("constraints", []))
        self.rules = [
            (re.compile(r"^\$\.optimize\.variables(.*)$"), lambda m: f"{f}.variables{m[1]}"),
            (re.compile(r"^\$\.optimize\.objective\[0\](.*)$"),
             lambda m: f"$.study.objectives.peak{m[1]}"),
            (re.compile(r"^\$\.optimize\.objective\[1\](.*)$"),
             lambda m: f"$.study.objectives.settling{m[1]}"),
            (re.compile(r"^\$\.optimize\.objective\[2\](.*)$"),
             lambda m: f"$.study.objectives.torque{m[1]}"),
            (re.compile(r"^\$\.optimize\.constraints\[(\d+)\](.*)$"),
             lambda m: (f"$.study.constraints[{m[1]}]{m[2]}" if int(m[1]) < n_common else
                        f"{f}.constraints[{int(m[1]) - n_common}]{m[2]}")),
            (re.compile(r"^\$\.optimize\.(regulator|evaluation)(.*)$"),
             lambda m: f"$.study.{m[1]}{m[2]}"),
            (re.compile(r"^\$\.connections\[(\d+)\](.*)$"),
             lambda m: (m[0] if int(m[1]) < n_base else
                        f"{f}.connections[{int(m[1]) - n_base}]{m[2]}")),
            (re.compile(r"^\$\.instances\.([^.\[]+)\.parameters\.(.+)$"),
             lambda m: (f"{f}.parameters.{m[1]}.{m[2]}"
                        if f"{m[1]}.{m[2]}" in fam.get("parameters", {}) else m[0])),
            (re.compile(r"^\$\.instances\.([^.\[]+)(.*)$"),
             lambda m: (f"{f}.instances.{m[1]}{m[2]}" if m[1] in fam.get("instances", {})
                        else m[0])),
            (re.compile(r"^\$\.optimize(.*)$"), lambda m: f"{f}{m[1]}"),
        ]

    def __call__(self, path: str) -> str:
        for pattern, moved in self.rules:
            m = pattern.match(path)
            if m:
                return moved(m)
        return path


def _family_problem(scenario: Scenario, name: str, fam: dict, study: dict, resolve):
    raw = family_raw(scenario.raw, fam)
    optimize = {"description": f"study family {name}",
                "variables": copy.deepcopy(fam["variables"]),
                "objective": study_objective(study),
                "constraints": copy.deepcopy(study.get("constraints", []))
                + copy.deepcopy(fam.get("constraints", [])),
                "algorithm": {"method": "differential_evolution"}}
    for key in ("regulator", "evaluation"):
        if key in study:
            optimize[key] = copy.deepcopy(study[key])
    raw["optimize"] = optimize
    paths = _Paths(name, scenario.raw, study, fam)
    try:
        family_scenario = parse_scenario(raw, scenario.source, resolve_fmu=resolve)
        return design_problem(family_scenario), []
    except ScenarioError as exc:
        return None, [Problem(paths(p.path), p.message) for p in exc.problems]


def _monotone(name: str, fam: dict, problem) -> tuple[tuple, list]:
    names = fam.get("monotone", [])
    if not names:
        return (), []
    known = problem.names if problem is not None else [v["name"] for v in fam["variables"]]
    out, problems = [], []
    for i, ref in enumerate(names):
        if ref not in known:
            problems.append(Problem(f"$.study.families.{name}.monotone[{i}]",
                                    f"expected one of the family's design variables "
                                    f"({', '.join(known)}) but found {ref!r}"))
        elif known.index(ref) in out:
            problems.append(Problem(f"$.study.families.{name}.monotone[{i}]",
                                    f"expected each variable once but found {ref!r} again"))
        else:
            out.append(known.index(ref))
    return tuple(out), problems


def study_spec(scenario: Scenario) -> StudySpec:
    """Check the scenario's ``study`` section against the FMUs and resolve every family.

    Raises
    ------
    ScenarioError
        Listing every problem, at JSON paths under ``$.study``.
    """
    study = scenario.raw.get("study")
    if not study:
        raise ScenarioError(scenario.source, [Problem(
            "$.study", "expected a 'study' section (the design families) but found none")])
    families, problems = [], []
    resolve = fmu_resolver(scenario)
    for name, fam in study["families"].items():
        problem, found = _family_problem(scenario, name, fam, study, resolve)
        problems += found
        monotone, found = _monotone(name, fam, problem)
        problems += found
        if problem is not None:
            families.append(Family(name, fam, problem, monotone))
    if problems:
        raise ScenarioError(scenario.source, problems)
    search = dict(SEARCH_DEFAULTS, **study.get("search", {}))
    robustness = dict(ROBUSTNESS_DEFAULTS, **study.get("robustness", {}))
    cases = copy.deepcopy(scenario.raw.get("cases", {}))
    return StudySpec(scenario, tuple(families), search, robustness, cases, resolve)
