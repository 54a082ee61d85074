"""Build the slewgear FMUs with pythonfmu, reproducibly (``orchestrate build``).

Each FMU is built in its own Python process (pythonfmu imports the slave script by module name,
and two builds in one process can pick up each other's modules), from its facade script with the
``slewgear_fmi`` glue inlined (see :func:`inline_glue`), bundling the ``slewgear`` physics
package into ``resources/``. The model description is then
completed, and the archive rewritten deterministically:

* ``<Outputs>`` get ``dependencies`` from each component's feedthrough table (the beams declare
  none, so a master can order Gauss-Seidel sweeps from the model structure);
* ``<UnitDefinitions>`` and a ``unit`` on every Real variable (pythonfmu has no unit attribute),
  and ``min`` / ``max`` where a port declares its range;
* on Linux, pythonfmu's binary moves to ``binaries/linux64/<id>.pythonfmu.so`` and the native
  loader of :mod:`orchestrator.native` (compiled here, its source in ``sources/``) takes its
  place, so that native FMI hosts without Python load the FMU; it is compiled with the table
  of the model's variables (``sources/slewgear_variables.h``, generated from the model
  description), against which it checks every get/set call, and it checks the FMI 2.0
  co-simulation state machine and the GUID; without a C compiler the build warns and keeps
  pythonfmu's binary alone;
* the GUID becomes a hash of the archive's content and ``generationDateAndTime`` a fixed date
  (``SOURCE_DATE_EPOCH`` if set), and zip entries are sorted with fixed timestamps, so the same
  sources always give byte-identical FMUs. The GUID is also written to
  ``resources/slewgear_guid.txt`` (not hashed), where the native loader compares it with the
  host's at ``fmi2Instantiate``.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import hashlib
import io
import json
import os
import subprocess
import sys
import tempfile
import uuid
import warnings
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

import slewgear
from slewgear.components import COMPONENTS

from ..errors import BuildError, NativeLoaderWarning
from ..files import atomic_write_bytes, lock_file
from ..shipped import CHECKOUT, default_fmu_dir, facades_dir
from .native import (
    LOADER_SOURCE,
    VARIABLES_HEADER,
    compile_loader,
    inner_binary_name,
    platform_dir,
    variables_header,
    variables_of,
)

__all__ = ["FmuSpec", "FMUS", "build_fmu", "build_all", "ensure_built",
           "default_build_dir", "main"]

FMU_SOURCES = facades_dir()
_ZIP_DATE = (2026, 1, 1, 0, 0, 0)
GUID_FILE = "resources/slewgear_guid.txt"
"""The GUID again, where the native loader checks the host's (outside the content hash)."""


@dataclass(frozen=True)
class FmuSpec:
    """One FMU: its model identifier and the facade script that defines it."""

    model: str
    script: Path

    @property
    def filename(self) -> str:
        """File name of the built FMU."""
        return f"{self.model}.fmu"


FMUS = (
    FmuSpec("MotorGear", FMU_SOURCES / "motor_gear" / "slewgear_motor_gear.py"),
    FmuSpec("FlexBeam", FMU_SOURCES / "flex_beam" / "slewgear_flex_beam.py"),
    FmuSpec("ArticulatedBeam", FMU_SOURCES / "flex_beam" / "slewgear_articulated_beam.py"),
    FmuSpec("Controller", FMU_SOURCES / "controller" / "slewgear_controller.py"),
    FmuSpec("ArticulatedController",
            FMU_SOURCES / "controller" / "slewgear_articulated_controller.py"),
    FmuSpec("Setpoint", FMU_SOURCES / "reference" / "slewgear_setpoint.py"),
)
"""Every FMU the project ships, by model identifier."""


def default_build_dir() -> Path:
    """Where built-in FMUs live.

    ``$SLEWGEAR_FMU_DIR`` if set, else ``build/fmus`` in a checkout, else the user's cache
    (:func:`orchestrator.shipped.default_fmu_dir`); ``orchestrate build`` writes there and
    scenarios naming a built-in model use it.
    """
    return default_fmu_dir()


_BUILD_ONE = """
import sys
from pythonfmu import FmuBuilder
script, dest, *project = sys.argv[1:]
FmuBuilder.build_FMU(script, dest=dest, project_files=project, canGetAndSetFMUstate=True,
                     canSerializeFMUstate=True, needsExecutionTool=True)
import pythonfmu
print(pythonfmu.__file__)
"""


def build_fmu(spec: FmuSpec, out_dir: Path) -> Path:
    """Build one FMU into ``out_dir`` and complete its model description.

    Parameters
    ----------
    spec : FmuSpec
        Which FMU.
    out_dir : Path
        Destination directory (created if needed).

    Returns
    -------
    Path
        The FMU file.

    Raises
    ------
    BuildError
        If pythonfmu fails.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / spec.filename
    physics = _physics_dir()
    with tempfile.TemporaryDirectory(prefix="slewgear-build-") as tmp:
        script = Path(tmp) / "src" / spec.script.name
        script.parent.mkdir()
        script.write_text(inline_glue(spec.script.read_text()))
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(physics.parent), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        proc = subprocess.run(
            [sys.executable, "-c", _BUILD_ONE, str(script), tmp, str(physics)],
            capture_output=True, text=True, env=env, cwd=tmp)
        built = Path(tmp) / spec.filename
        if proc.returncode != 0 or not built.exists():
            raise BuildError(f"building {spec.filename} failed:\n{proc.stdout}{proc.stderr}")
        with zipfile.ZipFile(built) as zf:
            binaries = [n for n in zf.namelist() if n.startswith("binaries/")]
        if not binaries:
            raise BuildError(f"building {spec.filename}: pythonfmu wrote no binaries (it ran "
                             f"from {proc.stdout.strip() or 'an unknown copy'}):\n"
                             f"{proc.stderr}")
        data = _finish(built.read_bytes(), COMPONENTS[spec.model], spec.model)
    atomic_write_bytes(target, data)  # a temporary name of its own: builders never collide
    return target


GLUE = FMU_SOURCES / "slewgear_fmi.py"
_GLUE_IMPORT = "from slewgear_fmi import ComponentSlave\n"


def inline_glue(facade: str) -> str:
    """Replace the facade's import of :mod:`slewgear_fmi` by the glue's source.

    pythonfmu 0.7 needs the slave's whole class hierarchy in the slave module (see
    ``fmus/slewgear_fmi.py``).
    """
    if facade.count(_GLUE_IMPORT) != 1:
        raise BuildError(f"a facade script must contain the line {_GLUE_IMPORT.strip()!r} once")
    return facade.replace(_GLUE_IMPORT, "\n" + GLUE.read_text() + "\n")


def _physics_dir() -> Path:
    """The ``slewgear`` sources to bundle: the checkout's, never a copy on ``sys.path``.

    A process that has run a pythonfmu FMU in-process may have imported ``slewgear`` (and
    ``pythonfmu``) from that FMU's extracted resources; building from there bundled the
    FMU's own pythonfmu copy, which has no binaries, and wrote FMUs without them.
    """
    checkout = CHECKOUT / "slewgear"
    if (checkout / "__init__.py").is_file():
        return checkout
    return Path(slewgear.__file__).resolve().parent


def _sources_mtime() -> float:
    physics = _physics_dir()
    files = [*physics.glob("*.py"), *FMU_SOURCES.rglob("*.py"), *FMU_SOURCES.rglob("*.c"),
             Path(__file__), Path(__file__).with_name("native.py")]
    return max(f.stat().st_mtime for f in files)


def ensure_built(model: str, out_dir: Path | None = None) -> Path:
    """Path of a built-in FMU, building it first if it is missing or older than its sources.

    A build on demand takes seconds: it is announced by one line on stderr,
    ``building X.fmu into DIR (first use) ...`` (``sources changed`` for a rebuild).

    Parameters
    ----------
    model : str
        Model identifier, one of :data:`FMUS`.
    out_dir : Path, optional
        Build directory (default :func:`default_build_dir`).

    Raises
    ------
    KeyError
        If ``model`` is not a built-in FMU.
    """
    specs = {s.model: s for s in FMUS}
    spec = specs[model]
    out_dir = Path(out_dir) if out_dir is not None else default_build_dir()
    path = out_dir / spec.filename

    def stale():
        return not path.exists() or path.stat().st_mtime < _sources_mtime()

    if stale():
        out_dir.mkdir(parents=True, exist_ok=True)
        with _build_lock(out_dir):  # several processes starting at once build it once
            if stale():
                why = "sources changed" if path.exists() else "first use"
                print(f"building {spec.filename} into {out_dir} ({why}) ...", file=sys.stderr,
                      flush=True)
                build_fmu(spec, out_dir)
    return path


@contextlib.contextmanager
def _build_lock(out_dir: Path):
    """Exclusive lock on ``out_dir/.build.lock`` while building (POSIX; none elsewhere)."""
    with open(out_dir / ".build.lock", "a") as fh:
        lock_file(fh)  # released when the file closes
        yield


def build_all(out_dir: Path | None = None, models=None) -> list[Path]:
    """Build every FMU (or those named in ``models``) into ``out_dir``.

    Returns
    -------
    list of Path
        The FMU files, in the order of :data:`FMUS`.
    """
    out_dir = Path(out_dir) if out_dir is not None else default_build_dir()
    wanted = set(models) if models else None
    unknown = (wanted or set()) - {s.model for s in FMUS}
    if unknown:
        raise ValueError(f"models: expected some of {[s.model for s in FMUS]} but found "
                         f"{sorted(unknown)}")
    return [build_fmu(s, out_dir) for s in FMUS if wanted is None or s.model in wanted]


def _finish(fmu_bytes: bytes, component, model: str) -> bytes:
    """Add the native loader, complete the model description, rewrite deterministically."""
    with zipfile.ZipFile(io.BytesIO(fmu_bytes)) as zin:
        entries = {i.filename: zin.read(i.filename) for i in zin.infolist() if not i.is_dir()
                   and "__pycache__/" not in i.filename and not i.filename.endswith(".pyc")}
    _add_native_loader(entries, model)
    content = hashlib.sha256()
    for name in sorted(entries):
        if name != "modelDescription.xml":
            content.update(name.encode() + b"\0" + entries[name])
    xml = _complete_model_description(entries["modelDescription.xml"], component,
                                      content.hexdigest())
    entries["modelDescription.xml"] = xml
    # for the native loader's GUID check; written after the hash, so it is not part of it
    entries[GUID_FILE] = ET.fromstring(xml).get("guid").encode()
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as zout:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zout.writestr(info, entries[name])
    return out.getvalue()


def _add_native_loader(entries: dict, model: str) -> None:
    """Put the native loader in front of pythonfmu's Linux binary (see :mod:`.native`)."""
    platform = platform_dir()
    binary = f"binaries/{platform}/{model}.so" if platform else None
    if binary is None or binary not in entries:
        return
    variables = variables_of(entries["modelDescription.xml"])  # value references are final
    loader, why = compile_loader(model, variables)
    if loader is None:
        warnings.warn(f"{model}.fmu: {why}; it keeps pythonfmu's binary, which native FMI "
                      f"hosts load only with libpython preloaded (LD_PRELOAD)",
                      NativeLoaderWarning, stacklevel=3)
        return
    entries[f"binaries/{platform}/{inner_binary_name(model)}"] = entries.pop(binary)
    entries[binary] = loader
    entries[f"sources/{LOADER_SOURCE.name}"] = LOADER_SOURCE.read_bytes()
    entries[f"sources/{VARIABLES_HEADER}"] = variables_header(model, variables).encode()


def _complete_model_description(xml: bytes, component, content_hash: str) -> bytes:
    root = ET.fromstring(xml)
    ports = {p.name: p for p in component.ports}
    # deterministic identity and date
    identity = f"slewgear:{root.get('modelName')}:{content_hash}"
    root.set("guid", "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, identity)) + "}")
    epoch = int(os.environ.get("SOURCE_DATE_EPOCH", "1767225600"))  # 2026-01-01
    stamp = datetime.datetime.fromtimestamp(epoch, datetime.UTC)
    root.set("generationDateAndTime", stamp.strftime("%Y-%m-%dT%H:%M:%SZ"))
    variables = root.find("ModelVariables")
    index = {}
    units = []
    for i, sv in enumerate(variables.findall("ScalarVariable"), start=1):
        name = sv.get("name")
        index[name] = i
        port = ports[name]
        typed = sv.find("Real") if sv.find("Real") is not None else sv.find("Integer")
        if sv.find("Real") is not None and port.unit != "1":
            typed.set("unit", port.unit)
            if port.unit not in units:
                units.append(port.unit)
        for attr in ("min", "max"):
            bound = getattr(port, attr)
            if bound is not None and typed is not None:
                typed.set(attr, f"{bound:.16g}" if port.type == "Real" else str(int(bound)))
    if units:
        defs = ET.Element("UnitDefinitions")
        for unit in units:
            ET.SubElement(defs, "Unit", name=unit)
        # UnitDefinitions come right after CoSimulation (before LogCategories) in the schema
        pos = list(root).index(root.find("CoSimulation")) + 1
        root.insert(pos, defs)
    if root.find("DefaultExperiment") is None:
        start, stop, step = component.default_experiment
        exp = ET.Element("DefaultExperiment", startTime=repr(float(start)),
                         stopTime=repr(float(stop)), stepSize=repr(float(step)))
        # DefaultExperiment comes right before VendorAnnotations / ModelVariables
        root.insert(list(root).index(root.find("ModelVariables")), exp)
    outputs = root.find("ModelStructure/Outputs")
    if outputs is not None:
        by_index = {v: k for k, v in index.items()}
        for unknown in outputs.findall("Unknown"):
            name = by_index[int(unknown.get("index"))]
            deps = component.feedthrough.get(name)
            if deps is not None:
                unknown.set("dependencies", " ".join(str(index[d]) for d in deps))
                if deps:
                    unknown.set("dependenciesKind", " ".join("dependent" for _ in deps))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def main(argv=None) -> int:
    """``orchestrate build [--out DIR] [MODEL ...]``: build the FMUs.

    Returns
    -------
    int
        0 on success, 1 if a build failed, 2 on bad usage.
    """
    parser = argparse.ArgumentParser(
        prog="orchestrate build",
        description="Build the slewgear FMUs (FMI 2.0 co-simulation, pythonfmu) reproducibly: "
                    "the same sources give byte-identical FMUs. Each bundles the slewgear "
                    "package; running one needs a Python with numpy and scipy on the host.")
    parser.add_argument("models", nargs="*", metavar="MODEL",
                        help=f"which FMUs (default all): {', '.join(s.model for s in FMUS)}")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"output directory (default {default_build_dir()})")
    parser.add_argument("--json", action="store_true", help="print the built paths as JSON")
    parser.add_argument("--fmi", choices=("2", "3", "all"), default="2",
                        help="FMI version: 2 (default, co-simulation, DIR), 3 (FMI 3.0 "
                             "co-simulation + model exchange, pythonfmu3, DIR/fmi3) or all")
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", NativeLoaderWarning)
            paths = [] if args.fmi == "3" else build_all(args.out, args.models or None)
            if args.fmi != "2":
                from .build3 import build_all3  # pythonfmu3: needed by --fmi 3 only

                paths += build_all3(None if args.out is None else args.out / "fmi3",
                                    args.models or None)
        for w in caught:
            print(f"orchestrate build: warning: {w.message}", file=sys.stderr)
    except ValueError as exc:
        print(f"orchestrate build: error: {exc}", file=sys.stderr)
        return 2
    except BuildError as exc:
        print(f"orchestrate build: error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps([str(p) for p in paths]))
    else:
        for p in paths:
            print(f"built {p}")
    return 0
