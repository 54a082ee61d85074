"""The energy audit of results.json: documented keys, and a scale to judge the error by."""

import numpy as np

from orchestrator.cosim.energy import energy_audit
from orchestrator.cosim.exchange import Link
from orchestrator.fmu.description import VariableInfo


def _var(name, unit):
    return VariableInfo(name, 0, "Real", "output", "continuous", unit, "", None, None)


class _Result:
    def __init__(self, data):
        self.data = data


def test_audit_of_a_known_bond():
    """tau = 1 N.m, omega ramping 0..1 rad/s over 10 steps of 0.1 s: sink side is the exact
    work 0.5 J less the last half step, source side the left Riemann sum, error H/2."""
    H = 0.1
    omega = np.linspace(0.0, 1.0, 11)
    links = [Link(0, _var("tau", "N.m"), 1, _var("tau", "N.m"), "drive.tau", "beam.tau"),
             Link(1, _var("omega", "rad/s"), 0, _var("omega", "rad/s"), "beam.omega",
                  "drive.omega")]
    audit = energy_audit(links, H, _Result({"drive.tau": np.ones(11), "beam.omega": omega}))
    entry = audit["drive.tau -> beam.tau"]
    assert set(entry) == {"speed", "energy_source_side", "energy_sink_side", "energy_error",
                          "energy_transferred", "energy_error_relative"}
    assert entry["speed"] == "beam.omega"
    assert np.isclose(entry["energy_source_side"], 0.45)  # H * sum(0, 0.1, ..., 0.9)
    assert np.isclose(entry["energy_sink_side"], 0.5)     # trapezoid of omega: exact for a ramp
    assert np.isclose(entry["energy_error"], 0.05)
    assert np.isclose(entry["energy_transferred"], 0.45)
    assert np.isclose(entry["energy_error_relative"], 0.05 / 0.45)


def test_a_pair_without_its_speed_recorded_is_left_out():
    links = [Link(0, _var("tau", "N.m"), 1, _var("tau", "N.m"), "drive.tau", "beam.tau")]
    assert energy_audit(links, 0.1, _Result({"drive.tau": np.ones(3)})) == {}
