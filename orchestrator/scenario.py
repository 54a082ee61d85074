"""Scenario files: the JSON format, its schema and a validating loader.

A scenario file names the FMU instances of a co-simulation, their parameters, the connections
between them, the experiment (time span and communication step), the coupling algorithm, the
variables to record, named parameter cases and the roles of the instances in the monolithic
reference model. The format is documented in ``docs/scenario.md``; its JSON Schema (draft
2020-12) ships next to this module as ``scenario.schema.json``.

:func:`load_scenario` reads a file and validates it in three passes, collecting *every* problem
before it raises one :class:`ScenarioError` (FMPy style: each problem says where it is, as a
JSON path like ``$.connections[2][1]``, what was expected and what was found):

1. JSON syntax (line and column), duplicate keys, NaN and Infinity;
2. the JSON Schema (structure, types, enumerations, bounds);
3. semantics: references to instances, and -- only if the first two passes found nothing, so
   that a broken file never triggers an FMU build -- every variable name, causality, type and
   range against the model description of each FMU.

Examples
--------
>>> err = ScenarioError("s.json", [Problem("$.experiment.step", "expected a number > 0 but "
...                                        "found -1")])
>>> print(err)
s.json: $.experiment.step: expected a number > 0 but found -1
"""

from __future__ import annotations

import copy
import difflib
import json
import math
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

__all__ = ["Problem", "ScenarioError", "Instance", "Connection", "Coupling", "Scenario",
           "load_scenario", "parse_scenario", "load_schema", "builtin_models", "SCHEMA_FILE",
           "DEFAULT_START", "DEFAULT_INIT_SWEEPS", "DEFAULT_IMPLICIT", "DEFAULT_OUTPUTS",
           "STEP_TOLERANCE"]

SCHEMA_FILE = "scenario.schema.json"
"""File name of the JSON Schema inside the ``orchestrator`` package."""

DEFAULT_START = 0.0
"""Default ``experiment.start`` [s]."""

DEFAULT_INIT_SWEEPS = 10
"""Default ``coupling.init_sweeps``."""

DEFAULT_IMPLICIT = {"max_iterations": 20, "tolerance": 1e-9, "method": "newton",
                    "reuse_jacobian": True}
"""Defaults of ``coupling.implicit``."""

DEFAULT_OUTPUTS = "all"
"""Default ``outputs``: every output of every instance."""

STEP_TOLERANCE = 1e-9
"""Relative tolerance of "the step divides the span": ``|n step - span| <= 1e-9 span``."""

SETTABLE = ("parameter", "input")
"""Causalities whose start values a scenario may set (parameters and inputs, never outputs)."""

N_JOINTS = {"single": 1, "two": 2}
"""Number of joints (drives) of each reference structure."""

REFERENCE_MODELS = {"single": {"beam": "FlexBeam", "controller": "Controller"},
                    "two": {"beam": "ArticulatedBeam", "controller": "ArticulatedController"}}
"""Model identifier expected in each role of the reference, by structure."""

DRIVE_MODEL = "MotorGear"
"""Model identifier expected of every reference drive."""

_Path = tuple  # a JSON path as a tuple of keys (str) and indices (int)


# ---------------------------------------------------------------------------------------------
# Problems


@dataclass(frozen=True)
class Problem:
    """One problem of a scenario file.

    Attributes
    ----------
    path : str
        Where it is, as a JSON path (``$`` is the whole file, ``$.instances.beam.fmu``,
        ``$.connections[2][1]``, ``$.cases.general["drive.c1"]``).
    message : str
        What was expected and what was found.
    """

    path: str
    message: str


class ScenarioError(ValueError):
    """A scenario file with problems; carries all of them.

    Parameters
    ----------
    source : str or Path
        The scenario file (as the user named it).
    problems : list of Problem
        Every problem found, in file order within each validation pass.

    Attributes
    ----------
    source : str
        The scenario file.
    problems : list of Problem
        Every problem found.
    """

    def __init__(self, source, problems):
        self.source = str(source)
        self.problems = list(problems)
        super().__init__(self.source, self.problems)

    def __str__(self) -> str:
        return "\n".join(f"{self.source}: {p.path}: {p.message}" for p in self.problems)


# ---------------------------------------------------------------------------------------------
# The scenario


@dataclass(frozen=True)
class Instance:
    """One FMU instance.

    Attributes
    ----------
    name : str
        Instance name (no dot).
    fmu : Path
        Absolute path of the ``.fmu`` file.
    builtin : str or None
        The built-in model name when the file named one (e.g. ``"FlexBeam"``), else None.
    parameters : dict
        Start values to set, by variable name (parameters and inputs), converted to the
        variable's type (``int`` for Integer, ``float`` for Real).
    """

    name: str
    fmu: Path
    builtin: str | None
    parameters: dict


@dataclass(frozen=True)
class Connection:
    """One coupling: the output ``source.source_var`` feeds the input ``target.target_var``."""

    source: str
    source_var: str
    target: str
    target_var: str

    @property
    def source_ref(self) -> str:
        """The source as ``"instance.variable"``."""
        return f"{self.source}.{self.source_var}"

    @property
    def target_ref(self) -> str:
        """The target as ``"instance.variable"``."""
        return f"{self.target}.{self.target_var}"


@dataclass(frozen=True)
class Coupling:
    """The master algorithm and its settings.

    Attributes
    ----------
    algorithm : {"jacobi", "gauss-seidel", "implicit"}
        Coupling scheme.
    step : float
        Communication step H [s] (``experiment.step``; the initial step when adaptive).
    init_sweeps : int
        Gauss-Seidel sweeps over the connections during initialisation.
    max_iterations : int
        Implicit coupling: largest number of iterations per step.
    tolerance : float
        Implicit coupling: convergence tolerance on the coupled inputs.
    method : {"newton", "fixed-point"}
        Implicit coupling: iteration.
    reuse_jacobian : bool
        Implicit coupling: keep the Newton Jacobian from step to step.
    adaptive : dict or None
        ``{"tolerance", "min_step", "max_step"}`` (floats) or None for a fixed step.
    """

    algorithm: str
    step: float
    init_sweeps: int
    max_iterations: int
    tolerance: float
    method: str
    reuse_jacobian: bool
    adaptive: dict | None


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (build it with :func:`load_scenario` or :func:`parse_scenario`).

    Attributes
    ----------
    name : str
        Scenario name.
    description : str
        Free text ("" by default).
    source : Path
        Absolute path of the scenario file.
    instances : dict of str to Instance
        The instances, in the order of the file.
    connections : tuple of Connection
        The couplings, in the order of the file.
    start, stop : float
        Time span [s].
    coupling : Coupling
        Master algorithm, including the communication step.
    outputs : tuple of str
        Variables to record as ``"instance.variable"`` (``"all"`` already expanded).
    output_dir : Path
        Absolute results directory.
    cases : dict of str to dict
        Case name -> ``{"instance.variable": value}`` parameter overrides (validated).
    reference : dict or None
        ``{"structure", "beam", "drives", "controller"}`` roles of the monolithic reference.
    optimize : dict or None
        Optimiser settings, passed through unchecked.
    raw : dict
        The parsed JSON (with any :meth:`with_parameters` overrides applied).
    """

    name: str
    description: str
    source: Path
    instances: dict
    connections: tuple
    start: float
    stop: float
    coupling: Coupling
    outputs: tuple
    output_dir: Path
    cases: dict
    reference: dict | None
    optimize: dict | None
    raw: dict

    @property
    def n_steps(self) -> int:
        """Number of communication steps, ``round((stop - start) / step)``."""
        return round((self.stop - self.start) / self.coupling.step)

    def with_parameters(self, overrides: Mapping) -> Scenario:
        """A copy with instance parameters overridden.

        Parameters
        ----------
        overrides : mapping of str to value
            ``{"instance.variable": value}``, e.g. one of :attr:`cases`. Checked like the
            file's parameters (known instance and variable, a parameter or an input, type,
            range).

        Returns
        -------
        Scenario
            The new scenario; :attr:`raw` carries the overrides too.

        Raises
        ------
        ScenarioError
            Listing every bad override, at the path ``overrides["instance.variable"]``.
        """
        problems = []
        if not isinstance(overrides, Mapping):
            raise ScenarioError(self.source, [Problem(
                "overrides", f"expected an object {{\"instance.variable\": value}} but found "
                             f"{_found(overrides)}")])
        params = {n: dict(i.parameters) for n, i in self.instances.items()}
        models = {}
        for name, inst in self.instances.items():
            try:
                models[name] = _read_model(inst.fmu)
            except _FmuProblem as exc:
                problems.append(Problem(f"overrides{_fmt_key(name)}", str(exc)))
        for key, value in overrides.items():
            where = f"overrides{_fmt_key(key)}"
            result = _check_assignment(key, value, list(self.instances), models)
            if isinstance(result, str):
                problems.append(Problem(where, result))
            else:
                inst, var, converted = result
                params[inst][var] = converted
        if problems:
            raise ScenarioError(self.source, problems)
        raw = copy.deepcopy(self.raw)
        for name, p in params.items():
            if p:
                raw["instances"][name]["parameters"] = dict(p)
        instances = {n: replace(i, parameters=params[n]) for n, i in self.instances.items()}
        return replace(self, instances=instances, raw=raw)


# ---------------------------------------------------------------------------------------------
# Loading


def load_schema() -> dict:
    """The scenario JSON Schema (draft 2020-12) shipped in the package."""
    text = resources.files("orchestrator").joinpath(SCHEMA_FILE).read_text(encoding="utf-8")
    return json.loads(text)


def builtin_models() -> tuple[str, ...]:
    """Names of the built-in models (the keys of :data:`slewgear.components.COMPONENTS`)."""
    from slewgear.components import COMPONENTS

    return tuple(COMPONENTS)


def load_scenario(path, resolve_fmu: Callable[[str], Path] | None = None) -> Scenario:
    """Read and validate a scenario file.

    Parameters
    ----------
    path : str or Path
        The JSON file.
    resolve_fmu : callable, optional
        ``resolve_fmu(builtin_name) -> Path`` of the built FMU; default
        :func:`orchestrator.build.ensure_built` (builds ``build/fmus/<Model>.fmu`` on demand).
        Called only if the file passes its syntax and schema checks.

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    ScenarioError
        With every problem of the file.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ScenarioError(path, [Problem("$", f"expected a readable UTF-8 JSON file but "
                                                f"could not read it: {reason}")]) from None
    try:
        data = json.loads(text, object_pairs_hook=_Object.from_pairs)
    except json.JSONDecodeError as exc:
        raise ScenarioError(path, [Problem("$", _syntax_message(exc))]) from None
    return _parse(data, path, resolve_fmu)


def parse_scenario(data, source, resolve_fmu: Callable[[str], Path] | None = None) -> Scenario:
    """Validate already parsed scenario data.

    Parameters
    ----------
    data : dict
        The JSON content.
    source : str or Path
        The file it came from: relative FMU paths are relative to its directory, and errors
        name it.
    resolve_fmu : callable, optional
        As in :func:`load_scenario`.

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    ScenarioError
        With every problem found.
    """
    return _parse(data, Path(source), resolve_fmu)


def _syntax_message(exc: json.JSONDecodeError) -> str:
    line = exc.doc.splitlines()[exc.lineno - 1] if exc.doc.splitlines() else ""
    rest = line[exc.colno - 1:].strip()
    if rest:
        found = repr(rest if len(rest) <= 30 else rest[:27] + "...")
    elif exc.pos >= len(exc.doc.rstrip()):
        found = "the end of the file"
    else:
        found = "the end of the line"
    expected = exc.msg[:1].lower() + exc.msg[1:]
    expected = expected.replace("expecting ", "").replace(" enclosed in double quotes",
                                                           " in double quotes")
    return (f"invalid JSON at line {exc.lineno}, column {exc.colno}: expected {expected} "
            f"but found {found}")


class _Object(dict):
    """A JSON object that remembers the keys it saw twice."""

    __slots__ = ("duplicates",)

    @classmethod
    def from_pairs(cls, pairs):
        obj = cls()
        obj.duplicates = []
        for key, value in pairs:
            if key in obj:
                obj.duplicates.append(key)
            obj[key] = value
        return obj


# ---------------------------------------------------------------------------------------------
# Formatting helpers

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def _fmt_key(key) -> str:
    if isinstance(key, int):
        return f"[{key}]"
    if isinstance(key, str) and _IDENT.match(key):
        return f".{key}"
    return f"[{json.dumps(str(key), ensure_ascii=False)}]"


def _fmt(path: _Path) -> str:
    return "$" + "".join(_fmt_key(p) for p in path)


def _num(x) -> str:
    if isinstance(x, float) and not math.isfinite(x):
        return "NaN" if math.isnan(x) else ("Infinity" if x > 0 else "-Infinity")
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return f"{x:.12g}" if isinstance(x, float) else str(x)


def _found(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if x is None:
        return "null"
    if isinstance(x, str):
        return repr(x if len(x) <= 60 else x[:57] + "...")
    if isinstance(x, (int, float)):
        return _num(x)
    if isinstance(x, Mapping):
        return "an object" if x else "an empty object"
    if isinstance(x, (list, tuple)):
        n = len(x)
        return f"a list of {n} item{'' if n == 1 else 's'}" if n else "an empty list"
    return repr(x)


def _suggest(word, candidates) -> str:
    if not isinstance(word, str):
        return ""
    close = difflib.get_close_matches(word, list(candidates), n=3, cutoff=0.6)
    if not close:
        return ""
    if len(close) == 1:
        return f"; did you mean {close[0]!r}?"
    return "; did you mean " + ", ".join(map(repr, close[:-1])) + f" or {close[-1]!r}?"


def _names(items, limit=12) -> str:
    items = list(items)
    text = ", ".join(items[:limit])
    return text + (f", ... ({len(items)} in all)" if len(items) > limit else "")


# ---------------------------------------------------------------------------------------------
# Pass 1: the JSON tree (duplicates, non-finite numbers, document order)


def _walk(x, path, problems, order, nonfinite):
    order.setdefault(path, len(order))
    if isinstance(x, Mapping):
        for key in getattr(x, "duplicates", ()):
            problems.append((path + (key,), f"duplicate key {key!r}: expected each key once in "
                                            f"an object but found it again (JSON keeps only "
                                            f"the last value)"))
        return {k: _walk(v, path + (k,), problems, order, nonfinite) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_walk(v, path + (i,), problems, order, nonfinite) for i, v in enumerate(x)]
    if isinstance(x, float) and not math.isfinite(x):
        nonfinite.add(path)
        problems.append((path, f"expected a finite number but found {_num(x)} (NaN and "
                               f"Infinity are not valid JSON)"))
    return x


# ---------------------------------------------------------------------------------------------
# Pass 2: the JSON Schema

_TYPE_WORDS = {"object": "an object", "array": "a list", "string": "a string",
               "number": "a number", "integer": "an integer", "boolean": "true or false",
               "null": "null"}


def _deref(schema, root):
    while isinstance(schema, Mapping) and "$ref" in schema:
        ref = schema["$ref"]
        node = root
        for part in ref.lstrip("#/").split("/"):
            node = node[part]
        schema = node
    return schema


def _expected(schema, root) -> str:
    s = _deref(schema, root)
    if not isinstance(s, Mapping):
        return "a value"
    if "title" in s:
        return s["title"]
    if "const" in s:
        return _found(s["const"])
    if "enum" in s:
        return "one of " + ", ".join(_found(v) for v in s["enum"])
    types = s.get("type", [])
    types = [types] if isinstance(types, str) else list(types)
    if "number" in types and "integer" in types:
        types.remove("integer")
    text = " or ".join(_TYPE_WORDS.get(t, t) for t in types) or "a value"
    if types == ["string"] and s.get("minLength") == 1:
        text = "a non-empty string"
    bounds = [f"{op} {_num(s[kw])}" for kw, op in (("minimum", ">="), ("exclusiveMinimum", ">"),
                                                   ("maximum", "<="), ("exclusiveMaximum", "<"))
              if kw in s]
    if bounds:
        text += " " + " and ".join(bounds)
    if "minItems" in s and s.get("maxItems") == s["minItems"]:
        text += f" of {s['minItems']} items"
    elif "minItems" in s:
        text += f" of at least {s['minItems']} item{'' if s['minItems'] == 1 else 's'}"
    return text


def _under_property_names(schema_path) -> bool:
    if "propertyNames" not in schema_path:
        return False
    k = len(schema_path) - 1 - schema_path[::-1].index("propertyNames")
    return not any(p in ("properties", "additionalProperties", "items", "prefixItems")
                   for p in schema_path[k + 1:])


def _convert(err, root):
    """(path, message) pairs of one jsonschema error."""
    base = tuple(err.absolute_path)
    s, inst, kw = err.schema, err.instance, err.validator
    if _under_property_names(list(err.absolute_schema_path)):
        yield base + (inst,), f"expected {_expected(s, root)} as a key but found {_found(inst)}"
        return
    if kw == "required":
        for name in s["required"]:
            if isinstance(inst, Mapping) and name not in inst:
                sub = s.get("properties", {}).get(name, {})
                yield base + (name,), (f"expected {_expected(sub, root)} but found nothing "
                                       f"(a required field)")
    elif kw == "additionalProperties":
        allowed = list(s.get("properties", {}))
        for key in inst:
            if key not in allowed:
                yield base + (key,), (f"unknown field: expected one of {_names(allowed, 20)} "
                                      f"but found {key!r}{_suggest(key, allowed)}")
    elif kw == "enum":
        yield base, (f"expected {_expected(s, root)} but found {_found(inst)}"
                     f"{_suggest(inst, [v for v in s['enum'] if isinstance(v, str)])}")
    elif kw == "minProperties":
        n = s["minProperties"]
        yield base, f"expected at least {n} entr{'y' if n == 1 else 'ies'} but found none"
    elif kw in ("type", "const", "minimum", "exclusiveMinimum", "maximum", "exclusiveMaximum",
                "pattern", "minLength", "maxLength", "minItems", "maxItems"):
        yield base, f"expected {_expected(s, root)} but found {_found(inst)}"
    else:  # a keyword this schema does not use today: keep jsonschema's own words
        yield base, err.message


def _schema_problems(data, root):
    from jsonschema import Draft202012Validator

    out, seen = [], set()
    for err in Draft202012Validator(root).iter_errors(data):
        for item in _convert(err, root):
            if item not in seen:
                seen.add(item)
                out.append(item)
    return out


# ---------------------------------------------------------------------------------------------
# Pass 3: model descriptions


class _FmuProblem(Exception):
    """An FMU that cannot be used; the message says why."""


@dataclass(frozen=True)
class _Var:
    name: str
    causality: str
    variability: str
    type: str
    min: float | int | None
    max: float | int | None


@dataclass(frozen=True)
class _Model:
    path: Path
    identifier: str
    variables: dict

    def label(self, instance: str) -> str:
        return f"{instance!r} ({self.identifier})"


_MODELS: dict[tuple, _Model] = {}


def _bound(var, which):
    text = getattr(var, which, None)
    if text is None and getattr(var, "declaredType", None) is not None:
        text = getattr(var.declaredType, which, None)
    if text is None:
        return None
    try:
        return int(text) if var.type in ("Integer", "Enumeration") else float(text)
    except (TypeError, ValueError):
        return None


def _read_model(path: Path) -> _Model:
    """The variables of an FMU by name, read once per file version."""
    try:
        st = path.stat()
    except OSError as exc:
        raise _FmuProblem(f"expected an .fmu file but found none at {path} ({exc.strerror})") \
            from None
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key in _MODELS:
        return _MODELS[key]
    from fmpy import read_model_description

    try:
        md = read_model_description(str(path))
    except Exception as exc:  # fmpy raises many kinds; all mean "not a usable FMU"
        raise _FmuProblem(f"expected an FMI 2.0 co-simulation FMU at {path} but could not read "
                          f"its model description: {exc}") from None
    if md.fmiVersion != "2.0":
        raise _FmuProblem(f"expected an FMI 2.0 FMU at {path} but found FMI {md.fmiVersion}")
    if md.coSimulation is None:
        raise _FmuProblem(f"expected a co-simulation FMU at {path} but found one for model "
                          f"exchange only")
    variables = {v.name: _Var(v.name, v.causality, v.variability, v.type, _bound(v, "min"),
                              _bound(v, "max")) for v in md.modelVariables}
    model = _Model(path, md.coSimulation.modelIdentifier, variables)
    _MODELS[key] = model
    return model


_WANT = {"settable": (SETTABLE, "a parameter or an input", "parameters and inputs"),
         "output": (("output",), "an output", "outputs"),
         "input": (("input",), "an input", "inputs"),
         "any": (None, "a variable", "variables")}


def _article(word: str) -> str:
    return ("an " if word[:1].lower() in "aeiou" else "a ") + word


def _lookup(model: _Model, instance: str, var: str, want: str, role: str = ""):
    """(variable, None) or (None, message) for ``instance.var`` used as ``want``."""
    causalities, what, plural = _WANT[want]
    label = model.label(instance)
    role = f" as {role}" if role else ""
    v = model.variables.get(var)
    pool = [n for n, x in model.variables.items()
            if causalities is None or x.causality in causalities]
    if v is None:
        hint = _suggest(var, pool) or _suggest(var, model.variables)
        if not hint and causalities is None:  # any variable: list the outputs, the usual aim
            outs = [n for n, x in model.variables.items() if x.causality == "output"]
            hint = f" (the outputs of {label}: {_names(outs)})" if outs else ""
        elif not hint:
            hint = f" (the {plural} of {label}: {_names(pool)})" if pool else \
                f" ({label} has no {plural})"
        return None, f"unknown variable: expected {what} of {label}{role} but found {var!r}{hint}"
    if causalities is not None and (v.causality not in causalities
                                    or (want == "settable" and v.variability == "constant")):
        kind = "a constant" if v.variability == "constant" else _article(v.causality)
        why = " (outputs cannot be set)" if want == "settable" and v.causality == "output" else ""
        return None, f"expected {what} of {label}{role} but found {var!r}, {kind}{why}"
    return v, None


def _range_text(v: _Var) -> str:
    if v.min is not None and v.max is not None:
        return f" in [{_num(v.min)}, {_num(v.max)}]"
    if v.min is not None:
        return f" >= {_num(v.min)}"
    if v.max is not None:
        return f" <= {_num(v.max)}"
    return ""


def _convert_value(v: _Var, value):
    """(converted value, None) or (None, message) for a start value of ``v``."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    rng = _range_text(v)
    if v.type == "Real":
        if not number or not math.isfinite(value):
            return None, f"expected a Real (a finite number){rng} but found {_found(value)}"
        x = float(value)
    elif v.type in ("Integer", "Enumeration"):
        if not number or (isinstance(value, float)
                          and not (math.isfinite(value) and value.is_integer())):
            return None, f"expected {_article(v.type)} (a whole number){rng} but found " \
                         f"{_found(value)}"
        x = int(value)
    elif v.type == "Boolean":
        if not isinstance(value, bool):
            return None, f"expected a Boolean (true or false) but found {_found(value)}"
        return value, None
    elif v.type == "String":
        if not isinstance(value, str):
            return None, f"expected a String but found {_found(value)}"
        return value, None
    else:
        return None, f"expected a variable of a settable type but found a {v.type} variable"
    if (v.min is not None and x < v.min) or (v.max is not None and x > v.max):
        return None, f"expected {_article(v.type)}{rng} but found {_found(value)}"
    return x, None


def _unknown_instance(name, names) -> str:
    return (f"unknown instance: expected one of {_names(names)} but found {name!r}"
            f"{_suggest(name, names)}")


def _split(ref):
    if not isinstance(ref, str):
        return None
    inst, dot, var = ref.partition(".")
    return (inst, var) if dot and inst and var else None


def _check_assignment(ref, value, names, models):
    """``(instance, variable, converted)`` or a message for a setting ``"inst.var": value``.

    ``models`` maps instance names to :class:`_Model`; an instance missing from it (its FMU
    could not be read, or the model checks are skipped) gets only the name check, and the
    result then carries the value unconverted.
    """
    parts = _split(ref)
    if parts is None:
        return (f"expected a key \"instance.variable\" (an instance name, a dot, a variable "
                f"name) but found {_found(ref)}")
    inst, var = parts
    if inst not in names:
        return _unknown_instance(inst, names)
    model = models.get(inst)
    if model is None:
        return inst, var, value
    v, msg = _lookup(model, inst, var, "settable")
    if msg:
        return msg
    converted, msg = _convert_value(v, value)
    return msg if msg else (inst, var, converted)


# ---------------------------------------------------------------------------------------------
# The three passes


def _abspath(p: Path) -> Path:
    return Path(os.path.abspath(p))


def _is_path(fmu: str) -> bool:
    return fmu.lower().endswith(".fmu") or "/" in fmu or "\\" in fmu


class _Checker:
    """Semantic checks; FMU-based ones only when ``use_fmus`` (the file passed its schema)."""

    def __init__(self, data, source, resolve_fmu, bad, use_fmus):
        self.d = data if isinstance(data, dict) else {}
        self.source = source
        self.resolve_fmu = resolve_fmu
        self.bad = bad
        self.use_fmus = use_fmus
        self.problems = []
        inst = self.d.get("instances")
        self.instances = inst if isinstance(inst, dict) else {}
        self.names = list(self.instances)
        self.fmus = {}      # instance -> (Path, builtin or None)
        self.models = {}    # instance -> _Model
        self.params = {}    # instance -> converted parameters
        self.cases = {}
        self.connections = []
        self.outputs = None

    # -- helpers ------------------------------------------------------------------------
    def ok(self, path: _Path) -> bool:
        """No schema problem at, above or below ``path``."""
        n = len(path)
        return not any(q[:n] == path or path[:len(q)] == q for q in self.bad)

    def add(self, path: _Path, message: str) -> None:
        self.problems.append((path, message))

    def instance_known(self, name, path) -> bool:
        if name in self.instances:
            return True
        self.add(path, _unknown_instance(name, self.names))
        return False

    # -- sections -------------------------------------------------------------------------
    def run(self):
        self.check_instances()
        self.check_connections()
        self.check_experiment()
        self.check_outputs()
        self.check_output_dir()
        self.check_cases()
        self.check_reference()
        return self.problems

    def check_instances(self):
        for name, spec in self.instances.items():
            path = ("instances", name)
            if not isinstance(spec, dict) or not self.ok(path + ("fmu",)):
                continue
            self.resolve(name, spec["fmu"], path + ("fmu",))
            params = spec.get("parameters", {})
            if not isinstance(params, dict) or not self.ok(path + ("parameters",)):
                continue
            model = self.models.get(name)
            converted = {}
            for var, value in params.items():
                if model is None:
                    continue
                v, msg = _lookup(model, name, var, "settable")
                if not msg:
                    converted[var], msg = _convert_value(v, value)
                if msg:
                    self.add(path + ("parameters", var), msg)
            self.params[name] = converted

    def resolve(self, name, fmu, path):
        builtins = builtin_models()
        if _is_path(fmu):
            p = Path(fmu).expanduser()
            p = _abspath(p if p.is_absolute() else self.source.parent / p)
            if not p.is_file():
                what = "a directory" if p.is_dir() else "no file"
                self.add(path, f"expected an .fmu file (relative to the scenario file's "
                               f"directory) but found {what} at {p}")
                return
            builtin = None
        elif fmu not in builtins:
            self.add(path, f"expected a built-in model ({', '.join(builtins)}) or a path to an "
                           f".fmu file but found {fmu!r}{_suggest(fmu, builtins)}")
            return
        elif not self.use_fmus:
            return  # never build for a file with schema problems
        else:
            builtin = fmu
            try:
                p = _abspath(Path(self.resolve_fmu(fmu)))
            except Exception as exc:  # a failed build must become a problem, not a traceback
                self.add(path, f"expected the built-in FMU {fmu} but it could not be built: "
                               f"{type(exc).__name__}: {exc}")
                return
            if not p.is_file():
                self.add(path, f"expected the built-in FMU {fmu} at {p} but found no file")
                return
        self.fmus[name] = (p, builtin)
        if not self.use_fmus:
            return
        try:
            self.models[name] = _read_model(p)
        except _FmuProblem as exc:
            self.add(path, str(exc))

    def connection_ends(self, i, c):
        if isinstance(c, list):
            return (c[0], ("connections", i, 0)), (c[1], ("connections", i, 1))
        return (c["from"], ("connections", i, "from")), (c["to"], ("connections", i, "to"))

    def check_connections(self):
        conns = self.d.get("connections")
        if not isinstance(conns, list):
            return
        first_into = {}
        for i, c in enumerate(conns):
            if not self.ok(("connections", i)):
                continue
            (src, spath), (tgt, tpath) = self.connection_ends(i, c)
            ends = []
            for ref, path, want, role in ((src, spath, "output", "the connection source"),
                                          (tgt, tpath, "input", "the connection target")):
                inst, var = _split(ref)
                v = None
                if self.instance_known(inst, path) and inst in self.models:
                    v, msg = _lookup(self.models[inst], inst, var, want, role)
                    if msg:
                        self.add(path, msg)
                ends.append((inst, var, v))
            (si, sv, svar), (ti, tv, tvar) = ends
            if svar is not None and tvar is not None and svar.type != tvar.type:
                self.add(("connections", i),
                         f"expected a source and a target of the same type but found "
                         f"{svar.type} {src!r} -> {tvar.type} {tgt!r}")
            if tgt in first_into:
                self.add(tpath, f"expected at most one connection into the input {tgt!r} but "
                                f"found a second one (the first is {_fmt(first_into[tgt])})")
            else:
                first_into[tgt] = tpath
            self.connections.append(Connection(si, sv, ti, tv))

    def check_experiment(self):
        exp = self.d.get("experiment")
        if not isinstance(exp, dict) or not self.ok(("experiment",)):
            return
        start, stop, step = exp.get("start", DEFAULT_START), exp["stop"], exp["step"]
        span = stop - start
        if span <= 0:
            self.add(("experiment", "stop"),
                     f"expected stop > start = {_num(start)} but found {_num(stop)}")
        else:
            n = round(span / step)
            if n < 1 or abs(n * step - span) > STEP_TOLERANCE * span:
                self.add(("experiment", "step"),
                         f"expected a step that divides stop - start = {_num(span)} into a "
                         f"whole number of steps but found {_num(step)} "
                         f"({_num(span / step)} steps)")
        coupling = self.d.get("coupling")
        adaptive = coupling.get("adaptive") if isinstance(coupling, dict) else None
        if isinstance(adaptive, dict) and self.ok(("coupling", "adaptive")):
            if adaptive["min_step"] > step:
                self.add(("coupling", "adaptive", "min_step"),
                         f"expected min_step <= experiment.step = {_num(step)} but found "
                         f"{_num(adaptive['min_step'])}")
            if adaptive["max_step"] < step:
                self.add(("coupling", "adaptive", "max_step"),
                         f"expected max_step >= experiment.step = {_num(step)} but found "
                         f"{_num(adaptive['max_step'])}")

    def check_outputs(self):
        outputs = self.d.get("outputs", DEFAULT_OUTPUTS)
        if not self.ok(("outputs",)):
            return
        if outputs == "all":
            if self.use_fmus and all(n in self.models for n in self.names):
                self.outputs = [f"{n}.{v.name}" for n in self.names
                                for v in self.models[n].variables.values()
                                if v.causality == "output"]
            return
        first = {}
        for i, ref in enumerate(outputs):
            path = ("outputs", i)
            inst, var = _split(ref)
            if not self.instance_known(inst, path):
                continue
            if inst in self.models:
                _, msg = _lookup(self.models[inst], inst, var, "any")
                if msg:
                    self.add(path, msg)
            if ref in first:
                self.add(path, f"expected each output once but found {ref!r} again (first at "
                               f"{_fmt(first[ref])})")
            first.setdefault(ref, path)
        self.outputs = list(outputs)

    def output_dir(self) -> tuple[Path, bool] | None:
        if "output_dir" in self.d:
            return _abspath(Path(self.d["output_dir"]).expanduser()), False
        if isinstance(self.d.get("name"), str):
            return _abspath(Path("out") / self.d["name"]), True
        return None

    def check_output_dir(self):
        if not (self.ok(("output_dir",)) and self.ok(("name",))):
            return
        where = self.output_dir()
        if where is None:
            return
        p, default = where
        if p.exists() and not p.is_dir():
            self.add(("output_dir",),
                     f"expected a directory (existing or to create) but found a file at {p}"
                     + (" (the default output_dir out/<name>)" if default else ""))

    def check_cases(self):
        cases = self.d.get("cases", {})
        if not isinstance(cases, dict) or not self.ok(("cases",)):
            return
        for cname, overrides in cases.items():
            converted = {}
            for key, value in overrides.items():
                result = _check_assignment(key, value, self.names, self.models)
                if isinstance(result, str):
                    self.add(("cases", cname, key), result)
                else:
                    converted[key] = result[2]
            self.cases[cname] = converted

    def check_reference(self):
        ref = self.d.get("reference")
        if not isinstance(ref, dict) or not self.ok(("reference",)):
            return
        structure = ref["structure"]
        roles = [(ref["beam"], ("reference", "beam"), REFERENCE_MODELS[structure]["beam"]),
                 (ref["controller"], ("reference", "controller"),
                  REFERENCE_MODELS[structure]["controller"])]
        drives = ref["drives"]
        n = N_JOINTS[structure]
        if len(drives) != n:
            self.add(("reference", "drives"),
                     f"expected {n} drive{'' if n == 1 else 's'} (one per joint of the "
                     f"{structure!r} structure) but found {len(drives)}")
        seen = set()
        for k, name in enumerate(drives):
            if name in seen:
                self.add(("reference", "drives", k),
                         f"expected a different instance for each joint but found {name!r} "
                         f"again")
            seen.add(name)
            roles.append((name, ("reference", "drives", k), DRIVE_MODEL))
        for name, path, model_name in roles:
            if not self.instance_known(name, path):
                continue
            model = self.models.get(name)
            if model is not None and model.identifier != model_name:
                self.add(path, f"expected an instance of {model_name} for the {structure!r} "
                               f"structure but found {model.label(name)}")


def _parse(data, source: Path, resolve_fmu) -> Scenario:
    raw_problems, order, nonfinite = [], {}, set()
    data = _walk(data, (), raw_problems, order, nonfinite)
    root = load_schema()
    for path, msg in _schema_problems(data, root):
        if path not in nonfinite:
            raw_problems.append((path, msg))

    def position(item):
        path = item[0]
        while path not in order and path:
            path = path[:-1]
        return order.get(path, 0) + (0 if path == item[0] else 0.5)

    raw_problems.sort(key=position)
    use_fmus = not raw_problems
    if resolve_fmu is None:
        from .build import ensure_built

        resolve_fmu = ensure_built
    checker = _Checker(data, source, resolve_fmu, [p for p, _ in raw_problems], use_fmus)
    problems = raw_problems + checker.run()
    if problems:
        raise ScenarioError(source, [Problem(_fmt(p), m) for p, m in problems])
    return _build(data, source, checker)


def _build(d: dict, source: Path, c: _Checker) -> Scenario:
    instances = {n: Instance(n, c.fmus[n][0], c.fmus[n][1], c.params.get(n, {}))
                 for n in c.names}
    exp, coupling = d["experiment"], d["coupling"]
    implicit = {**DEFAULT_IMPLICIT, **(coupling.get("implicit") or {})}
    adaptive = coupling.get("adaptive")
    reference = d.get("reference")
    cp = Coupling(
        algorithm=coupling["algorithm"], step=float(exp["step"]),
        init_sweeps=int(coupling.get("init_sweeps", DEFAULT_INIT_SWEEPS)),
        max_iterations=int(implicit["max_iterations"]), tolerance=float(implicit["tolerance"]),
        method=implicit["method"], reuse_jacobian=bool(implicit["reuse_jacobian"]),
        adaptive=None if adaptive is None else {k: float(adaptive[k])
                                                for k in ("tolerance", "min_step", "max_step")})
    return Scenario(
        name=d["name"], description=d.get("description", ""), source=_abspath(source),
        instances=instances, connections=tuple(c.connections),
        start=float(exp.get("start", DEFAULT_START)), stop=float(exp["stop"]), coupling=cp,
        outputs=tuple(c.outputs), output_dir=c.output_dir()[0], cases=c.cases,
        reference=None if reference is None else {**reference, "drives": list(reference["drives"])},
        optimize=copy.deepcopy(d.get("optimize")), raw=copy.deepcopy(d))
