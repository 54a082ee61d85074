"""The monolithic reference: the seed's six slews and the Fig 6 / Fig 7 claims that hold."""

import numpy as np
import pytest

from slewgear import paper, seed_loop
from slewgear.reference import main, simulate, summarize


@pytest.fixture(scope="module")
def single_runs():
    return {case: simulate(seed_loop("single", case), t_end=8.0) for case in paper.CASES}


@pytest.fixture(scope="module")
def two_runs():
    return {case: simulate(seed_loop("two", case), t_end=8.0) for case in paper.CASES}


@pytest.mark.parametrize("case", paper.CASES)
def test_single_beam_slews_90_degrees(single_runs, case):
    res = single_runs[case]
    assert res.success, res.message
    s = summarize(res, 1)
    assert abs(s["theta_6s"] - 90.0) < 1.5
    assert abs(s["theta_8s"] - 90.0) < 0.5
    for key in ("tau_peak", "E_peak", "current_peak"):  # reported, finite, positive
        assert np.isfinite(s[key]) and s[key] > 0


def test_fig6_first_mode_ordering(single_runs):
    """Fig 6(d): circular > general noncircular > optimal integrated."""
    peak = {c: summarize(r, 1)["q[1]_peak"] for c, r in single_runs.items()}
    assert peak["circular"] > peak["general"] > peak["optimal"]


def test_fig6_circular_first_mode_peak_near_paper(single_runs):
    """The paper: 0.1 near 0.3 s for circular gears; ours 0.106 at 0.25 s (docs/reproduction.md)."""
    s = summarize(single_runs["circular"], 1)
    assert s["q[1]_peak"] == pytest.approx(paper.FIRST_MODE_PEAK_SINGLE["circular"], rel=0.1)
    assert 0.2 <= s["q[1]_peak_time"] <= 0.35


def test_noncircular_gears_reduce_peak_torque(single_runs):
    tau = {c: summarize(r, 1)["tau_peak"] for c, r in single_runs.items()}
    assert tau["general"] < tau["circular"] and tau["optimal"] < tau["circular"]


@pytest.mark.parametrize("case", paper.CASES)
def test_two_beam_slews_90_degrees(two_runs, case):
    res = two_runs[case]
    assert res.success, res.message
    s = summarize(res, 2)
    assert abs(s["theta[1]_8s"] - 90.0) < 1.0
    assert abs(s["theta[2]_8s"] - 90.0) < 1.0


@pytest.mark.parametrize("mode, beam", [("q[1]", "beam 1 mode 1"), ("q[2]", "beam 1 mode 2"),
                                        ("q[3]", "beam 2 mode 1"), ("q[4]", "beam 2 mode 2")],
                         ids=lambda v: v)
def test_fig7_optimal_reduces_mode_peaks(two_runs, mode, beam):
    """Section 5.2: the optimal design reduces both beams' modes against both other cases."""
    peak = {c: np.max(np.abs(r.signal(mode))) for c, r in two_runs.items()}
    assert peak["circular"] > peak["general"] > peak["optimal"], beam


def test_reference_agrees_with_an_independent_integrator(single_runs):
    """Radau (default) against LSODA on the stiffest case: the oracle does not depend on the
    integrator to 1e-5 of each signal's peak (both run at tolerances far tighter)."""
    other = simulate(seed_loop("single", "circular"), t_end=2.0, method="LSODA",
                     rtol=1e-10, atol=1e-12)
    ref = single_runs["circular"]
    k = other.t.size
    for i in range(8):
        peak = np.max(np.abs(ref.x[i]))
        assert np.max(np.abs(other.x[i] - ref.x[i, :k])) < 1e-5 * peak


def test_dc_motor_drive_runs_and_is_slower():
    dc = simulate(seed_loop("single", "circular", drive="dc"), t_end=8.0)
    assert dc.success
    ideal_rate = 1.38  # the ideal drive's peak rate, ~1.38 rad/s
    assert np.max(dc.signal("theta_dot")) < ideal_rate


def test_output_grid_must_divide_span():
    with pytest.raises(ValueError, match="dt_out"):
        simulate(seed_loop(), t_end=1.0, dt_out=0.3)


def test_cli_prints_table_and_saves_figures(tmp_path, capsys):
    assert main(["--structure", "single", "--t-end", "2", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "q[1]_peak" in out and "circular" in out
    # every row of the table has its unit (issue 12 item 22)
    rows = {line.split()[0]: line.split()[1] for line in out.splitlines()
            if line[:1] in "tqEc" and len(line.split()) == 5}
    assert rows["q[1]_peak"] == "m"  # (no theta_6s row: --t-end 2)
    assert rows["q[1]_peak_time"] == "s" and rows["tau_peak"] == "N.m"
    assert rows["E_peak"] == "V" and rows["current_peak"] == "A"
    for name in ("fig6_single_beam_ideal.png", "fig3_gear_single_general.png",
                 "fig3_gear_single_optimal.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_cli_bad_usage_exits_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--structure", "three"])
    assert e.value.code == 2


def test_summary_units_cover_every_key(single_runs):
    from slewgear.reference import summary_unit

    res = single_runs["optimal"]
    assert all(summary_unit(k) for k in summarize(res, 1))
    assert summary_unit("theta[2]_8s") == "deg" and summary_unit("tau[1]_peak") == "N.m"
