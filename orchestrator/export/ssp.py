"""SSP 1.0 export of a scenario (``orchestrate export-ssp``) and import for ``orchestrate run``.

The package is a zip with ``SystemStructure.ssd`` and the FMUs under ``resources/``:
components with their connectors, parameter bindings (inline ``ssv:ParameterSet``), the
connections, and a default experiment. What third-party tools need to run it:

* a fixed communication step at which *explicit* coupling is stable: the scenario's step if
  it is, else a round step below the stability limit of :mod:`orchestrator.stability` with a
  margin of 2 (both are printed by the export);
* that step in the Open Simulation Platform's ``FixedStepAlgorithm`` annotation of the default
  experiment (what libcosim reads), and in OMSimulator's ``org.openmodelica`` annotation of the
  system (``oms:SimulationInformation`` with a ``FixedStepMaster``; without it OMSimulator
  refuses the import).

What SSP has no words for (our coupling settings, recorded outputs, reference roles, cases)
travels in ``resources/slewgear/scenario.json``, named by an element-only ``de.slewgear``
annotation, so that the import gives back the same scenario, implicit coupling included.
The ``.ssd`` validates against the SSP 1.0 schemas.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path, PurePosixPath

from ..cosim.stability import explicit_step_limit, stable_export_step
from ..errors import EXIT_USAGE, CoSimulationError
from ..files import atomic_write_bytes, private_temp_dir
from ..fmu.description import read_description
from ..scenario import ScenarioError, load_scenario

__all__ = ["export_ssp", "ssp_to_raw", "main", "NS", "SCENARIO_MEMBER", "ExportedStep"]

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
    "slewgear": "urn:slewgear:ssp:scenario:1",
}
_SLEWGEAR = "de.slewgear.scenario"
SCENARIO_MEMBER = "resources/slewgear/scenario.json"
"""Where the package keeps the scenario settings SSP cannot express."""
for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)


class ExportedStep:
    """The fixed step an export advertises and why.

    Attributes
    ----------
    step : float
        The advertised communication step [s].
    limits : dict
        Explicit-coupling stability limit per algorithm [s] ({} if not computed).
    note : str
        One line for the user: the limits, the step and where it came from.
    """

    def __init__(self, step: float, limits: dict, note: str):
        self.step, self.limits, self.note = step, limits, note


def exported_step(scenario, margin: float = 2.0) -> ExportedStep:
    """The fixed step to advertise for explicit masters (see the module notes)."""
    own = float(scenario.coupling.step)
    try:
        limit = explicit_step_limit(scenario)
    except CoSimulationError as exc:
        return ExportedStep(own, {}, f"explicit-coupling stability limit not computed ({exc}); "
                                     f"advertising the scenario's step {own:g} s")
    span = float(scenario.stop - scenario.start)
    text = ", ".join(f"{a} {h * 1e3:.3g} ms" for a, h in limit.limits.items())
    if own <= limit.limit / margin:
        step, why = own, "the scenario's own step"
    else:
        step, why = stable_export_step(limit.limit, span, margin), \
            f"below the limit with a margin of {margin:g} (the scenario's {own:g} s is not)"
    return ExportedStep(step, dict(limit.limits),
                        f"explicit coupling is stable below {text}; advertising a fixed step of "
                        f"{step * 1e3:.4g} ms, {why}")


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _typed(parent, kind: str, value=None):
    ns = "ssv" if value is not None else "ssc"
    tag = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean",
           "String": "String", "Enumeration": "Integer"}.get(kind, "Real")
    el = ET.SubElement(parent, _q(ns, tag))
    if value is not None:
        el.set("value", str(value).lower() if isinstance(value, bool) else repr(value)
               if isinstance(value, float) else str(value))
    return el


def export_ssp(scenario, path: Path, step: ExportedStep | None = None) -> Path:
    """Write ``scenario`` (a loaded :class:`~orchestrator.scenario.Scenario`) as an SSP file.

    Parameters
    ----------
    scenario : Scenario
        Validated scenario (its FMUs resolved).
    path : Path
        The ``.ssp`` file to write (atomically).
    step : ExportedStep, optional
        The fixed step to advertise; default :func:`exported_step` of the scenario.

    Returns
    -------
    Path
        ``path``.
    """
    step = step if step is not None else exported_step(scenario)
    root = ET.Element(_q("ssd", "SystemStructureDescription"),
                      {"name": scenario.name, "version": "1.0"})
    system = ET.SubElement(root, _q("ssd", "System"), {"name": scenario.name})
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    sources = {}
    for name, inst in scenario.instances.items():
        md = read_description(inst.fmu)
        source = f"resources/{name}_{Path(inst.fmu).name}"
        sources[source] = Path(inst.fmu)
        comp = ET.SubElement(elements, _q("ssd", "Component"),
                             {"name": name, "source": source,
                              "type": "application/x-fmu-sharedlibrary"})
        connectors = ET.SubElement(comp, _q("ssd", "Connectors"))
        for v in md.of_causality("input", "output", "parameter"):
            c = ET.SubElement(connectors, _q("ssd", "Connector"),
                              {"name": v.name, "kind": v.causality})
            _typed(c, v.type)
        if inst.parameters:
            binding = ET.SubElement(ET.SubElement(comp, _q("ssd", "ParameterBindings")),
                                    _q("ssd", "ParameterBinding"))
            values = ET.SubElement(binding, _q("ssd", "ParameterValues"))
            pset = ET.SubElement(values, _q("ssv", "ParameterSet"),
                                 {"version": "1.0", "name": f"{name}_parameters"})
            params = ET.SubElement(pset, _q("ssv", "Parameters"))
            for pname, value in inst.parameters.items():
                p = ET.SubElement(params, _q("ssv", "Parameter"), {"name": pname})
                kind = md.variables[pname].type
                _typed(p, kind, int(value) if kind in ("Integer", "Enumeration")
                       else float(value))
    conns = ET.SubElement(system, _q("ssd", "Connections"))
    for c in scenario.connections:
        ET.SubElement(conns, _q("ssd", "Connection"),
                      {"startElement": c.source, "startConnector": c.source_var,
                       "endElement": c.target, "endConnector": c.target_var})
    # OMSimulator reads the first annotation of the system and needs its own there
    oms = ET.SubElement(ET.SubElement(system, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                        {"type": "org.openmodelica"})
    info = ET.SubElement(ET.SubElement(oms, _q("oms", "Annotations")),
                         _q("oms", "SimulationInformation"))
    ET.SubElement(info, _q("oms", "FixedStepMaster"),
                  {"description": "oms-ma", "stepSize": repr(step.step),
                   "relativeTolerance": "1e-06"})
    exp = ET.SubElement(root, _q("ssd", "DefaultExperiment"),
                        {"startTime": repr(float(scenario.start)),
                         "stopTime": repr(float(scenario.stop))})
    osp_notes = ET.SubElement(exp, _q("ssd", "Annotations"))
    osp = ET.SubElement(osp_notes, _q("ssc", "Annotation"), {"type": "com.opensimulationplatform"})
    ET.SubElement(ET.SubElement(osp, _q("osp", "Algorithm")), _q("osp", "FixedStepAlgorithm"),
                  {"baseStepSize": repr(step.step)})
    # ours beside it (OMSimulator refuses annotations at the top level of the .ssd)
    ours = ET.SubElement(osp_notes, _q("ssc", "Annotation"), {"type": _SLEWGEAR})
    ET.SubElement(ours, _q("slewgear", "Scenario"), {"source": SCENARIO_MEMBER})
    extra = {k: scenario.raw[k] for k in ("coupling", "outputs", "reference", "description",
                                          "cases") if k in scenario.raw}
    extra["experiment"] = {"start": float(scenario.start), "stop": float(scenario.stop),
                           "step": float(scenario.coupling.step)}
    extra["explicit_step_limits"] = step.limits
    ET.indent(root)
    ssd = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.writestr(SCENARIO_MEMBER, json.dumps(extra, indent=2) + "\n")
        for arc, src in sources.items():
            z.write(src, arc)
    return atomic_write_bytes(Path(path), buf.getvalue())


def _value(typed: ET.Element, what: str):
    tag = typed.tag.split("}")[1]
    text = typed.get("value")
    try:
        if tag == "Real":
            return float(text)
        if tag == "Integer":
            return int(text)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected {tag} but found {text!r}") from None
    if tag == "Boolean":
        return text == "true"
    return text


def _json(text: str, what: str) -> dict:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what}: expected JSON but found: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{what}: expected a JSON object but found {type(data).__name__}")
    return data


MAX_UNPACKED = 512 * 2**20
"""Largest total unpacked size of an SSP's members that ``orchestrate run`` accepts [bytes]."""


def _members(z: zipfile.ZipFile, path: Path) -> dict[str, zipfile.ZipInfo]:
    """The archive's members by name, refused when one would land outside or is too large."""
    members, total = {}, 0
    for info in z.infolist():
        name = info.filename
        pure = PurePosixPath(name)
        if (not pure.parts or "\\" in name or pure.is_absolute() or ".." in pure.parts
                or ":" in pure.parts[0]):
            raise ValueError(f"{path}: expected archive members with relative paths inside the "
                             f"archive but found {name!r}")
        total += info.file_size
        if total > MAX_UNPACKED:
            raise ValueError(f"{path}: expected at most {MAX_UNPACKED / 2**20:g} MiB unpacked "
                             f"but the members declare more (at {name!r})")
        members[name] = info
    return members


def _read_xml(data: bytes, what: str) -> ET.Element:
    try:
        return ET.fromstring(data)
    except ET.ParseError as exc:  # also entity expansion bombs, which expat refuses
        raise ValueError(f"{what}: expected well-formed XML but found: {exc}") from None


def ssp_to_raw(path: Path, workdir: Path | None = None) -> tuple[dict, Path]:
    """Read an SSP written by :func:`export_ssp` (or any simple SSP 1.0) into scenario JSON data.

    The archive is untrusted input: member names must stay inside it, their declared sizes add
    up to at most :data:`MAX_UNPACKED`, and each component's ``source`` must be a member. The
    FMUs are extracted into ``workdir``, by default a new private directory
    (:func:`~orchestrator.files.private_temp_dir`, mode 0700, removed when the process ends);
    the returned data refers to them by absolute path.

    Returns
    -------
    raw : dict
        Scenario data for :func:`orchestrator.scenario.parse_scenario`.
    workdir : Path
        Where the FMUs are.

    Raises
    ------
    ValueError
        If the file is not a usable SSP archive; the message says why.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as z:
            members = _members(z, path)
            if "SystemStructure.ssd" not in members:
                raise ValueError(f"{path}: expected SystemStructure.ssd in the archive but "
                                 f"found none")
            root = _read_xml(z.read("SystemStructure.ssd"), f"{path}: SystemStructure.ssd")
            raw, sources, scenario_member = _parse_ssd(root, path)
            for name, source in sources.items():
                if source not in members:
                    raise ValueError(f"{path}: component {name!r}: expected its source to be a "
                                     f"file inside the archive but found {source!r}")
            extra = {}
            if scenario_member is not None:
                if scenario_member not in members:
                    raise ValueError(f"{path}: the {_SLEWGEAR} annotation names "
                                     f"{scenario_member!r}, which is not a file inside the "
                                     f"archive")
                extra = _json(z.read(scenario_member).decode("utf-8", "replace"),
                              f"{path}: {scenario_member}")
            workdir = Path(workdir) if workdir is not None else private_temp_dir("slewgear-ssp-")
            for source in dict.fromkeys(sources.values()):
                z.extract(members[source], workdir)
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise ValueError(f"{path}: expected an SSP (zip) archive but found: {exc}") from None
    for name, source in sources.items():
        raw["instances"][name]["fmu"] = str((workdir / source).resolve())
    if isinstance(extra.get("experiment"), dict) and "step" in extra["experiment"]:
        raw["experiment"]["step"] = extra["experiment"]["step"]  # our step, our coupling
    raw["coupling"] = extra.get("coupling", raw["coupling"])
    for key in ("outputs", "reference", "description", "cases"):
        if key in extra:
            raw[key] = extra[key]
    return raw, workdir


def _parse_ssd(root: ET.Element, path: Path) -> tuple[dict, dict, str | None]:
    """Scenario data of an ``.ssd``, each component's source, and our scenario member."""
    system = root.find(_q("ssd", "System"))
    if system is None:
        raise ValueError(f"{path}: expected an ssd:System in SystemStructure.ssd but found "
                         f"none")
    instances, sources = {}, {}
    for comp in system.iter(_q("ssd", "Component")):
        name, source = comp.get("name"), comp.get("source")
        if not name or not source:
            raise ValueError(f"{path}: expected a name and a source on every ssd:Component")
        params = {}
        for p in comp.iter(_q("ssv", "Parameter")):
            typed = list(p)
            if not p.get("name") or not typed:
                raise ValueError(f"{path}: component {name!r}: expected a named, typed "
                                 f"ssv:Parameter")
            params[p.get("name")] = _value(typed[0], f"{path}: {name}.{p.get('name')}")
        instances[name] = {"fmu": source, "parameters": params}
        sources[name] = source
    connections = [[f"{c.get('startElement')}.{c.get('startConnector')}",
                    f"{c.get('endElement')}.{c.get('endConnector')}"]
                   for c in system.iter(_q("ssd", "Connection"))]
    exp = root.find(_q("ssd", "DefaultExperiment"))
    if exp is None or exp.get("stopTime") is None:
        raise ValueError(f"{path}: expected a DefaultExperiment with a stopTime in "
                         f"SystemStructure.ssd but found none")
    step, scenario_member, legacy = None, None, {}
    for note in root.iter(_q("ssc", "Annotation")):
        fixed = note.find(f".//{_q('osp', 'FixedStepAlgorithm')}")
        if fixed is not None:
            step = _number(fixed.get("baseStepSize"), f"{path}: FixedStepAlgorithm baseStepSize")
        if note.get("type") != _SLEWGEAR:
            continue
        scen = note.find(_q("slewgear", "Scenario"))
        if scen is not None:
            scenario_member = scen.get("source", "")  # a member, checked by the caller
        elif note.text and note.text.strip():  # exports before the scenario member
            legacy = _json(note.text, f"{path}: the {_SLEWGEAR} annotation")
    raw = {"name": root.get("name"), "instances": instances, "connections": connections,
           "experiment": {"start": _number(exp.get("startTime", 0.0), f"{path}: startTime"),
                          "stop": _number(exp.get("stopTime"), f"{path}: stopTime"),
                          "step": step},
           "coupling": {"algorithm": "jacobi"}}
    raw.update({k: v for k, v in legacy.items() if k in ("outputs", "reference",
                                                          "description", "cases")})
    if "coupling" in legacy:
        raw["coupling"] = legacy["coupling"]
    return raw, sources, scenario_member


def _number(text, what: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected a number but found {text!r}") from None


def main(argv=None) -> int:
    """``orchestrate export-ssp SCENARIO OUT.ssp``."""
    p = argparse.ArgumentParser(
        prog="orchestrate export-ssp",
        description="Export a scenario as an SSP 1.0 package: SystemStructure.ssd (components, "
                    "connectors, connections, parameter bindings, default experiment with the "
                    "fixed-step annotations libcosim and OMSimulator read) and the FMUs in "
                    "resources/. The advertised fixed step is stable for explicit (Jacobi or "
                    "Gauss-Seidel) masters: the scenario's own step if it is, else a round step "
                    "below the computed stability limit divided by --margin; both are printed. "
                    "'orchestrate run' accepts the .ssp again, with the scenario's own coupling.")
    p.add_argument("scenario", help="scenario JSON file")
    p.add_argument("out", type=Path, help="the .ssp file to write")
    p.add_argument("--margin", type=float, default=2.0,
                   help="safety factor between the explicit stability limit and the "
                        "advertised step (default 2)")
    args = p.parse_args(argv)
    if not (args.margin >= 1.0):
        print(f"orchestrate export-ssp: --margin: expected a number >= 1 but found "
              f"{args.margin}", file=sys.stderr)
        return EXIT_USAGE
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return EXIT_USAGE
    step = exported_step(scenario, args.margin)
    try:
        export_ssp(scenario, args.out, step)
    except OSError as exc:  # a target that is a directory, a device, unwritable
        print(f"orchestrate export-ssp: {args.out}: cannot write: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"wrote {args.out} ({len(scenario.instances)} components, "
          f"{len(scenario.connections)} connections); {step.note}")
    return 0
