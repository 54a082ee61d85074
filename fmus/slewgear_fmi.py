"""pythonfmu glue shared by the slewgear FMUs.

``orchestrate build`` inlines this file into each FMU's slave script in place of the line
``from slewgear_fmi import ComponentSlave``: with pythonfmu 0.7 a slave class whose methods live
in another module of the FMU crashes the host on the second instantiation in a process
(measured: segmentation fault in fmi2Instantiate), so the whole class hierarchy must live in the
slave module. For development and tests the facade scripts import it as a module.

:class:`ComponentSlave` turns a :class:`slewgear.components.Component` into an FMI 2.0
co-simulation slave: it registers every port by name, forwards get/set to the component, and
keeps the FMI state machine safe:

* no exception escapes a slave method (pythonfmu would turn it into fmi2Fatal): failures are
  logged through the FMI logger and ``do_step`` returns False (fmi2Discard);
* parameters are validated when initialisation ends; pythonfmu 0.7 ignores the return value of
  ``exit_initialization_mode`` and turns an exception there into fmi2Fatal (libcosim then aborts
  the process), so an impossible parameter set is logged with status fmi2Error at
  ``exitInitializationMode`` and every later ``doStep`` is refused with fmi2Discard and the same
  message;
* the FMU's native loader (``fmus/native/slewgear_loader.c``), which every Linux host loads,
  enforces the rest: the co-simulation state machine, value references, causality and
  variability of every get/set, the GUID, and nothing after fmi2Fatal;
* FMU state is the component's full state; serialised as versioned JSON (never pickle: a
  state from outside is untrusted input and must not run code), at most 1 MiB, checked
  against the component's variables before it is restored.
"""

import json
import traceback

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

from slewgear import __version__ as SLEWGEAR_VERSION
from slewgear.params import ParameterError

__all__ = ["ComponentSlave"]

_CAUSALITY = {"parameter": Fmi2Causality.parameter, "input": Fmi2Causality.input,
              "output": Fmi2Causality.output}
_VARIABILITY = {"fixed": Fmi2Variability.fixed, "tunable": Fmi2Variability.tunable,
                "continuous": Fmi2Variability.continuous}


class ComponentSlave(Fmi2Slave):
    """FMI 2.0 co-simulation facade over a slewgear component; subclasses set ``component``."""

    component = None
    author = "slewgear developers"
    license = "MIT"
    version = SLEWGEAR_VERSION

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.model = type(self).component()
        self.description = self.model.description
        self._start_time = 0.0
        self._failure = None
        for port in self.model.ports:
            self.register_variable(self._variable(port))

    def _variable(self, port):
        model, name = self.model, port.name

        def getter():
            try:
                return model.get(name)
            except Exception:  # an output that cannot be evaluated reads as NaN, logged
                self.log(f"{self.instance_name}: cannot evaluate {name}:\n"
                         f"{traceback.format_exc()}", Fmi2Status.error)
                return float("nan")

        def setter(value):
            model.set(name, value)

        cls = Integer if port.type == "Integer" else Real
        kwargs = dict(causality=_CAUSALITY[port.causality],
                      variability=_VARIABILITY[port.variability],
                      description=port.fmi_description, getter=getter, setter=setter)
        if port.causality == "output":
            kwargs["initial"] = Fmi2Initial.exact
        return cls(name, **kwargs)

    # -- life cycle --------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        """Remember the start time (fmi2SetupExperiment)."""
        self._start_time = float(start_time or 0.0)

    def enter_initialization_mode(self):
        """Build the model early (fmi2EnterInitializationMode); errors wait for the exit."""
        # build early so that outputs follow inputs during initialisation mode
        try:
            self.model.initialize(self._start_time)
        except Exception:
            pass  # reported at exit_initialization_mode, after parameters may still change

    def exit_initialization_mode(self):
        """Validate parameters and set the initial state (fmi2ExitInitializationMode)."""
        try:
            for warning in self.model.initialize(self._start_time):
                self.log(f"{self.instance_name}: {warning}", Fmi2Status.warning)
            self._failure = None
        except ParameterError as exc:
            self._fail(f"{self.instance_name} ({self.model.model_name}): invalid parameter "
                       f"{exc}")
        except Exception:
            self._fail(f"{self.instance_name} ({self.model.model_name}): initialisation "
                       f"failed:\n{traceback.format_exc()}")

    def _fail(self, message):
        self._failure = message
        self.log(message, Fmi2Status.error)

    def do_step(self, current_time, step_size):
        """Advance one communication step; False (fmi2Discard) on any failure."""
        if self._failure is not None:
            self.log(f"doStep refused: {self._failure}", Fmi2Status.discard)
            return False
        try:
            self.model.step(current_time, step_size)
            return True
        except Exception:
            self.log(f"{self.instance_name} ({self.model.model_name}): step from t = "
                     f"{current_time!r} s by {step_size!r} s failed:\n{traceback.format_exc()}",
                     Fmi2Status.discard)
            return False

    # -- FMU state ---------------------------------------------------------------------------
    def _get_fmu_state(self):
        return {"model": self.model.get_state(), "failure": self._failure,
                "start_time": self._start_time}

    def _set_fmu_state(self, state):
        if not state.get("checked", True):  # deserialised: check it against this model once
            self.model.check_state(state["model"])
            state["checked"] = True
        self.model.set_state(state["model"])
        self._failure = state["failure"]
        self._start_time = state["start_time"]

    @staticmethod
    def _fmu_state_to_bytes(state):
        model = dict(state["model"], x=[float(v) for v in state["model"]["x"]])
        return json.dumps({"format": _STATE_FORMAT, "version": _STATE_VERSION, "model": model,
                           "failure": state["failure"],
                           "start_time": state["start_time"]}).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data):
        data = bytes(data)
        if len(data) > _STATE_MAX_BYTES:
            raise ValueError(f"FMU state: expected at most {_STATE_MAX_BYTES} bytes but found "
                             f"{len(data)}")
        try:
            doc = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            raise ValueError("FMU state: expected a serialised slewgear FMU state (JSON) but "
                             "found other bytes") from None
        if (not isinstance(doc, dict) or doc.get("format") != _STATE_FORMAT
                or doc.get("version") != _STATE_VERSION):
            raise ValueError(f"FMU state: expected format {_STATE_FORMAT} version "
                             f"{_STATE_VERSION}")
        failure, start = doc.get("failure"), doc.get("start_time")
        if not (failure is None or isinstance(failure, str)) or not isinstance(start,
                                                                                (int, float)):
            raise ValueError("FMU state: expected failure (text or null) and start_time")
        return {"model": doc.get("model"), "failure": failure, "start_time": float(start),
                "checked": False}


_STATE_FORMAT = "slewgear-fmu-state"
_STATE_VERSION = 1
_STATE_MAX_BYTES = 2**20
