"""Build the FMI 3.0 variants of the slewgear FMUs with pythonfmu3 (``orchestrate build --fmi 3``).

Each of the five FMUs of :data:`orchestrator.fmu.build.FMUS` has an FMI 3.0 twin that offers
Co-Simulation and Model Exchange in one archive, built from ``fmus/fmi3/`` (one facade per FMU
over the same :mod:`slewgear.components` component, and the shared glue
``fmus/fmi3/slewgear_fmi3.py``, which completes the model description itself: units, ranges,
state nominals and the dependencies of outputs and derivatives). As for FMI 2.0, each FMU is
built in its own Python process and bundles the ``slewgear`` package and the glue in
``resources/``; the archive is then rewritten deterministically (an ``instantiationToken``
hashed from the content, a fixed ``generationDateAndTime``, sorted entries with fixed
timestamps), so the same sources give byte-identical FMUs.

They go to ``<build dir>/fmi3/<Model>.fmu`` (the FMI 2.0 FMUs keep ``<build dir>/<Model>.fmu``,
the default product). On Linux, pythonfmu3's binary moves to
``binaries/x86_64-linux/<id>.pythonfmu.so`` and the FMI 3.0 native loader
(``fmus/native/slewgear_loader3.c``, compiled here, its source in ``sources/``) takes its place,
as for FMI 2.0 (:mod:`.native`): native FMI 3.0 hosts without Python then load the FMU. The
instantiation token is also written to ``resources/slewgear_token.txt`` (outside the content
hash), where the loader compares it with the host's. Without a C compiler the FMU keeps
pythonfmu3's binary alone, with a :class:`~orchestrator.errors.NativeLoaderWarning`.
"""

from __future__ import annotations

import datetime
import hashlib
import io
import os
import re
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

from ..errors import BuildError, NativeLoaderWarning
from ..files import atomic_write_bytes
from ..shipped import CHECKOUT, facades_dir
from .build import default_build_dir
from .native import compile_loader, inner_binary_name

__all__ = ["Fmu3Spec", "FMUS3", "FMI3_SOURCES", "LOADER3_SOURCE", "PLATFORM3", "TOKEN_FILE",
           "build_fmu3", "build_all3", "compile_loader3", "ensure_built3", "default_build_dir3"]

FMI3_SOURCES = facades_dir() / "fmi3"
GLUE3 = FMI3_SOURCES / "slewgear_fmi3.py"
LOADER3_SOURCE = facades_dir() / "native" / "slewgear_loader3.c"
"""The FMI 3.0 loader's C source (one file, no dependency beyond libc, libdl and libpthread)."""
PLATFORM3 = "x86_64-linux"
"""The FMI 3.0 platform folder the loader is built for."""
TOKEN_FILE = "resources/slewgear_token.txt"
"""The instantiation token again, where the loader checks the host's (outside the hash)."""
_ZIP_DATE = (2026, 1, 1, 0, 0, 0)


@dataclass(frozen=True)
class Fmu3Spec:
    """One FMI 3.0 FMU: its model identifier and the facade script that defines it."""

    model: str
    script: Path

    @property
    def filename(self) -> str:
        """File name of the built FMU."""
        return f"{self.model}.fmu"


FMUS3 = tuple(Fmu3Spec(model, FMI3_SOURCES / f"slewgear3_{stem}.py") for model, stem in (
    ("MotorGear", "motor_gear"), ("FlexBeam", "flex_beam"),
    ("ArticulatedBeam", "articulated_beam"), ("Controller", "controller"),
    ("ArticulatedController", "articulated_controller")))
"""Every FMI 3.0 FMU, by model identifier (the same five as FMI 2.0)."""


def default_build_dir3() -> Path:
    """Where the FMI 3.0 FMUs live: ``fmi3/`` inside :func:`~.build.default_build_dir`."""
    return default_build_dir() / "fmi3"


_BUILD_ONE = """
import sys
from pythonfmu3 import FmuBuilder
script, dest, *project = sys.argv[1:]
FmuBuilder.build_FMU(script, dest=dest, project_files=project, needsExecutionTool=True,
                     canGetAndSetFMUState=True, canSerializeFMUState=True,
                     canHandleVariableCommunicationStepSize=True,
                     needsCompletedIntegratorStep=False)
"""


def physics_dir() -> Path:
    """The ``slewgear`` sources to bundle: the checkout's, else the installed package's."""
    checkout = CHECKOUT / "slewgear"
    if (checkout / "__init__.py").is_file():
        return checkout
    return Path(slewgear.__file__).resolve().parent


def build_fmu3(spec: Fmu3Spec, out_dir: Path) -> Path:
    """Build one FMI 3.0 FMU into ``out_dir``.

    Parameters
    ----------
    spec : Fmu3Spec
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
        If pythonfmu3 is missing or fails.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    physics = physics_dir()
    with tempfile.TemporaryDirectory(prefix="slewgear-build3-") as tmp:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(physics.parent), str(FMI3_SOURCES), env.get("PYTHONPATH", "")]
        ).rstrip(os.pathsep)
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        proc = subprocess.run(
            [sys.executable, "-c", _BUILD_ONE, str(spec.script), tmp, str(GLUE3), str(physics)],
            capture_output=True, text=True, env=env, cwd=tmp)
        built = Path(tmp) / spec.filename
        if proc.returncode != 0 or not built.exists():
            raise BuildError(f"building the FMI 3.0 {spec.filename} failed (pythonfmu3 is "
                             f"needed: pip install pythonfmu3):\n{proc.stdout}{proc.stderr}")
        data = finish3(built.read_bytes())
    return atomic_write_bytes(out_dir / spec.filename, data)


def finish3(fmu_bytes: bytes) -> bytes:
    """Add the native loader, a content-hashed token and a fixed date; rewrite deterministically."""
    with zipfile.ZipFile(io.BytesIO(fmu_bytes)) as zin:
        entries = {i.filename: zin.read(i.filename) for i in zin.infolist() if not i.is_dir()
                   and "__pycache__/" not in i.filename and not i.filename.endswith(".pyc")}
    root = ET.fromstring(entries["modelDescription.xml"])
    _add_native_loader3(entries, root.find("ModelExchange").get("modelIdentifier"))
    content = hashlib.sha256()
    for name in sorted(entries):
        if name != "modelDescription.xml":
            content.update(name.encode() + b"\0" + entries[name])
    identity = f"slewgear-fmi3:{root.get('modelName')}:{content.hexdigest()}"
    token = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, identity)) + "}"
    root.set("instantiationToken", token)
    epoch = int(os.environ.get("SOURCE_DATE_EPOCH", "1767225600"))  # 2026-01-01
    stamp = datetime.datetime.fromtimestamp(epoch, datetime.UTC)
    root.set("generationDateAndTime", stamp.strftime("%Y-%m-%dT%H:%M:%SZ"))
    ET.indent(root)
    entries["modelDescription.xml"] = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    entries[TOKEN_FILE] = token.encode()  # after the hash: not part of it
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as zout:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zout.writestr(info, entries[name])
    return out.getvalue()


def compile_loader3(model: str) -> tuple[bytes | None, str]:
    """Compile the FMI 3.0 native loader for FMU ``model``.

    Parameters
    ----------
    model : str
        The FMU's model identifier (names pythonfmu3's binary beside the loader).

    Returns
    -------
    binary : bytes or None
        The shared library, or None if it could not be built here.
    why : str
        Empty on success, else why not (no C compiler, not Linux x86-64, compiler errors).
    """
    if not (sys.platform.startswith("linux") and sys.maxsize > 2**32):
        return None, f"the native loader is built for {PLATFORM3} only, not {sys.platform}"
    return compile_loader(model, source=LOADER3_SOURCE)


def _add_native_loader3(entries: dict, model: str) -> None:
    """Put the FMI 3.0 loader in front of pythonfmu3's Linux binary."""
    binary = f"binaries/{PLATFORM3}/{model}.so"
    if binary not in entries:
        return
    loader, why = compile_loader3(model)
    if loader is None:
        warnings.warn(f"FMI 3.0 {model}.fmu: {why}; it keeps pythonfmu3's binary, which native "
                      f"FMI hosts load only with libpython preloaded (LD_PRELOAD)",
                      NativeLoaderWarning, stacklevel=4)
        return
    entries[f"binaries/{PLATFORM3}/{inner_binary_name(model)}"] = entries.pop(binary)
    entries[binary] = loader
    entries[f"sources/{LOADER3_SOURCE.name}"] = LOADER3_SOURCE.read_bytes()


def _sources_mtime() -> float:
    files = [*physics_dir().glob("*.py"), *FMI3_SOURCES.glob("*.py"), Path(__file__),
             LOADER3_SOURCE]
    return max(f.stat().st_mtime for f in files)


def ensure_built3(model: str, out_dir: Path | None = None) -> Path:
    """Path of a built FMI 3.0 FMU, building it first if missing or older than its sources.

    A build on demand is announced by one line on stderr, as for FMI 2.0.

    Raises
    ------
    KeyError
        If ``model`` is not a built-in FMU.
    """
    spec = {s.model: s for s in FMUS3}[model]
    out_dir = Path(out_dir) if out_dir is not None else default_build_dir3()
    path = out_dir / spec.filename
    if not path.exists() or path.stat().st_mtime < _sources_mtime():
        why = "sources changed" if path.exists() else "first use"
        print(f"building the FMI 3.0 {spec.filename} into {out_dir} ({why}) ...",
              file=sys.stderr, flush=True)
        build_fmu3(spec, out_dir)
    return path


def build_all3(out_dir: Path | None = None, models=None) -> list[Path]:
    """Build every FMI 3.0 FMU (or those named in ``models``) into ``out_dir``.

    Returns
    -------
    list of Path
        The FMU files, in the order of :data:`FMUS3`.

    Raises
    ------
    ValueError
        If ``models`` names an unknown model.
    """
    out_dir = Path(out_dir) if out_dir is not None else default_build_dir3()
    wanted = set(models) if models else None
    unknown = (wanted or set()) - {s.model for s in FMUS3}
    if unknown:
        raise ValueError(f"models: expected some of {[s.model for s in FMUS3]} but found "
                         f"{sorted(unknown)}")
    return [build_fmu3(s, out_dir) for s in FMUS3 if wanted is None or s.model in wanted]


def fmi_version_of(path: Path) -> str:
    """The ``fmiVersion`` of an FMU's model description (``""`` if it cannot be read)."""
    try:
        with zipfile.ZipFile(path) as zf:
            head = zf.read("modelDescription.xml")[:2000].decode("utf-8", "replace")
    except (OSError, KeyError, zipfile.BadZipFile):
        return ""
    found = re.search(r'fmiVersion="([^"]*)"', head)
    return found.group(1) if found else ""
