"""The ``optimize`` section of a scenario, checked and resolved into a :class:`DesignProblem`.

The JSON Schema (``scenario.schema.json``, ``$.optimize``) checks the shape when the scenario is
loaded; :func:`design_problem` adds what needs the FMUs and the rest of the file: every design
variable is a Real parameter of an instance (or an LQR weight), bounds are ordered and hold the
start, signals are outputs, instants lie on the communication grid, constraint roles exist.
Every problem is reported at once, as :class:`~orchestrator.scenario.ScenarioError` with JSON
paths, like the rest of the scenario.
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass, field

import numpy as np

from slewgear.regulator import design_drive_gain, design_gain

from ..cosim.comparison import component_for
from ..errors import FmuDescriptionError, Problem, RegulatorDesignError, ScenarioError
from ..fmu import build
from ..fmu.description import read_description
from ..scenario import Scenario, parse_scenario
from ..scenario.messages import number_text
from ..scenario.variables import lookup_variable

__all__ = ["DesignVariable", "DesignProblem", "design_problem", "resolved_raw",
           "constraint_names",
           "LQR_INSTANCE"]

LQR_INSTANCE = "lqr"
"""Pseudo-instance of the LQR weights (``lqr.Q[i]``, ``lqr.R[i]``, 1-based diagonal index)."""

_LQR_NAME = re.compile(r"^(Q|R)\[([1-9][0-9]*)\]$")
_GRID_TOL = 1e-9


@dataclass(frozen=True)
class DesignVariable:
    """One design variable.

    Attributes
    ----------
    name : str
        ``"instance.variable"`` or ``"lqr.Q[i]"`` / ``"lqr.R[i]"``.
    lower, upper, start : float
        Bounds and start value, in the variable's own unit.
    scale : {"linear", "log"}
        The optimiser searches ``value`` or ``log10(value)``, normalised to [0, 1] over the
        bounds so that every variable has the same scale (the gains of the seed span five
        orders of magnitude).
    choices : tuple of int
        A categorical variable (an Integer parameter): its values, each owning an equal
        slice of [0, 1] in the search coordinate; ``lower`` and ``upper`` are the first and
        last choice. Empty for a continuous variable.
    """

    name: str
    lower: float
    upper: float
    start: float
    scale: str = "linear"
    choices: tuple = ()

    def _ends(self):
        if self.scale == "log":
            return math.log10(self.lower), math.log10(self.upper)
        return self.lower, self.upper

    def to_search(self, value) -> float:
        """Value -> search coordinate: 0 at ``lower``, 1 at ``upper``.

        Linear in the value, or in its log10 for ``scale == "log"``.
        """
        if self.choices:
            return (self.choices.index(value) + 0.5) / len(self.choices)
        a, b = self._ends()
        v = math.log10(value) if self.scale == "log" else float(value)
        return (v - a) / (b - a)

    def from_search(self, u) -> float:
        """Search coordinate -> value (the bounds exactly at 0 and 1; a choice's slice)."""
        u = float(u)
        if self.choices:
            n = len(self.choices)
            return self.choices[min(max(int(u * n), 0), n - 1)]
        if u == 0.0:
            return self.lower
        if u == 1.0:
            return self.upper
        a, b = self._ends()
        v = a + u * (b - a)
        return float(10.0 ** v) if self.scale == "log" else float(v)

    @property
    def search_bounds(self) -> tuple[float, float]:
        """Bounds in the search coordinate: ``(0, 1)``."""
        return 0.0, 1.0

    def holds(self, value) -> bool:
        """Whether ``value`` is one of the choices, or lies within the bounds."""
        if self.choices:
            return value in self.choices
        return self.lower <= value <= self.upper


@dataclass(frozen=True)
class DesignProblem:
    """A checked integrated-design problem.

    Attributes
    ----------
    scenario : Scenario
        The scenario as loaded (its experiment and coupling are those of the final report).
    evaluation : Scenario
        The scenario each design is simulated with: the ``optimize.evaluation`` stop, step and
        coupling, recording every signal the objective and constraints read.
    variables : tuple of DesignVariable
        In the order of the file.
    objective : tuple of dict
        Objective terms (schema defaults filled in), each with a unique ``name``.
    constraints : tuple of dict
        Constraints (defaults filled in), each with a unique ``name``.
    regulator : dict or None
        ``{"controller", "Q", "R", "plant"}`` when the regulator is parameterised by LQR
        weights; ``plant`` is ``"unit_torque"`` (the seed's) or ``"drive"``, which may name the
        joint ``angle`` at which the gear ratios are held (the start angle, 0, when absent).
    method : str
        ``"SLSQP"``, ``"trust-constr"`` or ``"differential_evolution"``.
    options : dict
        Passed to scipy.
    fd_step : float
        Forward-difference step relative to each variable's search range.
    seed : int
        Seed of the stochastic methods.
    max_evaluations : int or None
        Budget of evaluations.
    fmu_files : dict
        Built-in model name -> FMU file, as resolved here (workers use it).
    """

    scenario: Scenario
    evaluation: Scenario
    variables: tuple
    objective: tuple
    constraints: tuple
    regulator: dict | None
    method: str
    options: dict
    fd_step: float
    seed: int
    max_evaluations: int | None
    fmu_files: dict = field(default_factory=dict)
    _component_cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def names(self) -> list[str]:
        """Design variable names."""
        return [v.name for v in self.variables]

    def x0(self) -> np.ndarray:
        """Start point in search coordinates."""
        return np.array([v.to_search(v.start) for v in self.variables], dtype=float)

    def bounds(self) -> list[tuple[float, float]]:
        """Bounds in search coordinates."""
        return [v.search_bounds for v in self.variables]

    def design(self, x) -> dict[str, float]:
        """Search point -> ``{name: value}``."""
        return {v.name: v.from_search(xi) for v, xi in zip(self.variables, x, strict=True)}

    def parameters(self, design: dict) -> dict[str, float]:
        """Design values -> the FMU parameters to set, ``{"instance.variable": value}``.

        With a ``regulator`` section the LQR weights become the controller gains
        ``G[i,k]``: LQR on the beam's linearised unit-torque plant (``plant`` ``"unit_torque"``,
        the seed's), or on the beam driven through the reference's drives at the design's
        motor and gear parameters (``"drive"``), :mod:`slewgear.regulator`.

        Raises
        ------
        RegulatorDesignError
            If the LQR design fails for this design's weights.
        """
        params = {k: v for k, v in design.items() if not k.startswith(LQR_INSTANCE + ".")}
        if self.regulator is not None:

            Q = np.array(self.regulator["Q"], dtype=float)
            R = np.array(self.regulator["R"], dtype=float)
            for name, value in design.items():
                m = _LQR_NAME.match(name.partition(".")[2]) if name.startswith("lqr.") else None
                if m:
                    (Q if m.group(1) == "Q" else R)[int(m.group(2)) - 1] = value
            structure = self._structure(params)
            plant = self.regulator.get("plant", "unit_torque")
            ctrl = self.regulator["controller"]
            try:
                if plant == "drive":
                    drives = self._drives(params)
                    G = design_drive_gain(structure, [d.gear for d in drives], np.diag(Q),
                                          np.diag(R), motors=[d.motor for d in drives],
                                          angle=float(self.regulator.get("angle", 0.0))).G
                else:
                    G = design_gain(structure, np.diag(Q), np.diag(R)).G
            except (ValueError, np.linalg.LinAlgError) as exc:
                raise RegulatorDesignError(
                    f"the LQR design of {ctrl}'s gains failed on the {plant} plant with "
                    f"Q = diag({', '.join(f'{q:.6g}' for q in Q)}), R = diag("
                    f"{', '.join(f'{r:.6g}' for r in R)}): {exc}") from None
            for i in range(G.shape[0]):
                for k in range(G.shape[1]):
                    params[f"{ctrl}.G[{i + 1},{k + 1}]"] = float(G[i, k])
        return params

    def fixed_value(self, name: str):
        """The value the undesigned variable ``name`` has in every design of this problem.

        An LQR weight ``lqr.Q[i]`` / ``lqr.R[i]``: the ``regulator`` section's; an FMU
        variable ``instance.variable``: the scenario's parameter, else the FMU's declared
        start value.

        Returns
        -------
        float or int or None
            None when the problem has no such variable or it declares no start value.
        """
        inst, _, var = name.partition(".")
        if inst == LQR_INSTANCE:
            m = _LQR_NAME.match(var)
            if self.regulator is None or m is None:
                return None
            weights = self.regulator[m.group(1)]
            i = int(m.group(2)) - 1
            return float(weights[i]) if i < len(weights) else None
        instance = self.evaluation.instances.get(inst)
        if instance is None:
            return None
        if var in instance.parameters:
            return instance.parameters[var]
        info = read_description(instance.fmu).variables.get(var)
        return None if info is None else info.start

    def gears(self, design: dict) -> dict:
        """The gear law of each drive of the reference at ``design``: instance -> GearLaw.

        Built by the drive's own component (:func:`slewgear.gears.gear_from_parameters`), so
        a design's law is the one its MotorGear FMU simulates.

        Raises
        ------
        slewgear.params.ParameterError
            When the design's gear parameters give no law (naming the parameter).
        """
        params = {k: v for k, v in design.items() if not k.startswith(LQR_INSTANCE + ".")}
        return {d: self._component(d, params, keep_variants=False).gear
                for d in self.scenario.reference["drives"]}

    def _drives(self, params):
        """The reference's drive components at the design's parameters."""
        return [self._component(d, params, keep_variants=False)
                for d in self.scenario.reference["drives"]]

    def _structure(self, params):
        """The reference beam's structure at the design's parameters."""
        return self._component(self.scenario.reference["beam"], params).structure

    def _component(self, name, params, keep_variants: bool = True):
        """The built-in instance ``name``'s component with the design's parameters of it.

        Built once without design parameters of its own; with them, kept per value when
        ``keep_variants`` (the beam: a family rarely varies it), else built each time (a gear
        family's drives: every design has its own, and keeping them would grow without end).
        """
        own = {k: v for k, v in params.items() if k.startswith(name + ".")}
        key = (name, *sorted(own.items()))
        if key in self._component_cache:
            return self._component_cache[key]
        comp = component_for(self.scenario.with_parameters(own) if own else self.scenario, name)
        if keep_variants or not own:
            self._component_cache[key] = comp
        return comp

    def constraint_names(self) -> list[str]:
        """Names of the scalar constraint functions (feasible when >= 0), in order."""
        return constraint_names(self.constraints)


def constraint_names(constraints) -> list[str]:
    """Scalar constraint names of a constraint list, in order.

    ``signal_bounds`` gives ``<name>.lower`` and/or ``<name>.upper``, every other constraint
    its ``name``. The problem and the workers both use this one list.
    """
    out = []
    for c in constraints:
        if c["type"] == "signal_bounds":
            out += [f"{c['name']}.{side}" for side in ("lower", "upper") if side in c]
        else:
            out.append(c["name"])
    return out


_OBJECTIVE_DEFAULTS = {"weight": 1.0, "scale": 1.0, "band": 0.02}
_BEAM_MODELS = ("FlexBeam", "ArticulatedBeam")
_CONSTRAINT_DEFAULTS = {"convex": {"margin": 0.0}, "stable": {"margin": 0.0, "angles": 9},
                        "settling_time": {"band": 0.02}}


def fmu_key(model: str, fmi: str = "2") -> str:
    """The key of a built-in model's FMU file in ``fmu_files``: ``MotorGear``, ``MotorGear@3``."""
    return model if fmi == "2" else f"{model}@{fmi}"


def key_model(key: str) -> str:
    """The built-in model of an ``fmu_files`` key (:func:`fmu_key`)."""
    return key.split("@", 1)[0]


def files_resolver(fmu_files: dict, fallback=None):
    """A ``resolve_fmu(model, fmi="2")`` that answers from ``fmu_files``.

    Parameters
    ----------
    fmu_files : dict
        :func:`fmu_key` -> FMU file (what :func:`resolved_raw` returns).
    fallback : callable, optional
        ``fallback(model, fmi=...)`` for a key ``fmu_files`` lacks (the client's
        :func:`orchestrator.fmu.build.ensure_built`); its answer is added to ``fmu_files``.
        Without one a missing key is a :class:`KeyError` (workers never build FMUs).
    """
    def resolve(model, fmi="2"):
        key = fmu_key(model, fmi)
        if key not in fmu_files and fallback is not None:
            fmu_files[key] = str(fallback(model, fmi=fmi))
        return fmu_files[key]
    return resolve


def resolved_raw(scenario: Scenario) -> tuple[dict, dict]:
    """The scenario's JSON without ``optimize``, for a process that must not build FMUs.

    Returns
    -------
    raw : dict
        The JSON; FMU paths made absolute, built-in model names kept (so the physics roles
        of the reference stay known).
    fmu_files : dict
        :func:`fmu_key` (built-in model and the FMI version this scenario runs it in) -> the
        FMU file this process resolved; workers pass ``files_resolver(fmu_files)`` as
        ``resolve_fmu`` and never build FMUs themselves.
    """
    raw = copy.deepcopy(scenario.raw)
    raw.pop("optimize", None)
    fmi = "3" if scenario.coupling.algorithm == "model-exchange" else "2"
    fmus = {}
    for name, inst in scenario.instances.items():
        if inst.builtin is None:
            raw["instances"][name]["fmu"] = str(inst.fmu)
        else:
            fmus[fmu_key(inst.builtin, fmi)] = str(inst.fmu)
    return raw, fmus


def design_problem(scenario: Scenario) -> DesignProblem:
    """Check the scenario's ``optimize`` section against the FMUs and resolve it.

    Parameters
    ----------
    scenario : Scenario
        A loaded scenario with an ``optimize`` section.

    Returns
    -------
    DesignProblem

    Raises
    ------
    ScenarioError
        Listing every problem, at JSON paths under ``$.optimize``.
    """
    if not scenario.optimize:
        raise ScenarioError(scenario.source, [Problem(
            "$.optimize", "expected an 'optimize' section (the design problem) but found none")])
    return _OptimizeSection(scenario).resolve()


# Where a problem of the evaluation scenario lies in the file: the evaluation scenario's
# coupling, step and stop come from $.optimize.evaluation (longest prefix first).
_EVALUATION_PATHS = (("$.experiment.step", "$.optimize.evaluation.step"),
                     ("$.experiment.stop", "$.optimize.evaluation.stop"),
                     ("$.coupling", "$.optimize.evaluation.coupling"))


def _evaluation_path(path: str) -> str:
    for prefix, moved in _EVALUATION_PATHS:
        if path == prefix or path.startswith(prefix + ".") or path.startswith(prefix + "["):
            return moved + path[len(prefix):]
    return path


class _OptimizeSection:
    """Reads ``$.optimize`` section by section, collecting every problem."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.spec = scenario.optimize
        self.problems: list[Problem] = []
        self.names = list(scenario.instances)
        self.models = {}
        for name, inst in scenario.instances.items():
            try:
                self.models[name] = read_description(inst.fmu)
            except FmuDescriptionError:  # the loader has already reported unreadable FMUs
                pass
        self.regulator = self.spec.get("regulator")
        self.evaluation_spec = self.spec.get("evaluation", {})
        self.step = float(self.evaluation_spec.get("step", scenario.coupling.step))
        self.t0 = float(scenario.start)
        self.signals: list[str] = []   # every output the objective and constraints read
        self.instants = [self.t0]      # every instant they read
        self.needs_end = False         # a constraint over the whole run
        self.taken: set[str] = set()   # term and constraint names

    # -- helpers ---------------------------------------------------------------------------------
    def add(self, path: str, message: str) -> None:
        self.problems.append(Problem("$.optimize" + path, message))

    def on_grid(self, path: str, t: float) -> bool:
        k = (t - self.t0) / self.step
        if t <= self.t0 or abs(k - round(k)) > _GRID_TOL * max(1.0, k):
            self.add(path, f"expected an instant after start = {number_text(self.t0)} s on the "
                           f"communication grid (step {number_text(self.step)} s) but found "
                           f"{number_text(t)}")
            return False
        return True

    def instant(self, path: str, t: float) -> None:
        if self.on_grid(path, t):
            self.instants.append(t)

    def signal(self, path: str, ref: str) -> None:
        inst, _, var = ref.partition(".")
        if inst not in self.names:
            self.add(path, f"unknown instance: expected one of {', '.join(self.names)} but "
                           f"found {inst!r}")
            return
        if inst in self.models:
            _, msg = lookup_variable(self.models[inst], inst, var, "output")
            if msg:
                self.add(path, msg)
                return
        if ref not in self.signals:
            self.signals.append(ref)

    def unique(self, base: str, index: int) -> str:
        name = base if base not in self.taken else f"{base}_{index}"
        self.taken.add(name)
        return name

    # -- sections --------------------------------------------------------------------------------
    def check_regulator(self) -> None:
        reg = self.regulator
        if reg is None:
            return
        if reg["controller"] not in self.names:
            self.add(".regulator.controller", f"unknown instance: expected one of "
                                              f"{', '.join(self.names)} but found "
                                              f"{reg['controller']!r}")
        if not self.scenario.reference:
            self.add(".regulator", "expected the scenario's 'reference' section (which "
                                   "instance is the beam) to design LQR gains, but found none")
        if "angle" in reg and reg.get("plant", "unit_torque") != "drive":
            self.add(".regulator.angle", "expected 'plant': 'drive' with an angle (the angle "
                                         "holds the drives' gear ratio; the unit-torque plant "
                                         "has no drive) but found the unit_torque plant")

    def variables(self) -> list[DesignVariable]:
        out, seen = [], {}
        for i, v in enumerate(self.spec["variables"]):
            path = f".variables[{i}]"
            name = v["name"]
            if name in seen:
                self.add(path + ".name", f"expected each design variable once but found "
                                         f"{name!r} again (first at "
                                         f"$.optimize.variables[{seen[name]}])")
                continue
            seen[name] = i
            if "choices" in v:
                out += self.categorical(path, v)
                continue
            if name.partition(".")[0] == LQR_INSTANCE:
                start = self.lqr_weight_start(path, v)
            else:
                start = self.parameter_start(path, v)
            if start is not None and self.bounds_hold(path, v, start):
                out.append(DesignVariable(name, float(v["lower"]), float(v["upper"]),
                                          float(start), v.get("scale", "linear")))
        return out

    def categorical(self, path: str, v: dict) -> list[DesignVariable]:
        """A variable with ``choices``: an Integer parameter, searched by its choices."""
        name, choices = v["name"], [int(c) for c in v["choices"]]
        method = self.spec.get("algorithm", {}).get("method", "SLSQP")
        if method != "differential_evolution":
            self.add(path + ".choices", f"expected algorithm.method 'differential_evolution' "
                                        f"(or a study) for a categorical variable, which has no "
                                        f"gradient, but found {method!r}")
            return []
        inst, dot, var = name.partition(".")
        if not dot or inst not in self.names:
            self.add(path + ".name", f"expected \"instance.variable\" with an instance of "
                                     f"{', '.join(self.names)} but found {name!r}")
            return []
        if inst in self.models:
            mv, msg = lookup_variable(self.models[inst], inst, var, "settable")
            if msg:
                self.add(path + ".name", msg)
                return []
            if mv.causality != "parameter" or mv.type != "Integer":
                self.add(path + ".name", f"expected an Integer parameter for a variable with "
                                         f"choices but found {name!r}, a {mv.type} "
                                         f"{mv.causality}")
                return []
            for j, c in enumerate(choices):
                if (mv.min is not None and c < mv.min) or (mv.max is not None and c > mv.max):
                    self.add(f"{path}.choices[{j}]", f"expected a value in the FMU's range of "
                                                     f"{name} [{number_text(mv.min)}, "
                                                     f"{number_text(mv.max)}] but found {c}")
                    return []
        start = v.get("start", self.scenario.instances[inst].parameters.get(var, choices[0]))
        if start not in choices:
            self.add(path + ".start", f"expected one of the choices "
                                      f"{', '.join(map(str, choices))} but found "
                                      f"{number_text(start)}")
            return []
        return [DesignVariable(name, float(min(choices)), float(max(choices)), int(start),
                               choices=tuple(choices))]

    def lqr_weight_start(self, path: str, v: dict):
        """The start of an LQR weight ``lqr.Q[i]`` / ``lqr.R[i]``, or None (a problem)."""
        name, reg = v["name"], self.regulator
        m = _LQR_NAME.match(name.partition(".")[2])
        if reg is None:
            self.add(path + ".name", f"expected an 'optimize.regulator' section for the LQR "
                                     f"weight {name!r} but found none")
            return None
        if not m:
            self.add(path + ".name", f"expected lqr.Q[i] or lqr.R[i] (1-based diagonal index) "
                                     f"but found {name!r}")
            return None
        size = len(reg[m.group(1)])
        if int(m.group(2)) > size:
            self.add(path + ".name", f"expected an index in 1..{size} (the length of "
                                     f"regulator.{m.group(1)}) but found {name!r}")
            return None
        start = v.get("start")
        return reg[m.group(1)][int(m.group(2)) - 1] if start is None else start

    def parameter_start(self, path: str, v: dict):
        """The start of an FMU parameter ``instance.variable``, or None (a problem)."""
        name, reg = v["name"], self.regulator
        inst, dot, var = name.partition(".")
        if not dot or inst not in self.names:
            self.add(path + ".name", f"expected \"instance.variable\" with an instance of "
                                     f"{', '.join(self.names)} (or lqr.Q[i] / lqr.R[i]) but "
                                     f"found {name!r}")
            return None
        if inst in self.models:
            mv, msg = lookup_variable(self.models[inst], inst, var, "settable")
            if msg:
                self.add(path + ".name", msg)
                return None
            if mv.causality != "parameter" or not mv.is_real:
                self.add(path + ".name", f"expected a Real parameter but found {name!r}, "
                                         f"{'an' if mv.type == 'Integer' else 'a'} {mv.type} "
                                         f"{mv.causality}")
                return None
            for which, limit in (("lower", mv.min), ("upper", mv.max)):
                bad = limit is not None and (v[which] < limit if which == "lower"
                                             else v[which] > limit)
                if bad:
                    self.add(f"{path}.{which}", f"expected a bound inside the FMU's range of "
                                                f"{name} ({which} limit {number_text(limit)}) "
                                                f"but found {number_text(v[which])}")
        if reg is not None and inst == reg["controller"] and var.startswith("G["):
            self.add(path + ".name", f"expected no gain variables when the regulator is "
                                     f"parameterised by LQR weights but found {name!r}")
            return None
        start = v.get("start")
        if start is None:
            start = self.scenario.instances[inst].parameters.get(var)
            if start is None:
                self.add(path, f"expected a 'start' (the instances.{inst}.parameters of this "
                               f"file do not set {var}) but found none")
        return start

    def bounds_hold(self, path: str, v: dict, start) -> bool:
        lo, hi = float(v["lower"]), float(v["upper"])
        if not lo < hi:
            self.add(path + ".upper", f"expected upper > lower = {number_text(lo)} but found "
                                      f"{number_text(hi)}")
            return False
        if v.get("scale", "linear") == "log" and lo <= 0:
            self.add(path + ".lower", f"expected lower > 0 for scale 'log' but found "
                                      f"{number_text(lo)}")
            return False
        if not lo <= start <= hi:
            self.add(path + ".start", f"expected a start in [{number_text(lo)}, "
                                      f"{number_text(hi)}] but found {number_text(start)}")
            return False
        return True

    def objective(self) -> list[dict]:
        out = []
        for i, term in enumerate(self.spec["objective"]):
            path = f".objective[{i}]"
            t = dict(_OBJECTIVE_DEFAULTS)
            t.update(copy.deepcopy(term))
            t["name"] = self.unique(term.get("name", term["type"]), i)
            kind = term["type"]
            if kind == "point":
                self.instant(path + ".time", float(term["time"]))
                for j, entry in enumerate(term["terms"]):
                    self.signal(f"{path}.terms[{j}].signal", entry["signal"])
                t["terms"] = [dict(e, target=e.get("target", 0.0)) for e in term["terms"]]
            elif kind == "modal_ise":
                for j, ref in enumerate(term["signals"]):
                    self.signal(f"{path}.signals[{j}]", ref)
            elif kind == "slew":
                t["joints"] = [self.slew_joint(f"{path}.joints[{j}]", joint)
                               for j, joint in enumerate(term["joints"])]
            else:
                self.signal(path + ".signal", term["signal"])
            out.append(t)
        return out

    def constraints(self) -> list[dict]:
        out = []
        for i, con in enumerate(self.spec.get("constraints", [])):
            path = f".constraints[{i}]"
            c = dict(_CONSTRAINT_DEFAULTS.get(con["type"], {}))
            c.update(copy.deepcopy(con))
            kind = con["type"]
            c["name"] = self.unique(f"{kind}:{con['drive']}" if "drive" in con else
                                    f"{kind}:{con['signal']}" if "signal" in con else kind, i)
            if kind in ("min_ratio", "convex"):
                self.check_drive(path, con["drive"])
            elif kind == "signal_bounds":
                self.signal(path + ".signal", con["signal"])
                if "lower" not in con and "upper" not in con:
                    self.add(path, "expected 'lower', 'upper' or both but found neither")
                elif "lower" in con and "upper" in con and not con["lower"] <= con["upper"]:
                    self.add(path + ".upper", f"expected upper >= lower = "
                                              f"{number_text(con['lower'])} but found "
                                              f"{number_text(con['upper'])}")
                self.when(path, con)
            elif kind == "final_angle":
                self.signal(path + ".signal", con["signal"])
                self.when(path, con)
            elif kind == "settling_time":
                self.signal(path + ".signal", con["signal"])
                self.needs_end = True  # settled "for good": the whole run
            elif kind == "tip_deflection":
                c["lengths"] = []
                for j, ref in enumerate(con["signals"]):
                    self.signal(f"{path}.signals[{j}]", ref)
                    c["lengths"].append(self.beam_length(f"{path}.signals[{j}]", ref))
                self.needs_end = True
            elif kind == "stable" and not self.scenario.reference:
                self.add(path, "expected the scenario's 'reference' section (beam, drives, "
                               "controller roles) to linearise the closed loop, but found none")
            out.append(c)
        return out

    def slew_joint(self, path: str, joint: dict) -> dict:
        """A joint of a ``slew`` term, with the length of its beam."""
        self.signal(path + ".angle", joint["angle"])
        self.signal(path + ".deflection", joint["deflection"])
        return dict(joint, length=self.beam_length(path + ".deflection", joint["deflection"]))

    def beam_length(self, path: str, ref: str) -> float:
        """The length L of the beam whose signal ``ref`` is (NaN and a problem if none).

        The beam's component (slewgear's physics, as the FMU builds it) gives it; the tip
        terms and the deflection bound scale by it, so it cannot also be a design variable.
        """
        inst = ref.partition(".")[0]
        if inst not in self.names:
            return math.nan  # reported by signal()
        if self.scenario.instances[inst].builtin not in _BEAM_MODELS:
            self.add(path, f"expected a signal of a {' or '.join(_BEAM_MODELS)} instance (its "
                           f"beam length scales the tip deflection) but found {ref!r}")
            return math.nan
        if any(v["name"] == f"{inst}.L" for v in self.spec["variables"]):
            self.add(path, f"expected the beam length {inst}.L fixed (the tip angle and the "
                           f"deflection bound use it) but it is a design variable")
            return math.nan
        try:
            return float(component_for(self.scenario, inst).structure.beam.length)
        except (ValueError, ArithmeticError) as exc:
            self.add(path, f"expected a beam whose parameters build ({exc})")
            return math.nan

    def check_drive(self, path: str, drive: str) -> None:
        if drive not in self.names:
            self.add(path + ".drive", f"unknown instance: expected one of "
                                      f"{', '.join(self.names)} but found {drive!r}")
        elif self.scenario.instances[drive].builtin != "MotorGear":
            self.add(path + ".drive", f"expected a MotorGear instance (the gear law lives "
                                      f"there) but found {drive!r} "
                                      f"({self.scenario.instances[drive].fmu.name})")

    def when(self, path: str, con: dict) -> None:
        """A constraint at one instant, or over the whole run."""
        if "time" in con:
            self.instant(path + ".time", float(con["time"]))
        else:
            self.needs_end = True

    def evaluation_stop(self, objective: list[dict]) -> float:
        stop = self.evaluation_spec.get("stop")
        if stop is None:
            trajectory = any(t["type"] != "point" for t in objective) or self.needs_end
            return (self.scenario.stop if trajectory or len(self.instants) == 1
                    else max(self.instants))
        stop = float(stop)
        self.on_grid(".evaluation.stop", stop)
        late = [t for t in self.instants if t > stop + _GRID_TOL]
        if late:
            self.add(".evaluation.stop", f"expected a stop at or after every instant the "
                                         f"objective and constraints read (latest "
                                         f"{number_text(max(late))} s) but found "
                                         f"{number_text(stop)}")
        return stop

    def evaluation_scenario(self, stop: float) -> tuple[Scenario, dict]:
        """The scenario each design is simulated with, and the FMU files it uses."""
        raw, fmu_files = resolved_raw(self.scenario)
        raw.pop("cases", None)
        raw["experiment"] = dict(raw["experiment"], stop=stop, step=self.step)
        if "coupling" in self.evaluation_spec:
            raw["coupling"] = copy.deepcopy(self.evaluation_spec["coupling"])
        # only what the objective and constraints read: every other recorded output costs
        # reads and derived-output work on each step (the report's 8 s case runs record all)
        raw["outputs"] = list(self.signals) or list(self.scenario.outputs)
        used = {}

        def resolve(model, fmi="2"):  # the file's FMUs, or (another master's) built here
            used[fmu_key(model, fmi)] = files_resolver(fmu_files, build.ensure_built)(
                model, fmi=fmi)
            return used[fmu_key(model, fmi)]

        try:
            return parse_scenario(raw, self.scenario.source, resolve_fmu=resolve), used
        except ScenarioError as exc:
            raise ScenarioError(self.scenario.source,
                                [Problem(_evaluation_path(p.path), p.message)
                                 for p in exc.problems]) from None

    def resolve(self) -> DesignProblem:
        self.check_regulator()
        variables = self.variables()
        objective = self.objective()
        constraints = self.constraints()
        stop = self.evaluation_stop(objective)
        if self.problems:
            raise ScenarioError(self.scenario.source, self.problems)
        evaluation, fmu_files = self.evaluation_scenario(stop)
        alg = dict(self.spec.get("algorithm", {}))
        return DesignProblem(
            scenario=self.scenario, evaluation=evaluation, variables=tuple(variables),
            objective=tuple(objective), constraints=tuple(constraints),
            regulator=self.regulator, method=alg.get("method", "SLSQP"),
            options=dict(alg.get("options", {})), fd_step=float(alg.get("fd_step", 1e-3)),
            seed=int(alg.get("seed", 1)), max_evaluations=alg.get("max_evaluations"),
            fmu_files=fmu_files)
