"""pythonfmu3 glue shared by the slewgear FMI 3.0 FMUs (Co-Simulation and Model Exchange).

The FMI 3.0 twin of ``fmus/slewgear_fmi.py``: :class:`ComponentFmu3` turns a
:class:`slewgear.components.Component` into one FMI 3.0 FMU that offers both interfaces. It is
bundled into each FMU's ``resources/`` beside the facade script (``orchestrate build --fmi 3``,
:mod:`orchestrator.fmu.build3`); pythonfmu3 finds the slave class by the first line of the
facade script that reads ``class X(... Fmi3SlaveBase ...):``, so each facade names
``Fmi3SlaveBase`` among its bases.

What each interface sees:

* **Co-Simulation**: ``fmi3DoStep`` is the component's ``step(t, h)`` (the beams' RK4 over
  substeps, inputs held), exactly what the FMI 2.0 FMU does;
* **Model Exchange**: the continuous states are the structure's ``x = [xi, xi_dot]`` (the
  beams' outputs ``theta``, ``q[k]``, ``theta_dot``, ``q_dot[k]`` are the states; each has a
  local ``der(...)`` variable), ``fmi3GetContinuousStateDerivatives`` evaluates
  ``structure.derivatives(t, x, tau, J)`` of :mod:`slewgear` with the current inputs, and the
  outputs are the component's output functions of the states and inputs. ``MotorGear`` and the
  controllers have no states: their outputs are functions of the inputs. ``FlexBeam`` always
  has the 8 states of 3 modes; with ``n_modes`` < 3 the unused ones stay 0;
* the model structure declares the dependencies of every output and derivative on the states
  and inputs, found at build time by perturbing the component itself (no second copy of the
  equations), and the nominal value of each state.

Failures never escape as exceptions where FMI has a status for them: an impossible parameter
set is logged with status error at ``fmi3ExitInitializationMode`` and every later
``fmi3DoStep`` is refused (discard). pythonfmu3 turns an exception into fmi3Fatal.
"""

import json
import traceback
import xml.etree.ElementTree as ET

import numpy as np
from pythonfmu3 import (
    CoSimulation,
    DefaultExperiment,
    Float64,
    Fmi3Causality,
    Fmi3Initial,
    Fmi3SlaveBase,
    Fmi3Status,
    Fmi3StepResult,
    Fmi3Variability,
    Int32,
    ModelExchange,
)

from slewgear import __version__ as SLEWGEAR_VERSION
from slewgear.params import ParameterError

__all__ = ["ComponentFmu3", "Fmi3SlaveBase", "NOMINAL_BY_UNIT"]

_CAUSALITY = {"parameter": Fmi3Causality.parameter, "input": Fmi3Causality.input,
              "output": Fmi3Causality.output}
_VARIABILITY = {"fixed": Fmi3Variability.fixed, "tunable": Fmi3Variability.tunable,
                "continuous": Fmi3Variability.continuous}

NOMINAL_BY_UNIT = {"rad": 1.0, "rad/s": 1.0, "m": 0.01, "m/s": 0.1}
"""Nominal value of a continuous state by its unit: the orders of magnitude of the seed's 90
degree slews (joint angles and rates about 1, first modal coordinates about 0.1 m and
0.8 m/s peak, higher modes 10 to 100 times less)."""

_BASE = Fmi3SlaveBase  # the facade's own class line is the one pythonfmu3 must find


class ComponentFmu3(_BASE, ModelExchange, CoSimulation):
    """FMI 3.0 facade (CS and ME) over a slewgear component; subclasses set ``component``."""

    component = None

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.model = type(self).component()
        self.author = "slewgear developers"
        self.license = "MIT"
        self.version = SLEWGEAR_VERSION
        self.modelName = self.model.model_name
        self.description = self.model.description
        self.default_experiment = DefaultExperiment(*self.model.default_experiment)
        self._failure = None
        self.state_names = self.layout()
        self._ports = {p.name: p for p in self.model.ports}
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous,
                                       description="simulation time [s]",
                                       getter=lambda: self.time))
        for port in self.model.ports:
            self.register_variable(self._variable(port))
        vr = {v.name: k for k, v in self.vars.items()}
        self._state_vrs = [vr[n] for n in self.state_names]
        for name in self.state_names:
            self.register_variable(Float64(
                f"der({name})", causality=Fmi3Causality.local,
                variability=Fmi3Variability.continuous, initial=Fmi3Initial.calculated,
                derivative=vr[name], description=f"time derivative of {name}",
                getter=self._derivative_getter(name)))
        self._index = None  # layout positions of the built structure's states
        self._full = False  # the built structure has every layout state (no unused modes)
        # scalar Float64 getters and setters by value reference: the fast path of
        # get_float64 / set_float64 (pythonfmu3's own checks types and array sizes per value)
        self._getters = {k: v.getter for k, v in self.vars.items()
                         if isinstance(v, Float64) and not v.dimensions}
        self._setters = {k: v.setter for k, v in self.vars.items()
                         if isinstance(v, Float64) and not v.dimensions and v.setter is not None
                         and v.causality in (Fmi3Causality.input, Fmi3Causality.parameter)}

    @classmethod
    def layout(cls) -> tuple:
        """Names of the continuous states: the structure's, at the default parameters."""
        probe = cls.component()
        probe.initialize(0.0)
        structure = getattr(probe, "structure", None)
        return tuple(structure.state_names) if structure is not None else ()

    def _variable(self, port):
        model, name = self.model, port.name

        def getter():
            try:
                return model.get(name)
            except Exception:  # an output that cannot be evaluated reads as NaN, logged
                self.log(f"{self.instance_name}: cannot evaluate {name}:\n"
                         f"{traceback.format_exc()}", Fmi3Status.error)
                return float("nan")

        def setter(value):
            model.set(name, value)

        cls = Int32 if port.type == "Integer" else Float64
        kwargs = dict(causality=_CAUSALITY[port.causality],
                      variability=_VARIABILITY[port.variability],
                      description=port.fmi_description, getter=getter, setter=setter)
        if port.causality == "output":
            kwargs["initial"] = Fmi3Initial.calculated
        return cls(name, **kwargs)

    def _derivative_getter(self, name):
        def getter():
            return float(self.get_continuous_state_derivatives()[self.state_names.index(name)])
        return getter

    # -- values ------------------------------------------------------------------------------
    def get_float64(self, vrs):
        """fmi3GetFloat64: every value reference a scalar Float64 here (else pythonfmu3's)."""
        getters = self._getters
        try:
            return [getters[vr]() for vr in vrs]
        except KeyError:
            return super().get_float64(vrs)

    def set_float64(self, vrs, values):
        """fmi3SetFloat64 of inputs and parameters (anything else goes to pythonfmu3's)."""
        setters = self._setters
        if len(vrs) != len(values) or not all(vr in setters for vr in vrs):
            return super().set_float64(vrs, values)
        for vr, value in zip(vrs, values, strict=True):
            setters[vr](value)

    # -- life cycle --------------------------------------------------------------------------
    def enter_initialization_mode(self):
        """Build the model early, so that outputs follow inputs in initialisation mode."""
        try:
            self.model.initialize(self.time)
        except Exception:
            pass  # reported at exit_initialization_mode, after parameters may still change

    def exit_initialization_mode(self):
        """Validate parameters and set the initial state (fmi3ExitInitializationMode)."""
        try:
            for warning in self.model.initialize(self.time):
                self.log(f"{self.instance_name}: {warning}", Fmi3Status.warning)
            self._failure = None
        except ParameterError as exc:
            self._fail(f"{self.instance_name} ({self.model.model_name}): invalid parameter "
                       f"{exc}")
        except Exception:
            self._fail(f"{self.instance_name} ({self.model.model_name}): initialisation "
                       f"failed:\n{traceback.format_exc()}")
        self._index = None

    def _fail(self, message):
        self._failure = message
        self.log(message, Fmi3Status.error)

    def do_step(self, current_time, step_size):
        """Advance one communication step (fmi3DoStep); discard on any failure."""
        if self._failure is not None:
            self.log(f"doStep refused: {self._failure}", Fmi3Status.discard)
            return Fmi3StepResult(status=Fmi3Status.discard)
        try:
            self.model.step(current_time, step_size)
            self.time = current_time + step_size
            return Fmi3StepResult()
        except Exception:
            self.log(f"{self.instance_name} ({self.model.model_name}): step from t = "
                     f"{current_time!r} s by {step_size!r} s failed:\n{traceback.format_exc()}",
                     Fmi3Status.discard)
            return Fmi3StepResult(status=Fmi3Status.discard)

    # -- model exchange ----------------------------------------------------------------------
    def _positions(self):
        """Where the built structure's states sit in the layout (FlexBeam: n_modes <= 3)."""
        if self._index is None:
            names = self.model.structure.state_names
            self._index = np.array([self.state_names.index(n) for n in names], dtype=int)
            self._full = tuple(names) == self.state_names
        return self._index

    def get_number_of_continuous_states(self):
        """Number of continuous states (0 for the algebraic FMUs)."""
        return len(self.state_names)

    def get_continuous_states(self):
        """The states ``x`` in the layout order (fmi3GetContinuousStates)."""
        out = np.zeros(len(self.state_names))
        if self.state_names:
            out[self._positions()] = self.model.x
        return out.tolist()

    def set_continuous_states(self, values):
        """Set ``x``; the outputs follow it (fmi3SetContinuousStates)."""
        if not self.state_names:
            return
        index = self._positions()
        x = np.asarray(values, dtype=float)
        self.model.put_state(x if self._full else x[index])

    def get_continuous_state_derivatives(self):
        """``structure.derivatives(t, x, tau, J)`` at the current states and inputs."""
        if not self.state_names:
            return []
        m = self.model
        values = m.values
        tau = [values[n] for n in m.torque_inputs]
        J = [values[n] for n in m.inertia_inputs]
        index = self._positions()
        with np.errstate(over="ignore", invalid="ignore"):  # the integrator judges it
            dx = m.structure.derivatives(self.time, m.x, tau, J)
        if self._full:
            return dx.tolist()
        out = np.zeros(len(self.state_names))
        out[index] = dx
        return out.tolist()

    def update_discrete_states(self):
        """No discrete states or events: every flag false (fmi3UpdateDiscreteStates).

        pythonfmu3 0.3.4 reads the names of :class:`_NoEvents` (not those of its own result
        class, ``discreteStateNeedsUpdate`` and ``nominalsOfContinuousStatesChanged``, which
        it never finds, leaving the host's flags as they were).
        """
        return _NoEvents()

    def get_nominals_of_continuous_states(self, size):
        """Nominal value of each state, by its unit (:data:`NOMINAL_BY_UNIT`)."""
        return [NOMINAL_BY_UNIT.get(self._ports[n].unit, 1.0) for n in self.state_names]

    # -- model description -------------------------------------------------------------------
    def to_xml(self, model_options=None):
        """pythonfmu3's model description, completed (units, ranges, nominals, dependencies)."""
        root = super().to_xml(model_options or {})
        by_vr = {k: v.name for k, v in self.vars.items()}
        ports = self._ports
        units = []
        for element in root.find("ModelVariables"):
            port = ports.get(element.get("name"))
            if port is None:
                continue
            if element.tag == "Float64" and port.unit != "1":
                element.set("unit", port.unit)
                units.append(port.unit)
            for attr in ("min", "max"):
                bound = getattr(port, attr)
                if bound is not None:
                    element.set(attr, f"{bound:.16g}" if port.type == "Real" else str(int(bound)))
            if element.get("name") in self.state_names:
                element.set("nominal", repr(NOMINAL_BY_UNIT.get(port.unit, 1.0)))
        if "s" not in units:
            units.append("s")  # time
        root.find("ModelVariables")[0].set("unit", "s")
        defs = ET.Element("UnitDefinitions")
        for unit in dict.fromkeys(units):
            ET.SubElement(defs, "Unit", name=unit)
        last = max(list(root).index(root.find(t)) for t in ("ModelExchange", "CoSimulation"))
        root.insert(last + 1, defs)
        outputs, derivatives = self.probe_dependencies()
        vr = {name: k for k, name in by_vr.items()}
        for unknown in root.find("ModelStructure"):
            if unknown.tag == "InitialUnknown":
                continue  # undeclared: all knowns of initialisation mode (the parameters)
            name = by_vr[int(unknown.get("valueReference"))]
            deps = (derivatives[name[4:-1]] if unknown.tag == "ContinuousStateDerivative"
                    else outputs.get(name))
            if deps is not None:
                unknown.set("dependencies", " ".join(str(vr[d]) for d in deps))
                if deps:
                    unknown.set("dependenciesKind", " ".join("dependent" for _ in deps))
        return root

    def probe_dependencies(self):
        """What each output and derivative depends on, found by perturbing the component.

        The inputs an output depends on are the component's ``feedthrough`` table (they may
        depend on parameters, e.g. the gear law); the states are found by perturbing each one
        at a generic point, as are the derivatives' states and inputs (the structure's
        couplings do not depend on parameter values).

        Returns
        -------
        outputs : dict
            Output name -> the inputs and states (names) it depends on; a state output
            depends on nothing (it is the state).
        derivatives : dict
            State name -> the states and inputs its derivative depends on.
        """
        rng = np.random.default_rng(20260101)
        model = type(self).component()
        model.initialize(0.0)
        inputs = [p.name for p in model.ports if p.causality == "input"]
        out_names = [p.name for p in model.ports if p.causality == "output"]
        states = self.state_names
        u0 = {n: 0.1 + rng.random() for n in inputs}
        x0 = 0.1 + rng.random(len(states))

        def evaluate(u, x):
            for n, value in u.items():
                model.set(n, value)
            if states:
                model.put_state(x)
                derivs = model.structure.derivatives(0.0, x, [u[n] for n in model.torque_inputs],
                                                     [u[n] for n in model.inertia_inputs])
            else:
                derivs = np.zeros(0)
            return np.array([model.get(n) for n in out_names]), np.asarray(derivs)

        y0, f0 = evaluate(u0, x0)
        changes = {}
        for n in inputs:
            u = dict(u0, **{n: u0[n] * 1.01})
            changes[n] = evaluate(u, x0)
        for k, n in enumerate(states):
            x = x0.copy()
            x[k] *= 1.01
            changes[n] = evaluate(u0, x)
        outputs = {}
        for i, n in enumerate(out_names):  # inputs: the component's own table, as in FMI 2.0
            outputs[n] = [] if n in states else [*model.feedthrough.get(n, ()), *[
                k for k in states if changes[k][0][i] != y0[i]]]
        derivatives = {s: [k for k, (_, f) in changes.items() if f[i] != f0[i]]
                       for i, s in enumerate(states)}
        return outputs, derivatives

    # -- FMU state ---------------------------------------------------------------------------
    def _get_fmu_state(self):
        return {"model": self.model.get_state(), "failure": self._failure, "time": self.time}

    def _set_fmu_state(self, state):
        if not state.get("checked", True):  # deserialised: check it against this model once
            self.model.check_state(state["model"])
            state["checked"] = True
        self.model.set_state(state["model"])
        self._failure = state["failure"]
        self.time = state["time"]
        self._index = None

    @staticmethod
    def _fmu_state_to_bytes(state):
        model = dict(state["model"], x=[float(v) for v in state["model"]["x"]])
        return json.dumps({"format": _STATE_FORMAT, "version": _STATE_VERSION, "model": model,
                           "failure": state["failure"], "time": state["time"]}).encode("utf-8")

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
        failure, time = doc.get("failure"), doc.get("time")
        if not (failure is None or isinstance(failure, str)) or not isinstance(time,
                                                                               (int, float)):
            raise ValueError("FMU state: expected failure (text or null) and time")
        return {"model": doc.get("model"), "failure": failure, "time": float(time),
                "checked": False}


class _NoEvents:
    """The result of fmi3UpdateDiscreteStates under the names pythonfmu3's C++ part reads."""

    discreteStatesNeedUpdate = False
    terminateSimulation = False
    nominalContinuousStatesChanged = False
    valuesOfContinuousStatesChanged = False
    nextEventTimeDefined = False
    nextEventTime = 0.0


_STATE_FORMAT = "slewgear-fmi3-state"
_STATE_VERSION = 1
_STATE_MAX_BYTES = 2**20
