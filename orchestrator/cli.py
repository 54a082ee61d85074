"""The ``orchestrate`` command line.

Each subcommand has its own small parser and maps onto one function. ``main(argv)`` returns the
exit code (0 ok, 1 a failed run or check, 2 bad usage), so tests call it in-process.
"""

from __future__ import annotations

import argparse
import sys

from slewgear import __version__

__all__ = ["main", "entry"]


def _cases(argv: list[str]) -> int:
    from slewgear.reference import main as reference_main

    return reference_main(argv)


def _build(argv: list[str]) -> int:
    from .fmu.build import main as build_main

    return build_main(argv)


def _run(argv: list[str]) -> int:
    from .cosim.subcommands import run_main

    return run_main(argv)


def _reference(argv: list[str]) -> int:
    from .cosim.subcommands import reference_main

    return reference_main(argv)


def _compare(argv: list[str]) -> int:
    from .cosim.subcommands import compare_main

    return compare_main(argv)


def _convergence(argv: list[str]) -> int:
    from .cosim.subcommands import convergence_main

    return convergence_main(argv)


def _optimize(argv: list[str]) -> int:
    from .design.command import optimize_main

    return optimize_main(argv)


def _export_ssp(argv: list[str]) -> int:
    from .export.ssp import main as ssp_main

    return ssp_main(argv)


def _crosscheck(argv: list[str]) -> int:
    from .fmu.crosscheck import main as crosscheck_main

    return crosscheck_main(argv)


def _gear(argv: list[str]) -> int:
    from .export.gear import main as gear_main

    return gear_main(argv)


_COMMANDS = {
    "run": (_run, "co-simulate a scenario: results.csv, results.json, PNG plots"),
    "reference": (_reference, "the monolithic reference model of a scenario, as CSV"),
    "compare": (_compare, "co-simulation against the monolithic reference, per signal"),
    "convergence": (_convergence, "error against the reference as the step is halved"),
    "optimize": (_optimize, "integrated design: tune FMU parameters by co-simulation on Dask"),
    "export-ssp": (_export_ssp, "export a scenario as an SSP 1.0 package (FMUs inside)"),
    "crosscheck": (_crosscheck, "FMI cross-check files (_in.csv, _ref.csv, _ref.opt) per FMU"),
    "gear": (_gear, "pitch curves of a gear pair: CSV, SVG, DXF, Fig 3 PNG, report"),
    "build": (_build, "build the FMUs (see 'orchestrate build --help')"),
    "cases": (_cases, "simulate the seed paper's cases with the monolithic reference model "
                      "(see 'orchestrate cases --help')"),
}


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
        epilog="commands:\n" + "\n".join(f"  {k:10s} {v[1]}" for k, v in _COMMANDS.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"slewgear {__version__}")
    parser.add_argument("command", choices=sorted(_COMMANDS), help="what to do")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments of the command")
    try:
        ns = parser.parse_args(argv[:1] if argv and not argv[0].startswith("-") else argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    func = _COMMANDS[ns.command][0]
    try:
        return func(argv[1:])
    except SystemExit as exc:  # a subcommand's argparse: --help (0) or bad usage (2)
        return int(exc.code or 0)


def entry() -> None:
    """Console-script entry point: run :func:`main`, flush, and leave with ``os._exit``.

    pythonfmu 0.7 FMUs that logged messages can corrupt the C heap when the interpreter shuts
    down (glibc aborts with "corrupted double-linked list" after all output is written; seen
    intermittently, as in pythonfmu's own export library). Skipping interpreter finalisation
    once every file is closed and every stream flushed avoids turning a finished, successful
    run into exit code 134.
    """
    import os

    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
