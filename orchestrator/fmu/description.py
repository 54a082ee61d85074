"""The one reader of FMU model descriptions.

:func:`read_description` reads an FMI 2.0 co-simulation FMU's ``modelDescription.xml`` (through
fmpy) into a :class:`FmuDescription`: the identity, the capabilities the master needs, every
variable by name with its type, causality, unit and range, and the output dependencies. It is
read once per file version (path, modification time, size) and shared by the scenario checks,
the master (:class:`~orchestrator.fmu.slave.FmuUnit`), the cross-check writer and the SSP
export.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import FmuDescriptionError

__all__ = ["FmuDescription", "VariableInfo", "read_description"]


@dataclass(frozen=True)
class VariableInfo:
    """One model variable.

    Attributes
    ----------
    name : str
        Variable name.
    vr : int
        Value reference.
    type : {"Real", "Integer", "Boolean", "String", "Enumeration"}
        FMI type.
    causality, variability : str
        FMI causality and variability.
    unit : str
        Unit ("" if none is declared, on the variable or its declared type).
    description : str
        Description ("" if none).
    min, max : float or int or None
        Declared range (on the variable or its declared type).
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


@dataclass(frozen=True)
class FmuDescription:
    """What an FMU declares, as the orchestrator uses it.

    Attributes
    ----------
    path : Path
        The ``.fmu`` file (absolute).
    guid : str
        The model description's GUID.
    identifier : str
        The co-simulation model identifier.
    can_rollback : bool
        ``canGetAndSetFMUstate``.
    variables : dict of str to VariableInfo
        Every variable, in file order.
    dependencies : dict
        Output name -> names of the inputs it depends on directly (None: undeclared, which
        FMI reads as "all of them").
    """

    path: Path
    guid: str
    identifier: str
    can_rollback: bool
    variables: dict
    dependencies: dict

    def label(self, instance: str) -> str:
        """``'instance' (Identifier)``, for messages."""
        return f"{instance!r} ({self.identifier})"

    def of_causality(self, *causalities: str) -> list[VariableInfo]:
        """The variables of the given causalities, in file order."""
        return [v for v in self.variables.values() if v.causality in causalities]

    @property
    def has_feedthrough(self) -> bool:
        """True when any output depends directly on an input (or dependencies are undeclared)."""
        return any(d is None or len(d) > 0 for d in self.dependencies.values())


_CACHE: dict[tuple, FmuDescription] = {}


def _bound(var, which):
    text = getattr(var, which, None)
    if text is None and getattr(var, "declaredType", None) is not None:
        text = getattr(var.declaredType, which, None)
    if text is None:
        return None
    try:
        return int(text) if var.type in ("Integer", "Enumeration") else float(text)
    except (TypeError, ValueError):
        return None


def read_description(path) -> FmuDescription:
    """The model description of an FMI 2.0 co-simulation FMU, read once per file version.

    Raises
    ------
    FmuDescriptionError
        If there is no file, it is not a readable FMU, not FMI 2.0, or not co-simulation; the
        message says which.
    """
    path = Path(path).resolve()
    try:
        st = path.stat()
    except OSError as exc:
        raise FmuDescriptionError(f"expected an .fmu file but found none at {path} "
                                  f"({exc.strerror})") from None
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key in _CACHE:
        return _CACHE[key]
    from fmpy import read_model_description  # fmpy's XML stack: paid for only when used

    try:
        md = read_model_description(str(path))
    except Exception as exc:  # fmpy raises many kinds; all mean "not a usable FMU"
        raise FmuDescriptionError(f"expected an FMI 2.0 co-simulation FMU at {path} but could "
                                  f"not read its model description: {exc}") from None
    if md.fmiVersion != "2.0":
        raise FmuDescriptionError(f"expected an FMI 2.0 FMU at {path} but found FMI "
                                  f"{md.fmiVersion}")
    if md.coSimulation is None:
        raise FmuDescriptionError(f"expected a co-simulation FMU at {path} but found one for "
                                  f"model exchange only")
    variables = {}
    for v in md.modelVariables:
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None) or ""
        variables[v.name] = VariableInfo(v.name, v.valueReference, v.type, v.causality,
                                         v.variability, unit, v.description or "",
                                         _bound(v, "min"), _bound(v, "max"))
    dependencies = {u.variable.name: (None if u.dependencies is None
                                      else [d.name for d in u.dependencies])
                    for u in md.outputs}
    description = FmuDescription(path, md.guid, md.coSimulation.modelIdentifier,
                                 bool(md.coSimulation.canGetAndSetFMUstate), variables,
                                 dependencies)
    _CACHE[key] = description
    return description
