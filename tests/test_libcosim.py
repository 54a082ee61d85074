"""A third-party importer: libcosim (libcosimpy) loads and steps our FMUs."""

import numpy as np
import pytest

from slewgear.components import FlexBeamComponent, MotorGearComponent

libcosim = pytest.importorskip("libcosimpy.CosimExecution")

NS = 1_000_000_000


def test_libcosim_loads_and_steps_beam_and_drive(built_fmus):
    from libcosimpy.CosimEnums import CosimVariableType  # noqa: F401 (API check)
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    H = 1e-3
    ex = CosimExecution.from_step_size(step_size=int(H * NS))
    slaves = {}
    for name, model in (("beam", "FlexBeam"), ("drive", "MotorGear")):
        s = CosimLocalSlave(fmu_path=str(built_fmus[model]), instance_name=name)
        assert s.ptr(), f"libcosim could not load {model}"
        slaves[name] = ex.add_local_slave(s)
    vr = {n: {v.name.decode(): v.reference for v in ex.slave_variables(i)}
          for n, i in slaves.items()}
    # open loop: a constant command through the drive into the beam (beam -> drive feedback)
    for (src, out), (dst, inp) in ((("drive", "tau"), ("beam", "tau")),
                                   (("drive", "J_reflected"), ("beam", "J_drive")),
                                   (("beam", "theta"), ("drive", "theta")),
                                   (("beam", "theta_dot"), ("drive", "theta_dot"))):
        assert ex.connect_real_variables(slaves[src], vr[src][out], slaves[dst], vr[dst][inp]) == 0
    assert ex.real_initial_value(slaves["drive"], vr["drive"]["E"], 1.0)
    last = CosimObserver.create_last_value()
    ex.add_observer(last)
    assert ex.step(step_count=200)
    theta = last.last_real_values(slaves["beam"], [vr["beam"]["theta"]])[0]

    # the same Jacobi exchange on the components (libcosim's fixed-step algorithm is Jacobi)
    beam, drive = FlexBeamComponent(), MotorGearComponent()
    beam.initialize()
    drive.set("E", 1.0)
    drive.initialize()
    for k in range(200):
        y_beam = (beam.get("theta"), beam.get("theta_dot"))
        y_drive = (drive.get("tau"), drive.get("J_reflected"))
        beam.set("tau", y_drive[0])
        beam.set("J_drive", y_drive[1])
        drive.set("theta", y_beam[0])
        drive.set("theta_dot", y_beam[1])
        beam.step(k * H, H)
        drive.step(k * H, H)
    assert theta > 0.01
    assert np.isclose(theta, beam.get("theta"), rtol=1e-9, atol=0)


@pytest.mark.parametrize("model", ["MotorGear", "FlexBeam", "ArticulatedBeam", "Controller",
                                   "ArticulatedController"])
def test_every_fmu_loads_and_steps_in_libcosim(built_fmus, model):
    """Conformance with a third-party importer: each FMU alone, default start values."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_step_size(step_size=int(1e-3 * NS))
    slave = CosimLocalSlave(fmu_path=str(built_fmus[model]), instance_name="x")
    assert slave.ptr()
    ex.add_local_slave(slave)
    assert ex.step(step_count=10)
    assert ex.status().current_time == 10 * int(1e-3 * NS)
