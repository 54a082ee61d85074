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
import hashlib
import io
import json
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path, PurePosixPath

from ..cosim.stability import explicit_step_limit, stable_export_step
from ..errors import CoSimulationError
from ..files import atomic_write_bytes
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


def _value(typed: ET.Element):
    tag = typed.tag.split("}")[1]
    text = typed.get("value")
    if tag == "Real":
        return float(text)
    if tag == "Integer":
        return int(text)
    if tag == "Boolean":
        return text == "true"
    return text


def _member(workdir: Path, name: str, path: Path) -> str:
    """Text of archive member ``name``, refusing names that leave the archive."""
    pure = PurePosixPath(name)
    if not name or pure.is_absolute() or ".." in pure.parts:
        raise ValueError(f"{path}: the {_SLEWGEAR} annotation names {name!r}, which is not a "
                         f"file inside the archive")
    try:
        return (workdir / pure).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read {name} from the archive: {exc}") from None


def _json(text: str, what: str) -> dict:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what}: expected JSON but found: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{what}: expected a JSON object but found {type(data).__name__}")
    return data


def ssp_to_raw(path: Path, workdir: Path | None = None) -> tuple[dict, Path]:
    """Read an SSP written by :func:`export_ssp` (or any simple SSP 1.0) into scenario JSON data.

    The FMUs are extracted into ``workdir`` (by default a directory in the system's temporary
    directory named after the archive's SHA-256, reused by later runs of the same file); the
    returned data refers to them by absolute path.

    Returns
    -------
    raw : dict
        Scenario data for :func:`orchestrator.scenario.parse_scenario`.
    workdir : Path
        Where the FMUs are.

    Raises
    ------
    ValueError
        If the file is not an SSP archive with a ``SystemStructure.ssd``.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
        if workdir is None:
            digest = hashlib.sha256(data).hexdigest()[:16]
            workdir = Path(tempfile.gettempdir()) / f"slewgear-ssp-{digest}"
        workdir = Path(workdir)
        if not (workdir / "SystemStructure.ssd").exists():
            partial = Path(tempfile.mkdtemp(prefix="slewgear-ssp-"))
            with zipfile.ZipFile(path) as z:
                z.extractall(partial)
            shutil.rmtree(workdir, ignore_errors=True)
            partial.replace(workdir)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ValueError(f"{path}: expected an SSP (zip) archive but found: {exc}") from None
    ssd_path = workdir / "SystemStructure.ssd"
    if not ssd_path.exists():
        raise ValueError(f"{path}: expected SystemStructure.ssd in the archive but found none")
    root = ET.parse(ssd_path).getroot()
    system = root.find(_q("ssd", "System"))
    instances = {}
    for comp in system.iter(_q("ssd", "Component")):
        params = {}
        for p in comp.iter(_q("ssv", "Parameter")):
            params[p.get("name")] = _value(list(p)[0])
        instances[comp.get("name")] = {"fmu": str((workdir / comp.get("source")).resolve()),
                                       "parameters": params}
    connections = [[f"{c.get('startElement')}.{c.get('startConnector')}",
                    f"{c.get('endElement')}.{c.get('endConnector')}"]
                   for c in system.iter(_q("ssd", "Connection"))]
    exp = root.find(_q("ssd", "DefaultExperiment"))
    if exp is None or exp.get("stopTime") is None:
        raise ValueError(f"{path}: expected a DefaultExperiment with a stopTime in "
                         f"SystemStructure.ssd but found none")
    step, extra = None, {}
    for note in exp.iter(_q("ssc", "Annotation")):
        fixed = note.find(f".//{_q('osp', 'FixedStepAlgorithm')}")
        if fixed is not None:
            step = float(fixed.get("baseStepSize"))
        if note.get("type") == _SLEWGEAR and note.text and note.text.strip():
            extra = _json(note.text, f"{path}: the {_SLEWGEAR} annotation")  # before 0.2
    for note in root.iter(_q("ssc", "Annotation")):
        scen = note.find(_q("slewgear", "Scenario"))
        if note.get("type") == _SLEWGEAR and scen is not None:
            extra = _json(_member(workdir, scen.get("source", ""), path), f"{path}: "
                          f"{scen.get('source')}")
    if isinstance(extra.get("experiment"), dict) and "step" in extra["experiment"]:
        step = extra["experiment"]["step"]  # our own step, with our own coupling
    raw = {"name": root.get("name"), "instances": instances, "connections": connections,
           "experiment": {"start": float(exp.get("startTime", 0.0)),
                          "stop": float(exp.get("stopTime")), "step": step},
           "coupling": extra.get("coupling", {"algorithm": "jacobi"})}
    for key in ("outputs", "reference", "description", "cases"):
        if key in extra:
            raw[key] = extra[key]
    return raw, workdir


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

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return 2
    step = exported_step(scenario, args.margin)
    export_ssp(scenario, args.out, step)
    print(f"wrote {args.out} ({len(scenario.instances)} components, "
          f"{len(scenario.connections)} connections); {step.note}")
    return 0
