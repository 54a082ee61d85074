"""SSP 1.0 export of a scenario (``orchestrate export-ssp``) and import for ``orchestrate run``.

The package is a zip with ``SystemStructure.ssd`` and the FMUs under ``resources/``: components
with their connectors, parameter bindings (inline ``ssv:ParameterSet``), the connections, and
a default experiment with the Open Simulation Platform's fixed-step annotation (what libcosim
reads) plus a ``de.slewgear`` annotation carrying what SSP has no words for (our coupling
settings, recorded outputs, reference roles), so that the import gives back the same scenario.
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
from pathlib import Path

from fmpy import read_model_description

from .results import atomic_write_bytes

__all__ = ["export_ssp", "ssp_to_raw", "main", "NS"]

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
_SLEWGEAR = "de.slewgear.scenario"
for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)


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


def export_ssp(scenario, path: Path) -> Path:
    """Write ``scenario`` (a loaded :class:`~orchestrator.scenario.Scenario`) as an SSP file.

    Parameters
    ----------
    scenario : Scenario
        Validated scenario (its FMUs resolved).
    path : Path
        The ``.ssp`` file to write (atomically).

    Returns
    -------
    Path
        ``path``.
    """
    root = ET.Element(_q("ssd", "SystemStructureDescription"),
                      {"name": scenario.name, "version": "1.0"})
    system = ET.SubElement(root, _q("ssd", "System"), {"name": scenario.name})
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    sources = {}
    for name, inst in scenario.instances.items():
        md = read_model_description(str(inst.fmu))
        source = f"resources/{name}_{Path(inst.fmu).name}"
        sources[source] = Path(inst.fmu)
        comp = ET.SubElement(elements, _q("ssd", "Component"),
                             {"name": name, "source": source,
                              "type": "application/x-fmu-sharedlibrary"})
        connectors = ET.SubElement(comp, _q("ssd", "Connectors"))
        for v in md.modelVariables:
            if v.causality in ("input", "output", "parameter"):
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
            kinds = {v.name: v.type for v in md.modelVariables}
            for pname, value in inst.parameters.items():
                p = ET.SubElement(params, _q("ssv", "Parameter"), {"name": pname})
                kind = kinds[pname]
                _typed(p, kind, int(value) if kind in ("Integer", "Enumeration")
                       else float(value))
    conns = ET.SubElement(system, _q("ssd", "Connections"))
    for c in scenario.connections:
        ET.SubElement(conns, _q("ssd", "Connection"),
                      {"startElement": c.source, "startConnector": c.source_var,
                       "endElement": c.target, "endConnector": c.target_var})
    exp = ET.SubElement(root, _q("ssd", "DefaultExperiment"),
                        {"startTime": repr(float(scenario.start)),
                         "stopTime": repr(float(scenario.stop))})
    notes = ET.SubElement(exp, _q("ssd", "Annotations"))
    osp = ET.SubElement(notes, _q("ssc", "Annotation"), {"type": "com.opensimulationplatform"})
    ET.SubElement(ET.SubElement(osp, _q("osp", "Algorithm")), _q("osp", "FixedStepAlgorithm"),
                  {"baseStepSize": repr(float(scenario.coupling.step))})
    ours = ET.SubElement(notes, _q("ssc", "Annotation"), {"type": _SLEWGEAR})
    extra = {k: scenario.raw[k] for k in ("coupling", "outputs", "reference", "description",
                                          "cases") if k in scenario.raw}
    ours.text = json.dumps(extra)
    ET.indent(root)
    ssd = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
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
    step, extra = None, {}
    for note in exp.iter(_q("ssc", "Annotation")):
        if note.get("type") == _SLEWGEAR and note.text:
            extra = json.loads(note.text)
        fixed = note.find(f".//{_q('osp', 'FixedStepAlgorithm')}")
        if fixed is not None:
            step = float(fixed.get("baseStepSize"))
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
                    "OSP fixed-step annotation libcosim reads) and the FMUs in resources/. "
                    "'orchestrate run' accepts the .ssp again.")
    p.add_argument("scenario", help="scenario JSON file")
    p.add_argument("out", type=Path, help="the .ssp file to write")
    args = p.parse_args(argv)
    from .scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return 2
    export_ssp(scenario, args.out)
    print(f"wrote {args.out} ({len(scenario.instances)} components, "
          f"{len(scenario.connections)} connections)")
    return 0
