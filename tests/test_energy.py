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


def test_history_plot_uses_a_log_axis_only_over_decades_and_shows_every_marker(tmp_path):
    """Issue 12 item 24: 1.85x10^2 log ticks over a narrow range; markers under the line."""
    from orchestrator.design.report import history_figure

    narrow = [{"objective": 185.0 - i, "feasible": True} for i in range(10)]
    wide = [{"objective": 10.0 ** -i, "feasible": i % 3 != 0} for i in range(6)]
    for history, scale in ((narrow, "linear"), (wide, "log")):
        fig = history_figure(history, "t")
        ax = fig.axes[0]
        assert ax.get_yscale() == scale
        line = next(ln for ln in ax.lines if ln.get_label() == "best feasible")
        markers = [ln for ln in ax.lines if ln.get_label() in ("feasible", "infeasible")]
        assert all(m.get_zorder() > line.get_zorder() for m in markers)
        fig.savefig(tmp_path / f"{scale}.png")


def _structure_energy_drift(structure, x0, t_end=10.0, joint_inertia=None):
    """Largest relative change of T + V along the unforced, undamped motion."""
    from scipy.integrate import solve_ivp

    sol = solve_ivp(lambda t, x: structure.derivatives(t, x, np.zeros(structure.n_joints),
                                                       joint_inertia),
                    (0, t_end), x0, method="DOP853", rtol=1e-12, atol=1e-14)
    assert sol.success
    e = np.array([structure.energy(sol.y[:, k], joint_inertia) for k in range(sol.y.shape[1])])
    return np.max(np.abs(e - e[0])) / e[0]


def test_two_beam_mass_matrix_variants_conserve_energy():
    """The derived and clamped mass matrices (their cos(theta_2) terms now include M_1[a,a]
    and, for clamped, psi'(L) blocks) with velocity forces from the same kinetic energy:
    T + V is constant. DOP853 at rtol 1e-12 keeps the drift near 1e-11; 1e-8 is the bound of
    tests/test_structures.py. The printed matrix's energy is checked there."""
    from slewgear import ArticulatedBeams, BeamParams

    x0 = np.r_[0.1, 0.5, 0.01, -0.002, 0.02, 0.001, 0.3, -0.5, 0.1, 0.05, -0.2, 0.1]
    for variant in ("derived", "clamped"):
        ab = ArticulatedBeams(BeamParams(n_modes=2), mass_matrix=variant)
        assert _structure_energy_drift(ab, x0) < 1e-8, variant
        assert _structure_energy_drift(ab, x0, 3.0, np.array([0.02, 0.005])) < 1e-8, variant
