"""The one checked path for every FMI call the master makes (on fmpy's FMU2Slave).

:class:`FmuUnit` is an FMU file, read and extracted once per process; :class:`Slave` is one
instance of it. Every call goes through :meth:`Slave.call`, which turns a failing status into
:class:`FMIStatusError` naming the instance, the function, the simulation time and the status,
and records what state the instance is left in so that clean-up never calls into an instance
that may not be called any more (FMI 2.0: nothing after fmi2Fatal; only reset or free after
fmi2Error).
"""

from __future__ import annotations

import ctypes
import zipfile
from pathlib import Path, PurePosixPath

import numpy as np
from fmpy import extract
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    calloc,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    free,
)

from ..errors import CoSimulationError, FMIStatusError, FmuDescriptionError
from ..files import private_temp_dir, sha256_file
from .description import VariableInfo, read_description

__all__ = ["FmuUnit", "InstancePool", "Slave", "ValueBatch", "check_member_names"]


class ValueBatch:
    """Variables of one type read or written together, with their value references ready.

    The exchange of a co-simulation builds these once and :meth:`Slave.read` /
    :meth:`Slave.write` reuse them every step (no per-call conversion of references).

    Parameters
    ----------
    variables : list of VariableInfo
        Variables of one FMU, all of the same type.
    """

    __slots__ = ("variables", "type", "n", "c_vr", "c_type")

    def __init__(self, variables):
        self.variables = list(variables)
        self.type = self.variables[0].type if self.variables else "Real"
        self.n = len(self.variables)
        self.c_vr = (ctypes.c_uint * self.n)(*[v.vr for v in self.variables])
        self.c_type = ctypes.c_double * self.n


def check_member_names(path: Path) -> None:
    """Refuse an archive whose member names could write outside its extraction folder.

    fmpy's ``extract`` raises a bare ``Exception`` for them; this names the member.

    Raises
    ------
    CoSimulationError
        If a member name is absolute, has a drive letter, a backslash or a ``..`` part. An
        unreadable archive is left to the model description reader.
    """
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return
    for name in names:
        parts = PurePosixPath(name).parts
        why = ("is absolute" if name.startswith("/") or (len(name) > 1 and name[1] == ":")
               else "contains a backslash" if "\\" in name
               else "contains '..'" if ".." in parts else None)
        if why:
            raise CoSimulationError(f"{Path(path).name}: expected an FMU whose member names "
                                    f"stay inside the archive, but member {name!r} {why}; "
                                    f"refusing to extract it")


class FmuUnit:
    """An FMU file: its description, extracted once, variables by name.

    The description comes from :func:`~orchestrator.fmu.description.read_description`.

    Parameters
    ----------
    path : Path
        The ``.fmu`` file.

    Raises
    ------
    CoSimulationError
        If the file is not a usable FMI 2.0 co-simulation FMU, or a member name is unsafe
        (:func:`check_member_names`).
    """

    _cache: dict[str, FmuUnit] = {}

    def __init__(self, path: Path):
        self.path = Path(path).resolve()
        check_member_names(self.path)
        try:
            self.description = read_description(self.path)
        except FmuDescriptionError as exc:
            raise CoSimulationError(str(exc)) from None
        # a private directory of our own, removed when the process ends
        self.unzipdir = extract(str(self.path),
                                unzipdir=str(private_temp_dir("slewgear-fmu-")))
        self.sha256 = sha256_file(self.path)
        self.variables = self.description.variables
        self.dependencies = self.description.dependencies

    @classmethod
    def load(cls, path) -> FmuUnit:
        """The unit of ``path``, extracted at most once per process."""
        key = str(Path(path).resolve())
        if key not in cls._cache:
            cls._cache[key] = cls(Path(key))
        return cls._cache[key]

    @property
    def model_identifier(self) -> str:
        """The co-simulation model identifier."""
        return self.description.identifier

    @property
    def can_rollback(self) -> bool:
        """True when the FMU declares canGetAndSetFMUstate."""
        return self.description.can_rollback

    @property
    def has_feedthrough(self) -> bool:
        """True when any output depends directly on an input (or dependencies are undeclared)."""
        return self.description.has_feedthrough

    def variable(self, name: str) -> VariableInfo:
        """A variable by name; :class:`CoSimulationError` if there is none."""
        try:
            return self.variables[name]
        except KeyError:
            raise CoSimulationError(f"{self.path.name} has no variable {name!r}") from None


class Slave:
    """One FMU instance; every FMI call is checked.

    Parameters
    ----------
    unit : FmuUnit
        The FMU.
    name : str
        Instance name.
    """

    def __init__(self, unit: FmuUnit, name: str):
        self.unit, self.name = unit, name
        self.messages: list[tuple[int, str]] = []
        self.time: float | None = None
        self.state = "new"  # new, instantiated, initializing, stepping, discarded, error, fatal
        self._mark = 0

        def logger(env, instance, status, category, message):
            self.messages.append((int(status), message.decode(errors="replace")))

        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu = FMU2Slave(guid=unit.description.guid, unzipDirectory=unit.unzipdir,
                             modelIdentifier=unit.model_identifier, instanceName=name)
        try:
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception as exc:  # fmpy raises a bare Exception for a NULL instance
            raise CoSimulationError(f"instance {name!r}: fmi2Instantiate failed "
                                    f"({unit.path.name}): {exc}{self._errors_since(0)}") from None
        self.state = "instantiated"
        raw = self.fmu._functions  # the checked C functions fmpy loaded (argtypes set)
        self._get_real, self._set_real = raw["fmi2GetReal"], raw["fmi2SetReal"]
        self._do_step = raw["fmi2DoStep"]
        self.calls = 0  # FMI calls made through this object (statistics)

    def _fail(self, function: str, status: int, mark: int):
        self.state = {2: "discarded", 3: "error"}.get(status, "fatal")
        detail = " | ".join(m for s, m in self.messages[mark:] if s >= 2)
        return FMIStatusError(self.name, function, self.time, status, detail)

    def read(self, batch: ValueBatch) -> np.ndarray:
        """Values of a :class:`ValueBatch` (one ``fmi2GetReal`` for Real variables)."""
        if batch.type != "Real":
            return np.array(self.get(batch.variables), dtype=float)
        self.calls += 1
        buf = batch.c_type()
        mark = len(self.messages)
        status = self._get_real(self.fmu.component, batch.c_vr, batch.n, buf)
        if status > 1:
            raise self._fail("fmi2GetReal", status, mark) from None
        return np.frombuffer(buf, dtype=float)

    def write(self, batch: ValueBatch, values) -> None:
        """Set a :class:`ValueBatch` to ``values`` (one ``fmi2SetReal`` for Real variables)."""
        if batch.type != "Real":
            self.set(batch.variables, values)
            return
        self.calls += 1
        buf = batch.c_type(*[float(x) for x in values])
        mark = len(self.messages)
        status = self._set_real(self.fmu.component, batch.c_vr, batch.n, buf)
        if status > 1:
            raise self._fail("fmi2SetReal", status, mark) from None

    def do_step(self, t: float, h: float) -> None:
        """fmi2DoStep from ``t`` by ``h`` (no rollback expected), checked."""
        self.calls += 1
        self.time = t
        mark = len(self.messages)
        status = self._do_step(self.fmu.component, t, h, True)
        if status > 1:
            raise self._fail("fmi2DoStep", status, mark) from None

    def _errors_since(self, mark: int) -> str:
        errs = [m for s, m in self.messages[mark:] if s >= 2]
        return ("; " + " | ".join(errs)) if errs else ""

    def call(self, function: str, *args, **kwargs):
        """Call ``self.fmu.<function>`` and check its status.

        Raises
        ------
        FMIStatusError
            For discard, error or fatal; the instance's state is updated first.
        """
        mark = len(self.messages)
        self.calls += 1
        try:
            return getattr(self.fmu, function)(*args, **kwargs)
        except FMICallException as exc:
            raise self._fail("fmi2" + function[0].upper() + function[1:], int(exc.status),
                             mark) from None

    def errors_logged_since(self, mark: int) -> list[str]:
        """Messages of status error or worse logged since ``mark`` (an index into messages)."""
        return [m for s, m in self.messages[mark:] if s >= 3]

    def get(self, variables) -> list:
        """Values of ``variables`` (a list of ``VariableInfo`` of one type)."""
        if not variables:
            return []
        vrs = [v.vr for v in variables]
        kind = variables[0].type
        if kind == "Real":
            return self.call("getReal", vrs)
        if kind in ("Integer", "Enumeration"):
            return self.call("getInteger", vrs)
        if kind == "Boolean":
            return self.call("getBoolean", vrs)
        return self.call("getString", vrs)

    def set(self, variables, values) -> None:
        """Set ``variables`` (of one type) to ``values``."""
        if not variables:
            return
        vrs = [v.vr for v in variables]
        kind = variables[0].type
        if kind == "Real":
            self.call("setReal", vrs, [float(x) for x in values])
        elif kind in ("Integer", "Enumeration"):
            self.call("setInteger", vrs, [int(x) for x in values])
        elif kind == "Boolean":
            self.call("setBoolean", vrs, [bool(x) for x in values])
        else:
            self.call("setString", vrs, [str(x) for x in values])

    def recycle(self) -> bool:
        """Bring the instance back to *instantiated* for another run (fmi2Reset).

        Terminates it first when it is stepping. FMI 2.0 allows fmi2Reset in every state but
        fatal; fmi2Terminate only after initialisation (the FMUs' loader refuses it in
        initialisation mode).

        Returns
        -------
        bool
            False when the instance cannot be reused (fatal, closed, or a call failed); the
            caller must then :meth:`close` it and instantiate a new one.
        """
        if self.state in ("fatal", "closed", "new"):
            return False
        try:
            if self.state in ("stepping", "discarded"):
                self.fmu.terminate()
            self.fmu.reset()
        except Exception:  # noqa: BLE001 - any failure: the caller instantiates afresh
            return False
        self.state, self.time = "instantiated", None
        self.messages.clear()
        return True

    def close(self) -> None:
        """Terminate and free as the instance's state allows; never raises."""
        try:
            if self.state in ("stepping", "discarded"):
                try:
                    self.fmu.terminate()
                except Exception:  # noqa: BLE001 - clean-up goes on regardless
                    pass
            if self.state != "fatal":
                self.fmu.freeInstance()
        except Exception:  # noqa: BLE001
            pass
        finally:
            self.state = "closed"


class InstancePool:
    """Live instances kept across runs, one per (FMU, instance name), reset between runs.

    A process that runs many co-simulations of the same system (an optimiser's worker)
    instantiates each FMU once: :meth:`acquire` hands out a recycled instance
    (fmi2Terminate + fmi2Reset) when there is one and instantiates otherwise; :meth:`release`
    takes it back. Instances that cannot be reset (after fmi2Fatal) are freed and replaced.

    Attributes
    ----------
    instantiated : int
        fmi2Instantiate calls made.
    reused : int
        Runs that used a recycled instance.
    """

    def __init__(self):
        self._idle: dict[tuple[str, str], Slave] = {}
        self.instantiated = 0
        self.reused = 0

    def acquire(self, unit: FmuUnit, name: str) -> Slave:
        """An instance of ``unit`` called ``name``, in state *instantiated*."""
        slave = self._idle.pop((unit.sha256, name), None)
        if slave is not None:
            if slave.recycle():
                self.reused += 1
                return slave
            slave.close()
        self.instantiated += 1
        return Slave(unit, name)

    def release(self, slave: Slave) -> None:
        """Take ``slave`` back for reuse (it is reset on the next :meth:`acquire`)."""
        key = (slave.unit.sha256, slave.name)
        if slave.state in ("fatal", "closed") or key in self._idle:
            slave.close()
            return
        self._idle[key] = slave

    def close(self) -> None:
        """Terminate and free every idle instance."""
        for slave in self._idle.values():
            slave.close()
        self._idle.clear()
