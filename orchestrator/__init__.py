"""orchestrator: the host side of slewgear -- building FMUs, running and checking scenarios.

So far it holds the command-line entry point :func:`orchestrator.cli.main`; the co-simulation
master, scenario files and optimiser arrive with their issues.
"""

__all__ = ["cli"]
