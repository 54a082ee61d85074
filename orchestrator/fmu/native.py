"""The native loader inside every FMU (``fmus/native/slewgear_loader.c``), compiled at build time.

pythonfmu's Linux binary leaves the Python C API undefined: it loads only in a process that
exports it (a Python host). Native FMI hosts (FMIL-based tools, OMSimulator, Dymola, the
libcosim command line) load the FMU with ``dlopen(RTLD_NOW | RTLD_LOCAL)`` into a process
without Python and fail with ``undefined symbol: _Py_NoneStruct``. ``orchestrate build`` so
ships pythonfmu's binary as ``binaries/linux64/<id>.pythonfmu.so`` and puts a small C loader of
ours in its place, ``binaries/linux64/<id>.so``: it loads a shared libpython with
``RTLD_GLOBAL`` when the process has none, then forwards every fmi2 function to pythonfmu's
binary. Its source travels in the FMU's ``sources/``.

The loader is compiled with the system C compiler (``$CC``, else ``cc``). Without one the build
keeps pythonfmu's binary alone and warns (:class:`NativeLoaderWarning`): the FMU then runs in
Python hosts only, or in native hosts with libpython preloaded (``LD_PRELOAD``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

__all__ = ["LOADER_SOURCE", "LIBPYTHON_VARIABLE", "build_libpython",
           "compile_loader", "inner_binary_name", "platform_dir"]

LOADER_SOURCE = Path(__file__).resolve().parents[2] / "fmus" / "native" / "slewgear_loader.c"
"""The loader's C source (one file, no dependency beyond libc, libdl and libpthread)."""

LIBPYTHON_VARIABLE = "SLEWGEAR_LIBPYTHON"
"""Environment variable that names the libpython a native host should load."""


def platform_dir() -> str | None:
    """The FMI 2.0 platform folder the loader is built for (``linux64``), or None elsewhere."""
    if sys.platform.startswith("linux") and sys.maxsize > 2**32:
        return "linux64"
    return None


def inner_binary_name(model: str) -> str:
    """File name of pythonfmu's binary beside the loader, for model identifier ``model``."""
    return f"{model}.pythonfmu.so"


def build_libpython() -> str:
    """Absolute path of the building interpreter's shared libpython, or "" if it has none."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return ""
    name = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    for folder in (sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LIBPL")):
        if folder and name and (Path(folder) / name).is_file():
            return str(Path(folder) / name)
    return ""


def _c_string(text: str) -> str:
    return json.dumps(text)  # a valid C string literal for any path without control characters


def compile_loader(model: str) -> tuple[bytes | None, str]:
    """Compile the loader for FMU ``model``.

    Parameters
    ----------
    model : str
        The FMU's model identifier (names pythonfmu's binary beside the loader).

    Returns
    -------
    binary : bytes or None
        The shared library, or None if it could not be built here.
    why : str
        Empty on success, else why not (no C compiler, not Linux 64-bit, compiler errors).
    """
    if platform_dir() is None:
        return None, f"the native loader is built for linux64 only, not {sys.platform}"
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        return None, f"no C compiler found (CC={cc!r})"
    with tempfile.TemporaryDirectory(prefix="slewgear-loader-") as tmp:
        src = Path(tmp) / LOADER_SOURCE.name
        shutil.copyfile(LOADER_SOURCE, src)
        cmd = [cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-Wall",
               f"-DPYTHONFMU_BINARY={_c_string(inner_binary_name(model))}",
               f"-DSLEWGEAR_BUILD_LIBPYTHON={_c_string(build_libpython())}",
               f"-DSLEWGEAR_PY_MINOR={sys.version_info.minor}",
               "-o", "loader.so", src.name, "-ldl", "-lpthread"]
        try:  # relative names: the binary does not depend on the temporary directory
            proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, timeout=120)
        except (OSError, subprocess.TimeoutExpired) as exc:
            return None, f"{cc} failed: {exc}"
        out = Path(tmp) / "loader.so"
        if proc.returncode != 0 or not out.is_file():
            return None, f"{cc} failed:\n{proc.stdout}{proc.stderr}"
        return out.read_bytes(), ""
