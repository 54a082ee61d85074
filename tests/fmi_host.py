"""A minimal FMI 2.0 host for the tests: open an FMU slave, look variables up by name."""

from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    calloc,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    free,
)

_EXTRACTED = {}


class Slave:
    """One instance with a message log; ``slave["name"]`` reads, ``slave["name"] = v`` writes."""

    def __init__(self, fmu_path, instance_name="inst"):
        key = str(fmu_path)
        if key not in _EXTRACTED:  # extract each FMU once per process
            _EXTRACTED[key] = (read_model_description(key), extract(key))
        self.md, unzipdir = _EXTRACTED[key]
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.messages = []

        def logger(env, instance, status, category, message):
            self.messages.append((status, message.decode(errors="replace")))

        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=unzipdir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)

    def _vr(self, name):
        return [self.vars[name].valueReference]

    def __getitem__(self, name):
        v = self.vars[name]
        if v.type == "Integer":
            return self.fmu.getInteger(self._vr(name))[0]
        return self.fmu.getReal(self._vr(name))[0]

    def __setitem__(self, name, value):
        if self.vars[name].type == "Integer":
            self.fmu.setInteger(self._vr(name), [int(value)])
        else:
            self.fmu.setReal(self._vr(name), [float(value)])

    def initialize(self, parameters=None, start_time=0.0):
        self.fmu.setupExperiment(startTime=start_time)
        for k, v in (parameters or {}).items():
            self[k] = v
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def outputs(self):
        return {n: self[n] for n, v in self.vars.items() if v.causality == "output"}

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()
