"""Scenario files: the data model, loading and validation (see ``docs/scenario.md``).

A scenario names the FMU instances of a co-simulation, their parameters, the connections, the
experiment, the coupling algorithm and what to record. :func:`load_scenario` reads and
validates one (JSON, every problem reported at once as a :class:`ScenarioError`).

Modules: :mod:`.model` (the dataclasses), :mod:`.load` (reading and the three validation
passes), :mod:`.document` (passes 1 and 2: JSON and schema), :mod:`.checks` and
:mod:`.variables` (pass 3: against the FMUs), :mod:`.messages` (the wording of problems).
"""

from ..errors import Problem, ScenarioError
from .document import SCHEMA_FILE, load_schema
from .load import load_scenario, parse_scenario
from .model import (
    DEFAULT_IMPLICIT,
    DEFAULT_INIT_SWEEPS,
    DEFAULT_OUTPUTS,
    DEFAULT_START,
    STEP_TOLERANCE,
    Connection,
    Coupling,
    Instance,
    Scenario,
    builtin_models,
)

__all__ = ["Problem", "ScenarioError", "Instance", "Connection", "Coupling", "Scenario",
           "load_scenario", "parse_scenario", "load_schema", "builtin_models", "SCHEMA_FILE",
           "DEFAULT_START", "DEFAULT_INIT_SWEEPS", "DEFAULT_IMPLICIT", "DEFAULT_OUTPUTS",
           "STEP_TOLERANCE"]
