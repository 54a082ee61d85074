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
from dataclasses import dataclass, field, replace

from ..design.problem import design_problem
from ..errors import Problem, ScenarioError
from ..fmu import build
from ..scenario import Scenario, parse_scenario

__all__ = ["TIP_PEAK", "TIP_SETTLING", "HUB_SETTLING", "RESIDUAL", "MODAL_PEAK", "TORQUE",
           "Family", "StudySpec", "study_spec", "family_raw", "fmu_resolver", "study_objective",
           "SEARCH_DEFAULTS", "ROBUSTNESS_DEFAULTS", "ACCURATE_DEFAULT", "COMPARISON_TIMES",
           "accurate_evaluation"]

TIP_PEAK, TIP_SETTLING = "tip_peak", "tip_settling_time"
"""The two objectives: peak tip deflection [m], 2 % settling time of the tip angle [s]."""
HUB_SETTLING, RESIDUAL = "hub_settling_time", "residual_vibration"
"""Reported: the joint angles' settling time [s]; the tip deflection after it [m]."""
MODAL_PEAK, TORQUE = "q1_peak", "peak_torque"
"""Reported when the section names them: peak |objectives.modal|, peak |objectives.torque|."""

SEARCH_DEFAULTS = {"method": "NSGA-II", "population": 16, "generations": 10, "seed": 1,
                   "restarts": 1, "convergence": {"tolerance": 0.005, "window": 3}}
ROBUSTNESS_DEFAULTS = {"draws": 0, "spread": 0.1, "seed": 1, "corners": [],
                       "parameters": ["beam.EI", "beam.rho", "drive.Kt", "drive.Ra",
                                      "drive.Kb", "drive.Im"]}
ACCURATE_DEFAULT = {"coupling": {"algorithm": "model-exchange",
                                 "model_exchange": {"method": "LSODA", "rtol": 1e-8,
                                                    "atol": 1e-10}}}
"""How front points, knees, seeds and draws are simulated again (``$.study.accurate``)."""
COMPARISON_TIMES = (2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0)
"""Settling times [s] at which the families are compared (``$.study.comparison``)."""


@dataclass(frozen=True)
class Family:
    """One design family: its name, spec and resolved design problems.

    Attributes
    ----------
    name : str
        Family name (file names in ``knees/``).
    spec : dict
        The family's entry of ``$.study.families``.
    problem : DesignProblem
        The family as a design problem (variables in search coordinates [0, 1]), each design
        simulated with the study's ``evaluation`` settings (the search).
    monotone : tuple of tuple of int
        Each a sequence of indices of variables searched as a non-increasing sequence (the
        knots of a free-form gear law; one sequence per drive).
    accurate : DesignProblem or None
        The same problem, each design simulated with the study's ``accurate`` settings (the
        front points and the knee before they are reported).
    contains : tuple of str
        The families whose designs this family's box also holds (``contains``, checked by
        name and box): its front must be at or below theirs.
    contains_at : dict
        For each family of ``contains``, the values its designs have of this family's
        variables that it does not vary (``{"shaping": {"drive.Np": 0.00845}}``: the 1:1
        drive's step-down ratio), so that its designs are designs of this family.
    robust : dict or None
        ``robust_settling`` with its seed filled in (``draws``, ``seed``, ``corners``, a
        list, empty when none is given): the family is
        searched for its latest settling over that many draws of the plant
        (:mod:`orchestrator.study.robust_search`); None for a nominal search.
    start_from : tuple of str
        Families earlier in the file whose re-simulated fronts make this family's first
        generation (:mod:`orchestrator.study.start_from`); empty for a random one.
    """

    name: str
    spec: dict
    problem: object
    monotone: tuple = ()
    accurate: object = None
    contains: tuple = ()
    contains_at: dict = field(default_factory=dict)
    robust: dict | None = None
    start_from: tuple = ()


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
    resolve_fmu : callable
        Built-in model name -> FMU file, resolved once per run (see :func:`fmu_resolver`).
    accurate : dict
        ``$.study.accurate`` with defaults: the ``coupling`` and ``step`` of the accurate
        simulations.
    reference : tuple of float
        The hypervolume's reference point (peak tip deflection [m], tip settling time [s]).
    comparison : tuple of float
        Settling times at which the families are compared [s].
    """

    scenario: Scenario
    families: tuple
    search: dict
    robustness: dict
    seed_cases: dict = field(default_factory=dict)
    resolve_fmu: object = None
    accurate: dict = field(default_factory=dict)
    reference: tuple = ()
    comparison: tuple = COMPARISON_TIMES


def fmu_resolver(scenario: Scenario):
    """``resolve_fmu`` for the study's scenarios: each built-in FMU resolved (built) once.

    The families, the seed's cases and the robustness draws are all parsed from the same
    file; resolving a model once keeps every one of them on the same FMU file (and sha256),
    even when the sources change while the study runs.
    """
    known = {inst.builtin: inst.fmu for inst in scenario.instances.values() if inst.builtin}

    def resolve(name: str, fmi: str = "2"):
        key = name if fmi == "2" else f"{name}@{fmi}"  # the FMI 3.0 build of the same model
        if key not in known:
            known[key] = (build.ensure_built(name) if fmi == "2" else
                          build.ensure_built(name, fmi=fmi))
        return known[key]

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
    """The objective terms every family records, in this order.

    The objectives ``tip_peak`` and ``tip_settling_time``; reported: ``hub_settling_time``,
    ``residual_vibration``, and ``q1_peak`` / ``peak_torque`` when the section names
    ``objectives.modal`` / ``objectives.torque``. Only ``tip_peak`` has weight (the objective
    of a record is its peak; NSGA-II reads both objectives).
    """
    obj = study["objectives"]
    joints, band = obj["joints"], obj.get("band", 0.02)
    terms = [{"type": "slew", "measure": m, "name": m, "joints": copy.deepcopy(joints),
              "band": band, "weight": 1.0 if m == TIP_PEAK else 0.0}
             for m in (TIP_PEAK, TIP_SETTLING, HUB_SETTLING, RESIDUAL)]
    if "modal" in obj:
        terms.append({"type": "peak", "name": MODAL_PEAK, "signal": obj["modal"], "weight": 0.0})
    if "torque" in obj:
        terms.append({"type": "peak", "name": TORQUE, "signal": obj["torque"], "weight": 0.0})
    return terms


def _objective_path(study: dict, index: int, rest: str) -> str:
    """Where ``rest`` of objective term ``index`` of :func:`study_objective` is in the file."""
    names = [None] * 4 + [k for k in ("modal", "torque") if k in study["objectives"]]
    key = names[index] if index < len(names) else None
    return "$.study.objectives" + (rest if key is None else f".{key}")


class _Paths:
    """Where a problem of a family's synthesised scenario lies in the study section."""

    def __init__(self, name: str, base_raw: dict, study: dict, fam: dict,
                 evaluation: str = "evaluation"):
        f = f"$.study.families.{name}"
        n_base = len(base_raw["connections"])
        n_common = len(study.get("constraints", []))
        self.rules = [
            (re.compile(r"^\$\.optimize\.variables(.*)$"), lambda m: f"{f}.variables{m[1]}"),
            (re.compile(r"^\$\.optimize\.objective\[(\d+)\](.*)$"),
             lambda m: _objective_path(study, int(m[1]), m[2])),
            (re.compile(r"^\$\.optimize\.constraints\[(\d+)\](.*)$"),
             lambda m: (f"$.study.constraints[{m[1]}]{m[2]}" if int(m[1]) < n_common else
                        f"{f}.constraints[{int(m[1]) - n_common}]{m[2]}")),
            (re.compile(r"^\$\.optimize\.regulator(\.([A-Za-z_]+).*)?$"),
             lambda m: (f"{f}.regulator{m[1]}" if m[2] in fam.get("regulator", {})
                        else f"$.study.regulator{m[1] or ''}")),
            (re.compile(r"^\$\.optimize\.evaluation(.*)$"),
             lambda m: f"$.study.{evaluation}{m[1]}"),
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


def accurate_evaluation(study: dict) -> dict:
    """The ``optimize.evaluation`` of the accurate simulations.

    ``$.study.accurate`` (by default :data:`ACCURATE_DEFAULT` on the scenario's step) with the
    search's stop (the same horizon).
    """
    acc = copy.deepcopy(study.get("accurate") or ACCURATE_DEFAULT)
    acc.setdefault("coupling", copy.deepcopy(ACCURATE_DEFAULT["coupling"]))
    stop = study.get("evaluation", {}).get("stop")
    return acc if stop is None else dict(acc, stop=stop)


def _family_problem(scenario: Scenario, name: str, fam: dict, study: dict, resolve,
                    accurate: bool = False):
    raw = family_raw(scenario.raw, fam)
    optimize = {"description": f"study family {name}",
                "variables": copy.deepcopy(fam["variables"]),
                "objective": study_objective(study),
                "constraints": copy.deepcopy(study.get("constraints", []))
                + copy.deepcopy(fam.get("constraints", [])),
                "algorithm": {"method": "differential_evolution"}}
    if "regulator" in study:
        optimize["regulator"] = {**copy.deepcopy(study["regulator"]),
                                 **copy.deepcopy(fam.get("regulator", {}))}
    elif "regulator" in fam:
        return None, [Problem(f"$.study.families.{name}.regulator",
                              "expected a study.regulator section for this family to change, "
                              "but found none")]
    if accurate:
        optimize["evaluation"] = accurate_evaluation(study)
    elif "evaluation" in study:
        optimize["evaluation"] = copy.deepcopy(study["evaluation"])
    raw["optimize"] = optimize
    paths = _Paths(name, scenario.raw, study, fam, "accurate" if accurate else "evaluation")
    try:
        family_scenario = parse_scenario(raw, scenario.source, resolve_fmu=resolve)
        return design_problem(family_scenario), []
    except ScenarioError as exc:
        return None, [Problem(paths(p.path), p.message) for p in exc.problems]


def _monotone(name: str, fam: dict, problem) -> tuple[tuple, list]:
    """The index sequences of ``monotone``: one list of names, or a list of such lists."""
    spec = fam.get("monotone", [])
    if not spec:
        return (), []
    nested = isinstance(spec[0], list)
    sequences = spec if nested else [spec]
    known = problem.names if problem is not None else [v["name"] for v in fam["variables"]]
    out, used, problems = [], set(), []
    for s, names in enumerate(sequences):
        seq = []
        for i, ref in enumerate(names):
            path = f"$.study.families.{name}.monotone" + (f"[{s}][{i}]" if nested else f"[{i}]")
            if not isinstance(ref, str) or ref not in known:
                problems.append(Problem(path, f"expected one of the family's design variables "
                                              f"({', '.join(known)}) but found {ref!r}"))
            elif known.index(ref) in used:
                problems.append(Problem(path, f"expected each variable once but found {ref!r} "
                                              f"again"))
            else:
                used.add(known.index(ref))
                seq.append(known.index(ref))
        out.append(tuple(seq))
    return tuple(out), problems


def _box_holds(outer, inner) -> bool:
    """True when the design variable ``outer``'s box holds every value ``inner``'s may take."""
    if inner.choices or outer.choices:
        return set(inner.choices) <= set(outer.choices) and bool(inner.choices)
    return outer.lower <= inner.lower and inner.upper <= outer.upper


def _box_text(variable) -> str:
    """A design variable's box as a message gives it: its choices, or ``[lower, upper]``."""
    if variable.choices:
        return str(list(variable.choices))
    return f"[{variable.lower:g}, {variable.upper:g}]"


def _lqr_design(problem) -> dict:
    """How a family designs its LQR gains, without the weights (the controller, the plant)."""
    if problem.regulator is None:
        return {}
    return {"plant": "unit_torque", **{k: v for k, v in problem.regulator.items()
                                       if k not in ("Q", "R")}}


def _with_contains(families: list, declared: list, problems: list) -> list:
    """The families with their ``contains`` checked: other families, boxes held by this one's.

    What can be checked without simulating is checked: each named family exists, designs its
    LQR gains in the same way (the same controller and design plant), each of its design
    variables is one of this family's with a box at least as wide (a categorical variable: at
    least its choices), and this family's box holds the value the other has of each variable
    that the other does not vary (shaping_ratio's step-down ratio: the 1:1 drive's, the FMU's
    start value, or the entry's ``at``, where the FMU reads its own value otherwise). Those
    values are the family's ``contains_at``.
    """
    by_name = {f.name: f for f in families}
    out = []
    for fam in families:
        entries = fam.spec.get("contains", [])
        names = [e if isinstance(e, str) else e["family"] for e in entries]
        mine = {v.name: v for v in fam.problem.variables}
        at = {}
        for i, (other, entry) in enumerate(zip(names, entries, strict=True)):
            path = f"$.study.families.{fam.name}.contains[{i}]"
            stated = {} if isinstance(entry, str) else entry["at"]
            if other in names[:i]:
                problems.append(Problem(path, f"expected each family once but found {other!r} "
                                              f"again"))
                continue
            inner = by_name.get(other)
            if other in declared and other != fam.name and inner is None:
                continue  # that family has problems of its own, reported at its place
            if other == fam.name or inner is None:
                known = [n for n in declared if n != fam.name]
                problems.append(Problem(path, f"expected another family of the study "
                                              f"({', '.join(known)}) but found {other!r}"))
                continue
            ours, theirs = _lqr_design(fam.problem), _lqr_design(inner.problem)
            for key in sorted(set(ours) | set(theirs)):
                if ours.get(key) != theirs.get(key):
                    problems.append(Problem(path, f"expected {other}'s LQR design ({key} "
                                                  f"{theirs.get(key)!r}) in {fam.name} but "
                                                  f"found {ours.get(key)!r} (the same weights "
                                                  f"give other gains)"))
            for v in inner.problem.variables:
                if v.name not in mine:
                    problems.append(Problem(path, f"expected {other}'s design variable "
                                                  f"{v.name} among {fam.name}'s but it is not "
                                                  f"(the box cannot hold {other}'s designs)"))
                elif not _box_holds(mine[v.name], v):
                    problems.append(Problem(path, f"expected {fam.name}'s box of {v.name} to "
                                                  f"hold {other}'s {_box_text(v)} but found "
                                                  f"{_box_text(mine[v.name])}"))
            at[other] = _fixed_values(fam, inner, stated, path, problems)
        # ``at`` holds each other family found, once, in the file's order
        out.append(replace(fam, contains=tuple(at), contains_at=at))
    return out


def _fixed_values(fam, inner, stated: dict, path: str, problems: list) -> dict:
    """``inner``'s values of the variables of ``fam`` that it does not vary, checked in the box.

    Each is the entry's ``at`` value, else ``inner``'s own (:meth:`DesignProblem.fixed_value`).
    """
    mine = {v.name: v for v in fam.problem.variables}
    theirs = {v.name for v in inner.problem.variables}
    for name in stated:
        if name not in mine or name in theirs:
            problems.append(Problem(f"{path}.at.{name}", f"expected a variable of {fam.name} "
                                                         f"that {inner.name} does not vary but "
                                                         f"found {name!r}"))
    fixed = {}
    for name, w in mine.items():
        if name in theirs:
            continue
        value = stated[name] if name in stated else inner.problem.fixed_value(name)
        if value is None:
            problems.append(Problem(path, f"expected a value of {name} in {inner.name} (a "
                                          f"parameter of its scenario or a start value of its "
                                          f"FMU, or the entry's \"at\") but found none"))
        elif not w.holds(value):
            where = ("" if name in stated else
                     " (give its value in \"at\" if the FMU reads this one as another)")
            problems.append(Problem(path, f"expected {fam.name}'s box of {name} to hold "
                                          f"{inner.name}'s {name} = {value:g} but found "
                                          f"{_box_text(w)}{where}"))
        else:
            fixed[name] = value
    return fixed


def _reference(study: dict, families, problems: list) -> tuple:
    """The hypervolume's reference point (peak, settling time).

    ``search.reference``, else the deflection bound (the tip_deflection constraint's fraction
    of the shortest beam) and the evaluation's horizon.
    """
    given = study.get("search", {}).get("reference")
    if given is not None:
        return float(given[TIP_PEAK]), float(given[TIP_SETTLING])
    if not families:
        return ()
    problem = families[0].problem
    bounds = [c["fraction"] * min(c["lengths"]) for c in problem.constraints
              if c["type"] == "tip_deflection"]
    if not bounds:
        problems.append(Problem("$.study.search", "expected a 'reference' (tip_peak, "
                                "tip_settling_time: the hypervolume's reference point) or a "
                                "tip_deflection constraint (whose bound is the default) but "
                                "found neither"))
        return ()
    horizon = problem.evaluation.stop - problem.evaluation.start
    return min(bounds), float(horizon)


def robustness_values(scenario: Scenario, refs) -> tuple[dict, list]:
    """The values of the robustness parameters ``refs`` ("instance.variable") in ``scenario``.

    Returns
    -------
    tuple
        ``(values, problems)``: reference -> value of each Real parameter named, and a
        :class:`~orchestrator.errors.Problem` at ``$.study.robustness.parameters[i]`` for each
        reference that names none.
    """
    from ..cosim.comparison import component_for

    values, problems = {}, []
    for i, ref in enumerate(refs):
        inst, _, var = str(ref).partition(".")
        try:
            comp = component_for(scenario, inst)
            value = comp.values[var]
            if comp.port(var).causality != "parameter" or comp.port(var).type != "Real":
                raise KeyError(var)
        except (KeyError, ValueError, TypeError):
            problems.append(Problem(f"$.study.robustness.parameters[{i}]",
                                    f"expected \"instance.variable\", a Real parameter of an "
                                    f"instance of the study's scenario, but found {ref!r}"))
            continue
        values[ref] = float(value)
    return values, problems


def _corners(given: list, robustness: dict, path: str, problems: list) -> list[dict]:
    """Corner plants ``given`` (at ``path``), each parameter checked to be one drawn."""
    corners = [dict(c) for c in given]
    for i, corner in enumerate(corners):
        for ref in corner:
            if ref not in robustness["parameters"]:
                problems.append(Problem(
                    f"{path}[{i}].{ref}",
                    f"expected one of study.robustness.parameters "
                    f"({', '.join(robustness['parameters'])}): a corner plant sets parameters "
                    f"at an end of the spread the draws are taken from, but found {ref!r}"))
    return corners


def _robust_settling(families: list, study: dict, robustness: dict, problems: list) -> list:
    """The families with their ``robust_settling`` resolved (its seed filled in, checked)."""
    out = []
    for fam in families:
        given = fam.spec.get("robust_settling")
        if given is not None:
            seed = int(given.get("seed", int(robustness["seed"]) + 1))
            if seed == int(robustness["seed"]):
                problems.append(Problem(
                    f"$.study.families.{fam.name}.robust_settling.seed",
                    f"expected a seed other than study.robustness.seed ({seed}): the report's "
                    f"draws check the designs this search finds, and with the same seed they "
                    f"would be the plants it was told"))
            corners = _corners(given.get("corners", []), robustness,
                               f"$.study.families.{fam.name}.robust_settling.corners", problems)
            fam = replace(fam, robust={"draws": int(given["draws"]), "seed": seed,
                                       "corners": corners})
        out.append(fam)
    return out


def _start_from(families: list, declared: list, problems: list) -> list:
    """The families with their ``start_from`` checked: each an earlier family, named once.

    An earlier family is searched first in a run, so its front is there when this family's
    first generation is made.
    """
    out = []
    for fam in families:
        names = list(fam.spec.get("start_from", []))
        before = declared[:declared.index(fam.name)]
        for i, other in enumerate(names):
            path = f"$.study.families.{fam.name}.start_from[{i}]"
            if other in names[:i]:
                problems.append(Problem(path, f"expected each family once but found {other!r} "
                                              f"again"))
            elif not before:
                problems.append(Problem(path, f"expected no start_from, since {fam.name} is "
                                              f"the first family and it is the first searched "
                                              f"(a start is the front of a family searched "
                                              f"before it), but found {other!r}"))
            elif other not in before:
                problems.append(Problem(path, f"expected one of the families before it "
                                              f"({', '.join(before)}), searched first so that "
                                              f"its front can start {fam.name}, but found "
                                              f"{other!r}"))
        out.append(replace(fam, start_from=tuple(dict.fromkeys(names))))
    return out


def study_spec(scenario: Scenario) -> StudySpec:
    """Check the scenario's ``study`` section against the FMUs and resolve every family.

    Every family is resolved twice: for the search (``$.study.evaluation``) and for the
    accurate simulations (``$.study.accurate``). A problem shared by the families (one of
    the study's objectives or constraints) is reported once.

    Raises
    ------
    ScenarioError
        Listing every problem, at JSON paths under ``$.study``.
    """
    study = scenario.raw.get("study")
    if not study:
        raise ScenarioError(scenario.source, [Problem(
            "$.study", "expected a 'study' section (the design families) but found none")])
    families, problems, earlier = [], [], set()
    resolve = fmu_resolver(scenario)
    for name, fam in study["families"].items():
        problem, found = _family_problem(scenario, name, fam, study, resolve)
        accurate, more = ((None, []) if problem is None else
                          _family_problem(scenario, name, fam, study, resolve, accurate=True))
        monotone, most = _monotone(name, fam, problem)
        found += more + most
        # A field shared by the families is checked in each; its messages may differ only in
        # what each family offers (shaping has a set-point instance, the others have not), and
        # the user has one field to fix: report it where it is first found.
        problems += [p for p in found if p.path not in earlier]
        earlier |= {p.path for p in found}
        if problem is not None and accurate is not None:
            families.append(Family(name, fam, problem, monotone, accurate))
    families = _with_contains(families, list(study["families"]), problems)
    families = _start_from(families, list(study["families"]), problems)
    reference = _reference(study, families, problems)
    problems += robustness_values(scenario, study.get("robustness", {}).get(
        "parameters", ROBUSTNESS_DEFAULTS["parameters"]))[1]
    if problems:
        raise ScenarioError(scenario.source, list(dict.fromkeys(problems)))
    search = dict(SEARCH_DEFAULTS, **study.get("search", {}))
    search["convergence"] = dict(SEARCH_DEFAULTS["convergence"], **search["convergence"])
    robustness = dict(ROBUSTNESS_DEFAULTS, **study.get("robustness", {}))
    robustness["corners"] = _corners(robustness["corners"], robustness,
                                     "$.study.robustness.corners", problems)
    families = _robust_settling(families, study, robustness, problems)
    if problems:
        raise ScenarioError(scenario.source, list(dict.fromkeys(problems)))
    cases = copy.deepcopy(scenario.raw.get("cases", {}))
    comparison = tuple(float(t) for t in study.get("comparison", {}).get(
        "settling_times", COMPARISON_TIMES))
    acc = accurate_evaluation(study)
    return StudySpec(scenario, tuple(families), search, robustness, cases, resolve, acc,
                     reference, comparison)

