"""The ``orchestrate`` command line.

Each subcommand has its own small parser and maps onto one function. ``main(argv)`` returns the
exit code (0 ok, 1 a failed run or check, 2 bad usage), so tests call it in-process.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import sys

from slewgear import __version__

__all__ = ["main", "entry"]


_COMMANDS = {
    "run": ("orchestrator.cosim.subcommands", "run_main",
            "co-simulate a scenario: results.csv, results.json, PNG plots"),
    "reference": ("orchestrator.cosim.subcommands", "reference_main",
                  "the monolithic reference model of a scenario, as CSV"),
    "compare": ("orchestrator.cosim.subcommands", "compare_main",
                "co-simulation against the monolithic reference, per signal"),
    "convergence": ("orchestrator.cosim.subcommands", "convergence_main",
                    "error against the reference as the step is halved"),
    "optimize": ("orchestrator.design.command", "optimize_main",
                 "integrated design: tune FMU parameters by co-simulation on Dask"),
    "study": ("orchestrator.study.command", "study_main",
              "design study: Pareto fronts of vibration against slew time per design family"),
    "export-ssp": ("orchestrator.export.ssp", "main",
                   "export a scenario as an SSP 1.0 package (FMUs inside)"),
    "crosscheck": ("orchestrator.fmu.crosscheck", "main",
                   "FMI cross-check files (_in.csv, _ref.csv, _ref.opt) per FMU"),
    "gear": ("orchestrator.export.gear", "main",
             "pitch curves of a gear pair: CSV, SVG, DXF, Fig 3 PNG, report"),
    "build": ("orchestrator.fmu.build", "main", "build the FMUs (see 'orchestrate build --help')"),
    "scenarios": ("orchestrator.shipped", "scenarios_main",
                  "list the shipped scenarios (names every SCENARIO argument accepts)"),
    "cases": ("slewgear.reference", "main",
              "simulate the seed paper's cases with the monolithic reference model "
              "(see 'orchestrate cases --help')"),
}
"""Subcommand -> (module, function ``f(argv) -> exit code``, one line of help). Each module
owns its parser; it is imported only when its subcommand runs, so ``orchestrate --help`` and a
mistyped command do not pay for fmpy, scipy and dask."""


def _versions() -> str:
    from importlib.metadata import PackageNotFoundError, version

    parts = [f"slewgear {__version__}"]
    for name in ("fmpy", "pythonfmu", "numpy"):
        try:
            parts.append(f"{name} {version(name)}")
        except PackageNotFoundError:
            parts.append(f"{name} (not installed)")
    return ", ".join(parts)


def main(argv=None) -> int:
    """Run ``orchestrate``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name; ``sys.argv[1:]`` when None.

    Returns
    -------
    int
        Exit code.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="orchestrate",
        description="slewgear: integrated noncircular-gear and regulator design for slewing "
                    "flexible structures, as FMI 2.0 co-simulation components.",
        epilog="commands:\n" + "\n".join(f"  {k:10s} {v[2]}" for k, v in _COMMANDS.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=_versions(),
                        help="print the versions of slewgear, fmpy, pythonfmu and numpy")
    parser.add_argument("command", choices=sorted(_COMMANDS), help="what to do")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments of the command")
    if argv and not argv[0].startswith("-") and argv[0] not in _COMMANDS:
        print(f"orchestrate: error: argument command: invalid choice: {argv[0]!r}"
              f"{_suggestion(argv[0])} (see 'orchestrate --help')", file=sys.stderr)
        return 2
    try:
        ns = parser.parse_args(argv[:1] if argv and not argv[0].startswith("-") else argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    module, function, _ = _COMMANDS[ns.command]
    func = getattr(importlib.import_module(module), function)
    try:
        return func(argv[1:])
    except SystemExit as exc:  # a subcommand's argparse: --help (0) or bad usage (2)
        return int(exc.code or 0)


def _suggestion(word: str) -> str:
    """``"; did you mean 'run'?"`` for a mistyped command (``rn``, ``optimise``), else ""."""
    close = difflib.get_close_matches(word.lower(), list(_COMMANDS), n=2, cutoff=0.6)
    if not close:
        return f"; expected one of {', '.join(_COMMANDS)}"
    return "; did you mean " + " or ".join(repr(c) for c in close) + "?"


def entry() -> None:
    """Console-script entry point: run :func:`main`, flush, and leave with ``os._exit``.

    pythonfmu 0.7 FMUs that logged messages can corrupt the C heap when the interpreter shuts
    down (glibc aborts with "corrupted double-linked list" after all output is written; seen
    intermittently, as in pythonfmu's own export library). Skipping interpreter finalisation
    once every file is closed and every stream flushed avoids turning a finished, successful
    run into exit code 134.
    """
    import os

    from .files import remove_temp_dirs

    try:
        code = main()
    except BrokenPipeError:  # `orchestrate scenarios | head`: the reader left; say nothing
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        code = 0
    remove_temp_dirs()  # os._exit skips atexit: the FMU and SSP extraction directories
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
