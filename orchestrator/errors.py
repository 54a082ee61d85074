"""Every exception and warning the orchestrator raises, and the exit codes of its commands.

Each exception subclasses the built-in that fits its kind (``ValueError`` for bad input,
``RuntimeError`` for a run or build that cannot go on), so callers may catch either. The CLI
turns user errors into one line on stderr and :data:`EXIT_USAGE`; failures of a run into
:data:`EXIT_FAILURE`.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["EXIT_OK", "EXIT_FAILURE", "EXIT_USAGE", "EXIT_INTERRUPTED", "EXIT_TERMINATED",
           "STATUS", "BuildError", "CoSimulationError", "DivergenceError", "EvaluationError",
           "FMIStatusError", "FmuDescriptionError", "GearInputError", "LogError",
           "NativeLoaderWarning",
           "NonConvexGearError", "Problem", "ScenarioError"]

EXIT_OK = 0
"""The command did what it was asked."""
EXIT_FAILURE = 1
"""A run, build or optimisation failed (its partial results are marked incomplete)."""
EXIT_USAGE = 2
"""Bad input: command line, scenario, FMU or table; nothing was written."""
EXIT_INTERRUPTED = 130
"""Stopped by Ctrl-C (SIGINT)."""
EXIT_TERMINATED = 143
"""Stopped by SIGTERM."""

STATUS = {0: "ok", 1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}
"""FMI 2.0 status codes by name."""


# -- scenarios -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Problem:
    """One problem of a scenario file.

    Attributes
    ----------
    path : str
        Where it is, as a JSON path (``$`` is the whole file, ``$.instances.beam.fmu``,
        ``$.connections[2][1]``, ``$.cases.general["drive.c1"]``).
    message : str
        What was expected and what was found.
    """

    path: str
    message: str


class ScenarioError(ValueError):
    """A scenario file with problems; carries all of them.

    Parameters
    ----------
    source : str or Path
        The scenario file (as the user named it).
    problems : list of Problem
        Every problem found, in file order within each validation pass.

    Attributes
    ----------
    source : str
        The scenario file.
    problems : list of Problem
        Every problem found.
    """

    def __init__(self, source, problems):
        self.source = str(source)
        self.problems = list(problems)
        super().__init__(self.source, self.problems)

    def __str__(self) -> str:
        return "\n".join(f"{self.source}: {p.path}: {p.message}" for p in self.problems)


# -- FMUs and co-simulation ---------------------------------------------------------------------

class FmuDescriptionError(ValueError):
    """An FMU whose model description cannot be used; the message says why."""


class BuildError(RuntimeError):
    """An FMU could not be built; the message carries pythonfmu's output."""


class NativeLoaderWarning(UserWarning):
    """The native loader could not be compiled; the FMU keeps pythonfmu's binary alone."""


class CoSimulationError(RuntimeError):
    """A co-simulation that cannot go on; the message says where and why."""


class DivergenceError(CoSimulationError):
    """A recorded output left the finite range: the run diverged (never a complete result).

    Attributes
    ----------
    reference : str
        ``"instance.variable"`` of the first offending output.
    time : float
        Communication point where it was seen [s].
    value : float
        Its value there.
    """

    def __init__(self, reference: str, time: float, value: float, limit: float):
        self.reference, self.time, self.value, self.limit = reference, time, value, limit
        instance = reference.split(".", 1)[0]
        super().__init__(f"the run diverged: {reference} = {value:.6g} at t = {time:.9g} s "
                         f"(instance {instance!r}; a recorded output beyond +/-{limit:g} or "
                         f"not finite ends the run)")


class FMIStatusError(CoSimulationError):
    """An FMI function returned a status worse than fmi2Warning.

    Attributes
    ----------
    instance : str
        Instance name.
    function : str
        FMI function, e.g. ``fmi2DoStep``.
    time : float or None
        Simulation time of the call [s].
    status : int
        FMI status (2 discard, 3 error, 4 fatal).
    detail : str
        Error-level messages the instance logged in that call.
    """

    def __init__(self, instance, function, time, status, detail=""):
        self.instance, self.function, self.time, self.status = instance, function, time, status
        self.detail = detail
        at = "" if time is None else f" at t = {time:.9g} s"
        text = f"instance {instance!r}: {function} returned {STATUS.get(status, status)}{at}"
        super().__init__(text + (f": {detail}" if detail else ""))


# -- design ---------------------------------------------------------------------------------------

class EvaluationError(RuntimeError):
    """An evaluation could not be attempted at all (an environment fault, not a bad design)."""


class LogError(ValueError):
    """The log file cannot be used (unreadable line in the middle, another problem's log)."""


class RegulatorDesignError(ValueError):
    """A design's LQR gains cannot be computed: the design fails, nothing is simulated."""


# -- gear export ---------------------------------------------------------------------------------

class GearInputError(ValueError):
    """Unusable input (a missing file, a malformed scenario or table) other than a parameter."""


class NonConvexGearError(RuntimeError):
    """A non-convex gear refused under ``strict``; ``warnings`` are the per-curve lines."""

    def __init__(self, warnings: list[str]):
        self.warnings = list(warnings)
        super().__init__("; ".join(self.warnings))
