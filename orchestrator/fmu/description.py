"""The one reader of FMU model descriptions, FMI 2.0 and FMI 3.0.

:func:`read_description` reads an FMU's ``modelDescription.xml`` (through fmpy) into a
:class:`FmuDescription`: the identity (version, GUID or instantiation token, model identifiers),
the interfaces it offers (Co-Simulation, Model Exchange), every variable by name with its type
(the FMI type names of its version: ``Real`` / ``Integer`` in FMI 2.0, ``Float64`` / ``Int32``
in FMI 3.0), causality, unit, range and nominal, the continuous states and their derivatives,
and the declared dependencies of the outputs and the derivatives. It is read once per file
version (path, modification time, size) and shared by the scenario checks, both masters
(:class:`~orchestrator.fmu.slave.FmuUnit`), the cross-check writer and the SSP export.

What a caller needs of the file it states with ``fmi`` and ``interface``: the co-simulation
master asks for ``fmi="2.0", interface="CoSimulation"``, the model-exchange master for
``fmi="3.0", interface="ModelExchange"``; the message of a refusal says what was expected and
what was found.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import FmuDescriptionError

__all__ = ["FmuDescription", "VariableInfo", "read_description", "REAL_TYPES",
           "INTEGER_TYPES", "INTERFACES"]

REAL_TYPES = frozenset({"Real", "Float32", "Float64"})
"""The floating-point types of FMI 2.0 and 3.0."""
INTEGER_TYPES = frozenset({"Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16",
                           "Int32", "UInt32", "Int64", "UInt64"})
"""The integer types (and enumerations) of FMI 2.0 and 3.0."""
INTERFACES = ("CoSimulation", "ModelExchange")
"""The interfaces the orchestrator runs (FMI 3.0 Scheduled Execution is not one of them)."""
_INTERFACE_TEXT = {"CoSimulation": "co-simulation", "ModelExchange": "Model Exchange"}


@dataclass(frozen=True)
class VariableInfo:
    """One model variable.

    Attributes
    ----------
    name : str
        Variable name.
    vr : int
        Value reference.
    type : str
        FMI type of the FMU's version: ``Real``, ``Integer``, ``Boolean``, ``String``,
        ``Enumeration`` (FMI 2.0) or ``Float64``, ``Int32``, ... (FMI 3.0); see
        :attr:`is_real` and :attr:`is_integer` for a check that holds in both.
    causality, variability : str
        FMI causality and variability.
    unit : str
        Unit ("" if none is declared, on the variable or its declared type).
    description : str
        Description ("" if none).
    min, max : float or int or None
        Declared range (on the variable or its declared type).
    nominal : float or None
        Declared nominal value (FMI 3.0 continuous states declare one), else None.
    derivative_of : str or None
        For a state derivative, the name of the state it is the derivative of.
    start : float or int or None
        Declared start value of a floating-point or integer variable (None if it declares
        none, or is of another type).
    """

    name: str
    vr: int
    type: str
    causality: str
    variability: str
    unit: str
    description: str
    min: float | int | None
    max: float | int | None
    nominal: float | None = None
    derivative_of: str | None = None
    start: float | int | None = None

    @property
    def is_real(self) -> bool:
        """True for a floating-point variable (``Real``, ``Float32``, ``Float64``)."""
        return self.type in REAL_TYPES

    @property
    def is_integer(self) -> bool:
        """True for an integer or enumeration variable of either version."""
        return self.type in INTEGER_TYPES


@dataclass(frozen=True)
class FmuDescription:
    """What an FMU declares, as the orchestrator uses it.

    Attributes
    ----------
    path : Path
        The ``.fmu`` file (absolute).
    guid : str
        The GUID (FMI 2.0) or instantiation token (FMI 3.0) the FMU is instantiated with.
    identifier : str
        The co-simulation model identifier (the Model Exchange one for an FMU that offers
        Model Exchange only).
    can_rollback : bool
        ``canGetAndSetFMUstate`` of the co-simulation interface (of Model Exchange if none).
    variables : dict of str to VariableInfo
        Every variable, in file order.
    dependencies : dict
        Output name -> names of the variables it depends on directly (inputs in FMI 2.0
        co-simulation; inputs and continuous states in FMI 3.0), or None when undeclared (FMI
        reads that as "all of them").
    fmi_version : str
        ``"2.0"`` or ``"3.0"``.
    interfaces : dict of str to str
        Interface offered (``CoSimulation``, ``ModelExchange``) -> its model identifier.
    states : tuple of str
        Names of the continuous states, in the order of their derivatives (the order of the
        FMU's state vector); empty for an FMU without states or without Model Exchange.
    derivatives : tuple of str
        Names of the derivative variables, in the same order.
    derivative_dependencies : dict
        State name -> names of the states and inputs its derivative depends on (None:
        undeclared, all of them).
    """

    path: Path
    guid: str
    identifier: str
    can_rollback: bool
    variables: dict
    dependencies: dict
    fmi_version: str = "2.0"
    interfaces: dict = field(default_factory=dict)
    states: tuple = ()
    derivatives: tuple = ()
    derivative_dependencies: dict = field(default_factory=dict)

    def label(self, instance: str) -> str:
        """``'instance' (Identifier)``, for messages."""
        return f"{instance!r} ({self.identifier})"

    def of_causality(self, *causalities: str) -> list[VariableInfo]:
        """The variables of the given causalities, in file order."""
        return [v for v in self.variables.values() if v.causality in causalities]

    @property
    def inputs(self) -> list[str]:
        """Names of the inputs, in file order."""
        return [v.name for v in self.variables.values() if v.causality == "input"]

    @property
    def nominals(self) -> tuple:
        """Nominal value of each continuous state (1.0 where none is declared)."""
        return tuple(self.variables[s].nominal or 1.0 for s in self.states)

    def input_dependencies(self, output: str) -> list[str]:
        """The inputs ``output`` depends on directly (every input when undeclared)."""
        deps = self.dependencies.get(output)
        inputs = self.inputs
        return list(inputs) if deps is None else [n for n in deps if n in inputs]

    def state_dependencies(self, output: str) -> list[str]:
        """The continuous states ``output`` depends on directly (a state: itself)."""
        if output in self.states:
            return [output]
        deps = self.dependencies.get(output)
        return list(self.states) if deps is None else [n for n in deps if n in self.states]

    @property
    def has_feedthrough(self) -> bool:
        """True when any output depends directly on an input (or dependencies are undeclared)."""
        inputs = set(self.inputs)
        return any(d is None or any(n in inputs for n in d) for d in self.dependencies.values())

    def require(self, fmi: str | None = None, interface: str | None = None) -> FmuDescription:
        """The description itself, if the FMU is of version ``fmi`` and offers ``interface``.

        Raises
        ------
        FmuDescriptionError
            Naming the file, what was expected and what was found.
        """
        if fmi is not None and self.fmi_version != fmi:
            raise FmuDescriptionError(f"expected an FMI {fmi} FMU at {self.path} but found FMI "
                                      f"{self.fmi_version}")
        if interface is not None and interface not in self.interfaces:
            found = " and ".join(_INTERFACE_TEXT[i] for i in self.interfaces) or "no interface"
            raise FmuDescriptionError(f"expected a {_INTERFACE_TEXT[interface]} FMU at "
                                      f"{self.path} but found one for {found} only")
        return self


_CACHE: dict[tuple, FmuDescription] = {}


def _bound(var, which, declared=True):
    text = getattr(var, which, None)
    if text is None and declared and getattr(var, "declaredType", None) is not None:
        text = getattr(var.declaredType, which, None)
    if text is None:
        return None
    try:
        return int(text) if var.type in INTEGER_TYPES else float(text)
    except (TypeError, ValueError):
        return None


def _wanted(fmi, interface) -> str:
    version = f"FMI {fmi}" if fmi else "FMI 2.0 or 3.0"
    return f"{version} {_INTERFACE_TEXT[interface]} FMU" if interface else f"{version} FMU"


def read_description(path, fmi: str | None = None,
                     interface: str | None = None) -> FmuDescription:
    """The model description of an FMI 2.0 or 3.0 FMU, read once per file version.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.
    fmi : {"2.0", "3.0"}, optional
        Require this FMI version.
    interface : {"CoSimulation", "ModelExchange"}, optional
        Require this interface.

    Raises
    ------
    FmuDescriptionError
        If there is no file, it is not a readable FMU, not FMI 2.0 or 3.0, or not of the
        version or interface required; the message says which.
    """
    path = Path(path).resolve()
    try:
        st = path.stat()
    except OSError as exc:
        raise FmuDescriptionError(f"expected an .fmu file but found none at {path} "
                                  f"({exc.strerror})") from None
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _CACHE:
        _CACHE[key] = _read(path, _wanted(fmi, interface))
    return _CACHE[key].require(fmi, interface)


def _read(path: Path, wanted: str) -> FmuDescription:
    from fmpy import read_model_description  # fmpy's XML stack: paid for only when used

    try:
        md = read_model_description(str(path))
    except Exception as exc:  # fmpy raises many kinds; all mean "not a usable FMU"
        raise FmuDescriptionError(f"expected an {wanted} at {path} but could not read its "
                                  f"model description: {exc}") from None
    version = "3.0" if md.fmiVersion.startswith("3.") else md.fmiVersion
    if version not in ("2.0", "3.0"):
        raise FmuDescriptionError(f"expected an {wanted} at {path} but found FMI "
                                  f"{md.fmiVersion}")
    interfaces = {name: kind.modelIdentifier for name, kind in
                  (("CoSimulation", md.coSimulation), ("ModelExchange", md.modelExchange))
                  if kind is not None}
    if not interfaces:
        raise FmuDescriptionError(f"expected an {wanted} at {path} but found one for neither "
                                  f"co-simulation nor Model Exchange")
    variables = {}
    for v in md.modelVariables:
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None) or ""
        nominal = getattr(v, "nominal", None)
        derivative = getattr(v, "derivative", None)
        variables[v.name] = VariableInfo(
            v.name, v.valueReference, v.type, v.causality, v.variability, unit,
            v.description or "", _bound(v, "min"), _bound(v, "max"),
            None if nominal is None else float(nominal),
            None if derivative is None else derivative.name,
            _bound(v, "start", declared=False) if v.type in REAL_TYPES | INTEGER_TYPES
            else None)
    dependencies = {u.variable.name: (None if u.dependencies is None
                                      else [d.name for d in u.dependencies])
                    for u in md.outputs}
    states = tuple(d.variable.derivative.name for d in md.derivatives
                   if d.variable.derivative is not None)
    derivatives = tuple(d.variable.name for d in md.derivatives
                        if d.variable.derivative is not None)
    derivative_dependencies = {d.variable.derivative.name: (
        None if d.dependencies is None else [x.name for x in d.dependencies])
        for d in md.derivatives if d.variable.derivative is not None}
    main = md.coSimulation or md.modelExchange
    guid = md.instantiationToken if version == "3.0" else md.guid
    return FmuDescription(path, guid, main.modelIdentifier,
                          bool(getattr(main, "canGetAndSetFMUstate", False)), variables,
                          dependencies, version, interfaces, states, derivatives,
                          derivative_dependencies)
