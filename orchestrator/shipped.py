"""What the project ships beside its code: the FMU facade scripts and the scenarios.

In a checkout (and so in an editable install) they are the checkout's ``fmus/`` and
``scenarios/``. A wheel or an sdist carries them as package data in ``orchestrator/_shipped/``
(``setup.py`` copies them there when the package is built), so an installed slewgear builds
its FMUs and runs the shipped scenarios from any working directory. Built-in FMUs go to
``build/fmus`` in a checkout, else to the user's cache (``$XDG_CACHE_HOME/slewgear/<version>``);
``$SLEWGEAR_FMU_DIR`` overrides both.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from slewgear import __version__

__all__ = ["CHECKOUT", "in_checkout", "facades_dir", "scenarios_dir", "shipped_scenarios",
           "resolve_scenario", "default_fmu_dir", "default_work_dir", "describe",
           "scenarios_main"]

CHECKOUT = Path(__file__).resolve().parents[1]
"""The directory above the ``orchestrator`` package: a checkout, or site-packages."""

_PACKAGED = Path(__file__).resolve().parent / "_shipped"


def in_checkout() -> bool:
    """True when running from a checkout of the project (editable install or PYTHONPATH)."""
    return (CHECKOUT / "pyproject.toml").is_file() and (CHECKOUT / "fmus").is_dir()


def _root(name: str) -> Path:
    return CHECKOUT / name if in_checkout() else _PACKAGED / name


def facades_dir() -> Path:
    """The FMU facade scripts (``motor_gear/``, ``flex_beam/``, ``controller/``, ``native/``)."""
    return _root("fmus")


def scenarios_dir() -> Path:
    """The shipped scenario files."""
    return _root("scenarios")


def shipped_scenarios() -> dict[str, Path]:
    """Shipped scenario name (file name without ``.json``) -> file, sorted by name."""
    folder = scenarios_dir()
    return {p.stem: p for p in sorted(folder.glob("*.json"))} if folder.is_dir() else {}


def resolve_scenario(arg) -> Path:
    """``arg`` as a scenario file: a path that exists, else a shipped scenario's name.

    ``single_beam_optimal`` and ``single_beam_optimal.json`` name the shipped file when no
    such file exists where the command runs; anything else is returned as given (the loader
    then says it cannot read it).
    """
    path = Path(arg)
    if path.exists() or len(path.parts) != 1:
        return path
    return shipped_scenarios().get(path.name.removesuffix(".json"), path)


def describe(path: Path) -> str:
    """The ``description`` of a scenario file, on one line ("" if it has none)."""
    try:
        text = json.loads(path.read_text(encoding="utf-8")).get("description", "")
    except (OSError, ValueError, AttributeError):
        return ""
    return " ".join(str(text).split())


def default_fmu_dir() -> Path:
    """Where built-in FMUs are built and found (see the module notes)."""
    env = os.environ.get("SLEWGEAR_FMU_DIR")
    if env:
        return Path(env).expanduser().resolve()
    if in_checkout():
        return CHECKOUT / "build" / "fmus"
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "slewgear" / __version__ / "fmus"


def default_work_dir(name: str) -> Path:
    """``build/<name>`` in a checkout, else ``build/<name>`` in the working directory."""
    return (CHECKOUT / "build" / name) if in_checkout() else Path("build") / name


def scenarios_main(argv=None) -> int:
    """``orchestrate scenarios``: list the shipped scenarios; 0."""
    parser = argparse.ArgumentParser(
        prog="orchestrate scenarios",
        description="List the scenarios shipped with slewgear. Every command that takes a "
                    "SCENARIO accepts a file path or one of these names (a file of that name "
                    "in the working directory wins).")
    parser.add_argument("--paths", action="store_true", help="print the files' paths too")
    args = parser.parse_args(argv)
    for name, path in shipped_scenarios().items():
        text = describe(path)
        short = text if len(text) <= 90 else text[:87] + "..."
        print(f"{name:36s} {path if args.paths else short}")
    return 0
