"""The study's pieces on their own: fronts, knees, the monotone mapping, the hypervolume and its
stopping rule, categorical variables, the tip terms and the deflection bound, and what the
report draws from the fronts. No co-simulation here: records are made by hand or by a fake
evaluator, so every expected value is known exactly."""

import copy
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from orchestrator.design.evaluation import constraint_values, objective_terms
from orchestrator.design.problem import DesignVariable, design_problem
from orchestrator.scenario import ScenarioError, parse_scenario
from orchestrator.study.answer import CIRCULAR, CONVEX, answer, moved, nesting
from orchestrator.study.bounds import PROBE_STEP, VERDICTS, at_bounds, beyond, probe_points
from orchestrator.study.fronts import front, knee
from orchestrator.study.search import (
    compared_change,
    compared_peaks,
    converged_at,
    feasible_front,
    hypervolume,
    run_family,
    to_problem_coordinates,
)
from orchestrator.study.section import study_spec

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "scenarios" / "single_beam_study.json"


def rec(key, peak, settle, feasible=True, **design):
    return {"key": key, "feasible": feasible, "design": design,
            "terms": {"tip_peak": peak, "tip_settling_time": settle}}


@pytest.fixture(scope="module")
def spec():
    return study_spec(parse_scenario(json.loads(SHIPPED.read_text()), SHIPPED))


# -- fronts and knees ----------------------------------------------------------------------------

def test_front_keeps_the_non_dominated_feasible_designs_once():
    recs = [rec("a", 0.05, 3.0), rec("b", 0.04, 4.0), rec("c", 0.06, 3.5),  # c dominated by a
            rec("d", 0.01, 2.0, feasible=False),                           # infeasible
            rec("a", 0.05, 3.0),                                            # a again
            rec("e", 0.05, 3.0),                                            # a's objectives
            rec("f", 0.03, 6.0)]
    assert [r["key"] for r in front(recs)] == ["a", "b", "f"]  # by settling time
    assert feasible_front(recs).tolist() == [[0.03, 6.0], [0.04, 4.0], [0.05, 3.0]]


def test_front_of_designs_not_simulated_is_empty():
    assert front([{"key": "x", "feasible": False, "terms": {}}]) == []
    assert knee([]) is None


def test_knee_is_nearest_the_utopia_point_of_the_scaled_front():
    # scaled to [0, 1]: (0, 1), (0.1, 0.2), (1, 0): the middle one is nearest (0, 0)
    recs = [rec("fast", 0.10, 2.0), rec("mid", 0.028, 2.2), rec("slow", 0.01, 4.0)]
    assert knee(recs)["key"] == "mid"
    # a front of one design is its own knee
    assert knee([recs[0]])["key"] == "fast"


# -- the monotone mapping ------------------------------------------------------------------------

def test_monotone_knots_are_non_increasing_and_inside_their_box(spec):
    fam = next(f for f in spec.families if f.name == "freeform_convex")
    rng = np.random.default_rng(0)
    (idx,) = fam.monotone
    idx = list(idx)
    variables = fam.problem.variables
    for x in rng.uniform(0.0, 1.0, size=(200, len(variables))):
        u = to_problem_coordinates(fam, x)
        knots = [variables[i].from_search(u[i]) for i in idx]
        assert all(a >= b - 1e-12 for a, b in zip(knots, knots[1:], strict=False))
        assert all(variables[i].lower - 1e-12 <= k <= variables[i].upper + 1e-12
                   for i, k in zip(idx, knots, strict=True))
        others = [i for i in range(len(x)) if i not in idx]
        assert np.array_equal(u[others], np.asarray(x)[others])  # the rest untouched
    # the first knot is free; x = 1 on a later one gives the previous knot exactly
    x = np.full(len(variables), 0.5)
    x[idx[1]] = 1.0
    u = to_problem_coordinates(fam, x)
    assert variables[idx[1]].from_search(u[idx[1]]) == pytest.approx(
        variables[idx[0]].from_search(u[idx[0]]))


def test_each_drive_of_the_two_beams_has_its_own_knot_sequence():
    path = ROOT / "scenarios" / "two_beam_study.json"
    fam = study_spec(parse_scenario(json.loads(path.read_text()), path)).families[-1]
    variables = fam.problem.variables
    rng = np.random.default_rng(1)
    for x in rng.uniform(0.0, 1.0, size=(50, len(variables))):
        u = to_problem_coordinates(fam, x)
        for seq in fam.monotone:
            knots = [variables[i].from_search(u[i]) for i in seq]
            assert all(a >= b - 1e-12 for a, b in zip(knots, knots[1:], strict=False))
    assert [variables[i].name for i in fam.monotone[1]] == [f"drive2.knot[{k}]"
                                                           for k in range(1, 5)]


# -- the hypervolume and the stopping rule -------------------------------------------------------

def test_hypervolume_of_a_staircase():
    F = [[0.02, 6.0], [0.05, 2.0], [0.09, 1.0]]
    # reference (0.1, 8): normalised (0.2, 0.75), (0.5, 0.25), (0.9, 0.125): the staircase
    expected = (1 - 0.2) * (1 - 0.75) + (1 - 0.5) * (0.75 - 0.25) + (1 - 0.9) * (0.25 - 0.125)
    assert hypervolume(F, (0.1, 8.0)) == pytest.approx(expected, rel=1e-12)
    assert hypervolume(F + [[0.2, 0.5]], (0.1, 8.0)) == pytest.approx(expected)  # outside
    assert hypervolume(np.empty((0, 2)), (0.1, 8.0)) == 0.0


def test_stopping_rule_needs_a_whole_window_below_the_tolerance():
    hv = [{"hypervolume": v} for v in (0.0, 0.0, 0.0, 0.0)]
    assert not converged_at(hv, 0.005, 3)  # an empty front never converges
    hv = [{"hypervolume": v} for v in (0.30, 0.40, 0.401, 0.402)]
    assert not converged_at(hv, 0.005, 3)  # 0.402 against 0.30, three generations back
    hv.append({"hypervolume": 0.4021})     # against 0.40: (0.4021 - 0.40) / 0.4021 = 0.52 %
    assert not converged_at(hv, 0.005, 3)
    hv.append({"hypervolume": 0.4029})     # against 0.401: 0.47 %
    assert converged_at(hv, 0.005, 3)
    assert not converged_at(hv[-3:], 0.005, 3)  # fewer generations than the window + 1


def test_compared_peaks_are_the_smallest_peak_settled_by_each_time():
    F = [[0.02, 6.0], [0.05, 2.0], [0.03, 4.0]]
    assert compared_peaks(F, (1.0, 2.0, 3.0, 4.0, 7.0)) == [None, 0.05, 0.05, 0.03, 0.02]
    assert compared_peaks(np.empty((0, 2)), (2.0,)) == [None]
    assert compared_peaks(F, ()) == []


def test_stopping_rule_with_compared_peaks_waits_for_the_numbers_the_answer_reads():
    """A front that gains a better design at one settling time barely moves the hypervolume
    (an area over the whole box); with ``compared`` the rule waits until no compared peak
    moved, and a time first reached inside the window is a move."""
    flat = [0.400, 0.401, 0.4012, 0.4013]  # within 0.5 % over 3 generations
    peaks = [[None, 0.05], [None, 0.05], [None, 0.049], [None, 0.045]]  # 10 % at the 2nd time
    h = [{"hypervolume": v, "compared": c} for v, c in zip(flat, peaks, strict=True)]
    assert converged_at(h, 0.005, 3)                     # the hypervolume alone
    assert not converged_at(h, 0.005, 3, compared=0.01)
    change, j = compared_change(h, 3)
    assert j == 1 and change == pytest.approx(0.005 / 0.045)
    h.append({"hypervolume": 0.4013, "compared": [None, 0.0449]})
    assert not converged_at(h, 0.005, 3, compared=0.01)  # 0.049 three back: 9 %
    for _ in range(3):
        h.append({"hypervolume": 0.4013, "compared": [None, 0.0449]})
    assert converged_at(h, 0.005, 3, compared=0.01)
    assert compared_change(h, 3) == (0.0, None)
    h.append({"hypervolume": 0.4013, "compared": [0.09, 0.0449]})  # the first settled by t0
    assert compared_change(h, 3) == (math.inf, 0)
    assert not converged_at(h, 0.005, 3, compared=0.01)
    # a record of a run before the compared peaks were kept: no change known
    assert math.isnan(compared_change([{"hypervolume": 0.4}] * 4, 3)[0])


@dataclass
class _Var:
    name: str
    lower: float = 0.0
    upper: float = 1.0
    choices: tuple = ()

    def to_search(self, v):
        return v

    def from_search(self, u):
        return u


class _Problem:
    """Two variables; the front is peak = x0, settling = 1 + (1 - x0) (plus x1 as a penalty)."""

    def __init__(self):
        self.variables = (_Var("a"), _Var("b"))

    def constraint_names(self):
        return ["c"]


@dataclass
class _Family:
    name: str = "fake"
    problem: object = None
    monotone: tuple = ()  # no sequences


class _FakeEvaluator:
    def __init__(self):
        self.progress = None
        self.calls = 0

    def records(self, points):
        self.calls += 1
        out = []
        for x in points:
            a, b = float(x[0]), float(x[1])
            out.append({"key": f"{a:.17g},{b:.17g}", "feasible": b < 0.9,
                        "constraints": {"c": 0.9 - b},
                        "terms": {"tip_peak": 0.01 + 0.05 * a + 0.02 * b,
                                  "tip_settling_time": 2.0 + 3.0 * (1 - a) + b}})
        return out


def test_run_family_records_the_hypervolume_of_every_generation_and_stops_on_it():
    family = _Family(problem=_Problem())
    search = {"population": 8, "generations": 60, "seed": 1,
              "convergence": {"tolerance": 0.005, "window": 3}}
    ev = _FakeEvaluator()
    run = run_family(family, ev, search, (0.1, 8.0), progress=False)
    hv = [h["hypervolume"] for h in run.history]
    assert [h["generation"] for h in run.history] == list(range(1, run.generations + 1))
    assert all(b >= a for a, b in zip(hv, hv[1:], strict=False))
    assert run.history[-1]["hypervolume"] == pytest.approx(
        hypervolume(feasible_front(run.records), (0.1, 8.0)))
    assert run.history[-1]["evaluations"] == len({r["key"] for r in run.records})
    assert run.converged == run.generations < 60  # stopped by the rule, not the cap
    assert converged_at(run.history, 0.005, 3)
    assert not converged_at(run.history[:-1], 0.005, 3)
    assert all(h["compared"] == [] for h in run.history)  # no compared times given
    # the compared peaks of every generation, and a rule that also waits for them
    times = (3.0, 4.0, 5.0)
    both = run_family(family, _FakeEvaluator(), dict(search, convergence=dict(
        search["convergence"], compared=0.001)), (0.1, 8.0), progress=False, comparison=times)
    assert both.history[-1]["compared"] == compared_peaks(feasible_front(both.records), times)
    assert [h["hypervolume"] for h in both.history[:run.generations]] == hv  # the same search
    assert both.converged is not None and both.converged > run.converged  # 18 -> 20 here
    assert compared_change(both.history, 3)[0] < 0.001
    # the same search with a smaller cap asks for the same designs (resume with a new budget)
    short = run_family(family, _FakeEvaluator(), dict(search, generations=2), (0.1, 8.0),
                       progress=False)
    assert short.converged is None and short.generations == 2
    assert [r["key"] for r in short.records] == [r["key"] for r in run.records[:16]]


def test_a_replayed_search_stops_where_the_log_ends():
    """--replay-only: the evaluator raises LogEnded at the first generation the log lacks;
    the family keeps the generations before it, not converged, and says why."""
    from orchestrator.design.optimizer import LogEnded

    class _Log(_FakeEvaluator):
        def records(self, points):
            if self.calls == 3:
                raise LogEnded("8 of the 8 designs asked for are not in the log")
            return super().records(points)

    family = _Family(problem=_Problem())
    search = {"population": 8, "generations": 60, "seed": 1,
              "convergence": {"tolerance": 0.005, "window": 3}}
    run = run_family(family, _Log(), search, (0.1, 8.0), progress=False)
    full = run_family(family, _FakeEvaluator(), search, (0.1, 8.0), progress=False)
    assert run.log_ended and run.converged is None and run.generations == 3
    assert run.history == full.history[:3]


# -- categorical variables -----------------------------------------------------------------------

def test_a_categorical_variable_owns_equal_slices_of_the_search_coordinate():
    v = DesignVariable("setpoint.shaper", 1.0, 2.0, 1, choices=(1, 2))
    assert [v.from_search(u) for u in (0.0, 0.49, 0.5, 0.99, 1.0)] == [1, 1, 2, 2, 2]
    assert v.to_search(1) == 0.25 and v.to_search(2) == 0.75
    assert all(v.from_search(v.to_search(c)) == c for c in v.choices)


def _shaping_optimize(method, **variable):
    raw = json.loads(SHIPPED.read_text())
    fam = raw["study"]["families"]["shaping"]
    raw["instances"].update(fam["instances"])
    raw["connections"] += fam["connections"]
    raw["instances"]["controller"]["parameters"]["reference_source"] = 1
    raw.pop("study")
    raw["optimize"] = {"variables": [variable],
                       "objective": [{"type": "peak", "signal": "beam.q[1]"}],
                       "algorithm": {"method": method}}
    return parse_scenario(raw, SHIPPED)


def test_categorical_variables_are_checked():
    ok = design_problem(_shaping_optimize("differential_evolution", name="setpoint.profile",
                                          choices=[1, 2]))
    assert ok.variables[0].choices == (1, 2)
    assert ok.parameters(ok.design([0.9])) == {"setpoint.profile": 2}

    def problems(method, **variable):
        with pytest.raises(ScenarioError) as info:
            design_problem(_shaping_optimize(method, **variable))
        return {p.path: p.message for p in info.value.problems}

    assert "gradient" in problems("SLSQP", name="setpoint.profile",
                                  choices=[1, 2])["$.optimize.variables[0].choices"]
    assert "Integer" in problems("differential_evolution", name="setpoint.T",
                                 choices=[1, 2])["$.optimize.variables[0].name"]
    assert "range" in problems("differential_evolution", name="setpoint.profile",
                               choices=[1, 7])["$.optimize.variables[0].choices[1]"]
    assert "choices" in problems("differential_evolution", name="setpoint.profile",
                                 choices=[1, 2], start=0)["$.optimize.variables[0].start"]


def test_a_categorical_variable_with_bounds_is_refused_by_the_schema():
    with pytest.raises(ScenarioError) as info:
        _shaping_optimize("differential_evolution", name="setpoint.profile", choices=[1, 2],
                          lower=1, upper=2)
    assert any(p.path.startswith("$.optimize.variables[0]") for p in info.value.problems)


# -- the tip terms and the deflection bound ------------------------------------------------------

def test_slew_terms_on_a_known_trajectory():
    t = np.linspace(0.0, 6.0, 6001)
    target = np.pi / 2
    theta = target * (1 - np.exp(-2 * t))               # hub: 2 % band at ln(50)/2 = 1.956 s
    w = -0.05 * np.exp(-0.5 * t) * np.cos(10 * t)      # tip: a decaying 0.05 m oscillation
    joints = [{"angle": "th", "deflection": "w", "target": target, "length": 1.0}]
    terms = [{"type": "slew", "measure": m, "name": m, "joints": joints, "band": 0.02}
             for m in ("tip_peak", "tip_settling_time", "hub_settling_time",
                       "residual_vibration")]
    out = objective_terms(t, {"th": theta, "w": w}, terms)
    assert out["tip_peak"] == pytest.approx(0.05)
    assert out["hub_settling_time"] == pytest.approx(np.log(50) / 2, abs=1e-3)
    tip = theta + w
    outside = np.abs(tip - target) > 0.02 * target
    assert out["tip_settling_time"] == pytest.approx(t[np.flatnonzero(outside)[-1] + 1])
    assert out["tip_settling_time"] > out["hub_settling_time"]  # the tip still swings
    k = np.searchsorted(t, out["hub_settling_time"])
    assert out["residual_vibration"] == pytest.approx(np.max(np.abs(w[k:])))
    # never settled: the run's length, as for settling_time
    out = objective_terms(t, {"th": 0 * t, "w": w}, terms[1:3])
    assert out["tip_settling_time"] == out["hub_settling_time"] == 6.0


def test_tip_deflection_constraint_on_a_known_trajectory():
    t = np.linspace(0.0, 1.0, 11)
    c = [{"type": "tip_deflection", "name": "tip", "signals": ["w1", "w2"],
          "lengths": [1.0, 2.0], "fraction": 0.1}]
    data = {"w1": 0.08 * np.sin(t), "w2": -0.25 * t}
    assert constraint_values(t, data, c)["tip"] == pytest.approx(-0.05)  # beam 2: 0.2 - 0.25


def test_the_study_resolves_the_beam_length_and_refuses_it_as_a_variable(spec):
    fam = spec.families[0]
    slew = [term for term in fam.problem.objective if term["type"] == "slew"]
    assert {j["length"] for term in slew for j in term["joints"]} == {1.0}
    assert spec.reference == (0.1, 8.0)  # the deflection bound and the horizon
    raw = json.loads(SHIPPED.read_text())
    raw["study"]["families"]["regulator"]["variables"].append(
        {"name": "beam.L", "lower": 0.5, "upper": 2.0, "start": 1.0})
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, SHIPPED))
    assert any("beam length beam.L fixed" in p.message for p in info.value.problems)
    raw = json.loads(SHIPPED.read_text())
    raw["study"]["objectives"]["joints"][0]["deflection"] = "drive.tau"
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, SHIPPED))
    assert "$.study.objectives.joints[0].deflection" in {p.path for p in info.value.problems}


def test_shared_problems_of_the_study_are_reported_once():
    raw = json.loads(SHIPPED.read_text())
    raw["study"]["constraints"][1]["signal"] = "beam.nothing"
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, SHIPPED))
    paths = [p.path for p in info.value.problems]
    assert paths.count("$.study.constraints[1].signal") == 1
    assert len(paths) == len(set(paths))


@pytest.mark.parametrize("edit, path", [
    (lambda st: st["regulator"].update(controller="ctrl"), "$.study.regulator.controller"),
    (lambda st: st["constraints"][4].update(drive="drv"), "$.study.constraints[4].drive"),
    (lambda st: st["constraints"][1].update(signal="nobody.E"), "$.study.constraints[1].signal"),
], ids=["regulator.controller", "min_ratio.drive", "signal_bounds.signal"])
def test_an_unknown_instance_in_a_shared_field_is_reported_once(edit, path):
    """The families list different instances (shaping adds the set-point), so the messages of
    a shared field differed and each family's copy was printed (issue 22 item 13)."""
    raw = json.loads(SHIPPED.read_text())
    edit(raw["study"])
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, SHIPPED))
    paths = [p.path for p in info.value.problems]
    assert paths.count(path) == 1, paths


def test_lqr_gains_depend_on_q_over_r_only():
    """Why the regulator boxes vary every Q weight and hold R: scaling Q and R together
    gives the same gains, so a variable R would add a direction along which nothing moves."""
    from slewgear import BeamParams, SingleBeam, design_gain

    sb = SingleBeam(BeamParams())
    Q = np.diag([80.0, 1e-3, 1e-3, 1e-3, 100.0, 1e-3, 1e-3, 1e-3])
    G1 = design_gain(sb, Q, np.diag([100.0])).G
    G2 = design_gain(sb, 7.0 * Q, np.diag([700.0])).G
    assert np.allclose(G1, G2, rtol=1e-7, atol=0)


# -- what the report draws from the fronts -------------------------------------------------------

def test_answer_compares_the_best_circular_and_convex_designs_at_each_time():
    fronts = {"reg": [rec("r1", 0.09, 2.5), rec("r2", 0.04, 4.0)],
              "shape": [rec("s1", 0.03, 3.0)],
              "hyp": [rec("h1", 0.01, 2.1)],            # not convex: not a gear to cut
              "conv": [rec("c1", 0.05, 2.2), rec("c2", 0.035, 3.5)]}
    kinds = {"reg": CIRCULAR, "shape": CIRCULAR, "hyp": "noncircular, not convex",
             "conv": CONVEX}
    rows = {r["settling"]: r for r in answer(fronts, kinds, (2.0, 2.5, 3.0, 4.0))}
    assert rows[2.0]["circular"] is None and rows[2.0]["convex"] is None
    assert rows[2.5]["circular"]["key"] == "r1" and rows[2.5]["convex"]["key"] == "c1"
    assert rows[2.5]["gain"] == pytest.approx(0.05 / 0.09 - 1)
    assert rows[3.0]["circular"]["family"] == "shape"
    assert rows[4.0]["convex"]["key"] == "c2" and rows[4.0]["gain"] > 0


def test_a_family_behind_one_its_box_holds_is_listed_where_it_is():
    @dataclass
    class Fam:
        name: str
        contains: tuple = ()

    fronts = {"ratio": [rec("a", 0.09, 2.5), rec("b", 0.0321, 4.0)],
              "shaping": [rec("c", 0.0306, 4.0), rec("d", 0.05, 3.0), rec("e", 0.2, 2.0)]}
    families = [Fam("ratio", ("shaping",)), Fam("shaping")]
    [pair] = nesting(families, fronts, (1.0, 2.0, 2.5, 3.0, 4.0))
    assert (pair["outer"], pair["inner"]) == ("ratio", "shaping")
    # 1 s: neither settles; 2 s: only the inner; 2.5 s: the outer is below; 3 and 4 s: above
    assert pair["behind"] == [{"settling": 2.0, "outer": None, "inner": 0.2},
                              {"settling": 3.0, "outer": 0.09, "inner": 0.05},
                              {"settling": 4.0, "outer": 0.0321, "inner": 0.0306}]
    assert nesting(families, {"ratio": fronts["ratio"]}, (4.0,)) == []  # inner not run
    from orchestrator.study.report import _nesting

    text = "\n".join(_nesting([pair]))
    assert ("| ratio | shaping | 2 s (none settled; 0.2 m); 3 s (0.09 against 0.05 m, +80.0 %); "
            "4 s (0.0321 against 0.0306 m, +4.9 %) |") in text
    ahead = nesting(families, {"ratio": [rec("e", 0.03, 3.0)], "shaping": fronts["shaping"]},
                    (3.0, 4.0))
    assert ahead[0]["behind"] == [] and "none (converged against it)" in "\n".join(
        _nesting(ahead))
    # the inner family's own design in the outer one, re-simulated: equal to the last digits
    same = nesting(families, {"ratio": [rec("f", 0.0192844021744, 3.0)],
                              "shaping": [rec("g", 0.0192844010065, 3.0)]}, (3.0,))
    assert same[0]["behind"] == []
    apart = nesting(families, {"ratio": [rec("f", 0.01929, 3.0)],
                               "shaping": [rec("g", 0.01928, 3.0)]}, (3.0,))
    assert [b["settling"] for b in apart[0]["behind"]] == [3.0]  # 0.05 % is a gap


def test_the_shipped_free_ratio_family_holds_the_1_to_1_shaping_family(spec):
    ratio = next(f for f in spec.families if f.name == "shaping_ratio")
    assert ratio.contains == ("shaping",)
    # shaping's drive is the 1:1 one: N_p = K_t/R_a of the Table 1a motor (the FMU's 0)
    assert ratio.contains_at == {"shaping": {"drive.Np": pytest.approx(9.3e-3 / 1.1)}}
    shaping = next(f for f in spec.families if f.name == "shaping")
    assert shaping.problem.fixed_value("drive.Np") == 0.0
    assert shaping.problem.fixed_value("drive.Kt") == pytest.approx(9.3e-3)
    assert shaping.problem.fixed_value("lqr.Q[5]") == 100.0
    assert shaping.problem.fixed_value("drive.nothing") is None
    # the non-convex law's box holds every convex design: the same variables, one fewer
    # constraint
    hyp = next(f for f in spec.families if f.name == "hyperbolic")
    assert hyp.contains == ("hyperbolic_convex",) and hyp.contains_at == {"hyperbolic_convex": {}}


_AT_1_TO_1 = {"family": "shaping", "at": {"drive.Np": 9.3e-3 / 1.1}}


@pytest.mark.parametrize("change, message", [
    (lambda f: f["shaping_ratio"].update(contains=["nope"]),
     "expected another family of the study"),
    (lambda f: f["shaping_ratio"].update(contains=["shaping_ratio"]),
     "expected another family of the study"),
    (lambda f: f["shaping_ratio"].update(contains=["hyperbolic"]),
     "expected hyperbolic's design variable drive.c1 among shaping_ratio's"),
    (lambda f: f["shaping_ratio"]["variables"][8].update(upper=3.0),
     "expected shaping_ratio's box of setpoint.T to hold shaping's [0.2, 8] but found [0.2, 3]"),
    (lambda f: f["shaping_ratio"]["variables"][11].update(choices=[0, 1]),
     "expected shaping_ratio's box of setpoint.shaper to hold shaping's [1, 2] but found [0, 1]"),
    (lambda f: f["shaping_ratio"].update(regulator={"plant": "drive"}),
     "expected shaping's LQR design (plant 'unit_torque') in shaping_ratio but found 'drive'"),
    # shaping's own N_p is the FMU's 0 (which the drive reads as K_t/R_a): outside the box
    (lambda f: f["shaping_ratio"].update(contains=["shaping"]),
     "expected shaping_ratio's box of drive.Np to hold shaping's drive.Np = 0 but found "
     "[0.000845455, 0.211364] (give its value in \"at\""),
    (lambda f: f["shaping_ratio"].update(contains=[dict(_AT_1_TO_1, at={"drive.Np": 1.0})]),
     "expected shaping_ratio's box of drive.Np to hold shaping's drive.Np = 1 but found"),
    (lambda f: f["shaping_ratio"].update(contains=[
        dict(_AT_1_TO_1, at={"drive.Np": 0.01, "setpoint.T": 2.0})]),
     "expected a variable of shaping_ratio that shaping does not vary but found 'setpoint.T'"),
    (lambda f: f["shaping_ratio"].update(contains=[_AT_1_TO_1, _AT_1_TO_1]),
     "expected each family once but found 'shaping' again"),
])
def test_a_contains_claim_the_boxes_do_not_bear_is_refused_at_its_place(change, message):
    raw = json.loads(SHIPPED.read_text())
    change(raw["study"]["families"])
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, SHIPPED))
    found = [(p.path, p.message) for p in info.value.problems]
    assert any(path.startswith("$.study.families.shaping_ratio.contains[") and message in text
               for path, text in found), found


def test_variables_on_a_bound_are_listed(spec):
    fam = next(f for f in spec.families if f.name == "hyperbolic")
    v = {x.name: x for x in fam.problem.variables}
    inside = {n: x.from_search(0.5) for n, x in v.items()}
    low = dict(inside, **{"drive.c1": v["drive.c1"].from_search(0.005)})
    high = dict(inside, **{"lqr.Q[1]": v["lqr.Q[1]"].upper})
    found = at_bounds(fam, [rec("a", 0.01, 2, **low), rec("b", 0.02, 1, **high),
                            rec("c", 0.03, 0.5, **inside)])
    assert [(b["variable"], b["bound"], b["points"], b["binding"]) for b in found] == [
        ("drive.c1", "lower", 1, True), ("lqr.Q[1]", "upper", 1, True)]
    # a modal weight at its lower bound (1e-6 against R = 100) is a zero weight: not binding
    low_q = dict(inside, **{"lqr.Q[2]": v["lqr.Q[2]"].lower})
    found = at_bounds(fam, [rec("d", 0.01, 2, **low_q)])
    assert [(b["variable"], b["binding"]) for b in found] == [("lqr.Q[2]", False)]
    # the angle weight at its lower bound still shapes the gains: binding
    low_q1 = dict(inside, **{"lqr.Q[1]": v["lqr.Q[1]"].lower})
    found = at_bounds(fam, [rec("e", 0.01, 2, **low_q1)])
    assert [(b["variable"], b["binding"]) for b in found] == [("lqr.Q[1]", True)]


def test_a_bound_is_probed_at_the_front_picks_first_and_only_that_variable_moves(spec):
    fam = next(f for f in spec.families if f.name == "hyperbolic")
    v = {x.name: x for x in fam.problem.variables}
    inside = {n: x.from_search(0.5) for n, x in v.items()}
    at = dict(inside, **{"drive.c1": v["drive.c1"].lower})
    # six front points on c1's lower bound, one inside; the pick at 3 s is "d"
    front = [rec("a", 0.09, 2.1, **at), rec("b", 0.08, 2.2, **at), rec("c", 0.07, 2.4, **at),
             rec("d", 0.06, 2.9, **at), rec("e", 0.05, 3.2, **inside), rec("f", 0.04, 3.6, **at),
             rec("g", 0.03, 4.1, **at)]
    entry = next(b for b in at_bounds(fam, front) if b["variable"] == "drive.c1")
    value, points = probe_points(fam, front, entry, [3.0, 4.5], most=3)
    assert value == pytest.approx(v["drive.c1"].from_search(-PROBE_STEP))
    assert value < v["drive.c1"].lower
    # the picks at 3 s ("d") and 4.5 s ("g") first, then one more of the others at the bound
    designs = [fam.problem.design(x) for x in points]
    i = fam.problem.names.index("drive.c1")
    assert [x[i] for x in points] == [-PROBE_STEP] * 3
    for d, src in zip(designs, ["d", "g", "a"], strict=True):
        want = next(r for r in front if r["key"] == src)["design"]
        assert d["drive.c1"] == pytest.approx(value)
        assert all(d[n] == pytest.approx(want[n]) for n in d if n != "drive.c1")
    # an upper bound is probed above it
    high = dict(inside, **{"lqr.Q[1]": v["lqr.Q[1]"].upper})
    entry = next(b for b in at_bounds(fam, [rec("h", 0.05, 3.0, **high)])
                 if b["variable"] == "lqr.Q[1]")
    value, points = probe_points(fam, [rec("h", 0.05, 3.0, **high)], entry, [3.0])
    assert value == pytest.approx(v["lqr.Q[1]"].upper * 10 ** (
        PROBE_STEP * math.log10(v["lqr.Q[1]"].upper / v["lqr.Q[1]"].lower)))
    assert len(points) == 1


def _probe(key, peak, settle, feasible=True, status="ok", **constraints):
    return {**rec(key, peak, settle, feasible), "status": status, "constraints": constraints}


@pytest.mark.parametrize("probed, verdict, joined, fall, at", [
    # nothing feasible: the edge, and why (the violated constraints, or the status)
    ([_probe("p", 0.01, 2.0, False, "infeasible", tip=-0.1, final=0.2),
      _probe("q", 0.01, 2.0, False, "failed", tip=math.nan),
      {**_probe("r", math.nan, math.nan, False, "infeasible", tip=math.nan, final=math.nan),
       "message": "parameters refused: knot[1]: expected a gear ratio >= min_ratio"}],
     "edge", 0, 0.0, None),
    # feasible but dominated by the front
    ([_probe("p", 0.08, 3.5)], "dominated", 0, 0.0, None),
    # on the front, between the compared times (2.5 s: not compared; 3 s keeps 0.05)
    ([_probe("p", 0.055, 2.5)], "between", 1, 0.0, None),
    # lower than the front's pick at 3 s by 1 %: within the 2 % tolerance
    ([_probe("p", 0.0495, 3.0)], "between", 1, 0.01, 3.0),
    # lower by 20 % at 3 s (and at 4 s, where the front's own pick is 0.045)
    ([_probe("p", 0.04, 3.0)], "widen", 1, 0.2, 3.0),
    # settles where nothing on the front did: a compared time gains its first design
    ([_probe("p", 0.09, 1.5)], "widen", 1, 1.0, 2.0),
])
def test_what_lies_beyond_a_bound_is_judged_by_the_compared_peaks(probed, verdict, joined, fall,
                                                                  at):
    front = [rec("a", 0.05, 3.0), rec("b", 0.045, 4.0)]
    found = beyond(front, probed, [2.0, 3.0, 4.0], 0.02)
    assert (found["verdict"], found["joined"], found["at"]) == (verdict, joined, at)
    assert found["fall"] == pytest.approx(fall)
    assert found["tried"] == len(probed)
    assert found["feasible"] == sum(r["feasible"] for r in probed)
    if verdict == "edge":
        assert found["broken"] == {"tip": 1, "failed": 1, "refused": 1}
        assert VERDICTS["edge"].startswith("no design is feasible")


def test_moved_reports_what_the_accurate_simulation_changed():
    pairs = [(rec("a", 0.050, 3.00), rec("a2", 0.051, 3.02)),
             (rec("b", 0.020, 4.00), rec("b2", 0.020, 3.90, feasible=False))]
    m = moved(pairs)
    assert m["tip_peak"] == pytest.approx(0.02)
    assert m["tip_settling_time"] == pytest.approx(0.1)
    assert m["changed_feasibility"] == 1


def test_family_kinds_of_the_shipped_study(spec):
    from orchestrator.study.answer import family_kind

    kinds = {f.name: family_kind(spec, f) for f in spec.families}
    assert kinds["regulator"] == kinds["shaping"] == CIRCULAR
    assert kinds["hyperbolic_convex"] == kinds["freeform_convex"] == CONVEX
    assert kinds["hyperbolic"] == "noncircular, not convex"


def test_knees_carry_the_accurate_coupling(spec, tmp_path):
    from orchestrator.study.knees import knee_scenario

    fam = spec.families[0]
    p = fam.problem
    r = {"key": "k" * 64, "terms": {"tip_peak": 0.05, "tip_settling_time": 3.0},
         "parameters": p.parameters(p.design(p.x0()))}
    raw = knee_scenario(spec, fam, copy.deepcopy(r), tmp_path)
    assert raw["coupling"] == spec.accurate["coupling"]
    assert parse_scenario(raw, tmp_path / "k.json").coupling.algorithm == \
        spec.accurate["coupling"]["algorithm"]


def test_robust_verdict_needs_the_draw_ranges_apart():
    from orchestrator.study.answer import peak_order, robust_verdict

    def summary(p5, p95):
        return {"tip_peak": {"mean": (p5 + p95) / 2, "p5": p5, "p95": p95}}

    rob = {"a": summary(0.010, 0.012), "b": summary(0.013, 0.016), "c": summary(0.011, 0.014)}
    assert robust_verdict(rob, "a", "b").startswith("holds")
    assert robust_verdict(rob, "b", "a").startswith("reversed")
    assert robust_verdict(rob, "a", "c").startswith("does not hold")
    assert robust_verdict(rob, "a", "missing") is None
    assert [peak_order(rob, *p) for p in (("a", "b"), ("b", "a"), ("a", "c"), ("a", "x"))] == [
        "holds", "reversed", "overlap", None]


def test_the_draws_settled_by_the_compared_time_are_counted_per_design():
    from orchestrator.study.answer import settled_draws
    from orchestrator.study.report import _answer
    from orchestrator.study.robustness import summary

    draws = [rec("d1", 0.020, 3.4), rec("d2", 0.021, 3.6), rec("d3", 0.019, 3.2, False),
             {"key": "d4", "feasible": False, "status": "failed"}]
    s = summary(draws)
    assert s["settling_times"] == [3.4, 3.6, None, None]  # infeasible or failed: not settled
    assert settled_draws(s, 3.5) == (1, 4) and settled_draws(s, 4.0) == (2, 4)
    assert settled_draws({"tip_peak": {}}, 3.5) is None  # a summary from before the count

    def entry(p5, p95, times):
        return {"draws": len(times), "tip_peak": {"mean": (p5 + p95) / 2, "p5": p5, "p95": p95},
                "settling_times": times}

    rob = {"gear@3.5s": entry(0.030, 0.034, [3.3, 3.4, 3.9, 4.8]),
           "circ@3.5s": entry(0.040, 0.050, [3.45, 3.46, 3.47, 3.48]),
           "gear@4s": entry(0.024, 0.027, [3.6, 3.7, 3.8, 3.9]),
           "circ@4s": entry(0.029, 0.031, [3.9, 3.95, 3.96, 3.97])}

    def side(family, peak, name):
        return {"family": family, "tip_peak": peak, "robustness": name}

    rows = [{"settling": t, "gain": g / c - 1, "circular": side("shaping", c, f"circ@{t:g}s"),
             "convex": side("freeform_convex", g, f"gear@{t:g}s")}
            for t, g, c in ((3.5, 0.0332, 0.0442), (4.0, 0.0257, 0.0307))]
    summary_ = {"families": {"shaping": {}, "freeform_convex": {}},
                "equal_settling": {}, "robustness": rob, "answer": rows}
    text = "\n".join(_answer(summary_))
    # both peaks hold in the draws, but at 3.5 s the gear settles late in two of four draws
    assert "| holds: gear@3.5s's knee peak stays below circ@3.5s's in the draws " in text
    assert "| shaping 4/4, freeform_convex 2/4 |" in text
    assert "| shaping 4/4, freeform_convex 4/4 |" in text
    assert ("- Where the gear's smaller peak holds in the draws and the gear design settles "
            "by then in every draw: 4 s.") in text
    rob["gear@4s"]["settling_times"][0] = None  # one infeasible draw
    assert "settles by then in every draw: none." in "\n".join(_answer(summary_))


def _draws_of(spread, calls, late=(), batch=2):
    """Fake robustness draws: design ``r``'s draw k of 4 settles ``spread[family] * k / 3`` s
    after its nominal time (10 s more in draw 3 for the keys in ``late``), with a peak
    ``0.95 + 0.1 k / 3`` times its nominal one; draw 1 of a key ending in "x" is infeasible.
    ``calls`` collects ``(family, key, draw)`` per draw run."""
    from orchestrator.study.robustness import DesignDraws

    def run(family, r, indices):
        t, p = r["terms"]["tip_settling_time"], r["terms"]["tip_peak"]
        out = []
        for k in indices:
            calls.append((family, r["key"], k))
            t_k = t + spread[family] * k / 3 + (10.0 if k == 3 and r["key"] in late else 0.0)
            out.append({"feasible": not (k == 1 and r["key"].endswith("x")),
                        "terms": {"tip_peak": p * (0.95 + 0.1 * k / 3),
                                  "tip_settling_time": t_k}})
        return out
    return DesignDraws(4, run, batch)


def test_the_robust_answer_tries_each_front_for_the_designs_settled_in_every_draw():
    from orchestrator.study.robust_answer import robust_answer

    # a gear front whose draws settle up to 1 s late, a circular one up to 0.05 s late
    gear = [rec(f"g{i}", 0.08 - 0.005 * i, 2.0 + 0.25 * i) for i in range(13)]  # to 5 s
    circ = [rec(f"c{i}", 0.07 - 0.004 * i, 2.5 + 0.25 * i) for i in range(11)]  # to 5 s
    fronts = {"conv": gear, "shape": circ, "reg": [rec("r0", 0.2, 2.5)],
              "hyp": [rec("h0", 0.001, 2.0)]}  # not convex: never a pick
    kinds = {"conv": CONVEX, "shape": CIRCULAR, "reg": CIRCULAR, "hyp": "noncircular, not convex"}
    calls = []
    draws = _draws_of({"conv": 1.0, "shape": 0.05, "reg": 0.0, "hyp": 0.0}, calls)
    [row] = robust_answer(fronts, kinds, [4.0], draws)
    # nominal best at 4 s: g8 (settles 4.0) and c6; in every draw: g4 (3.0 + 1.0) and c5
    assert row["convex"]["key"] == "g4" and row["circular"]["key"] == "c5"
    assert row["circular"]["draws"]["settling_times"][-1] == pytest.approx(3.8)
    assert row["circular"]["draws"]["draws"] == 4  # a pick's summary has every draw
    assert row["gain"] == pytest.approx(0.06 / 0.05 - 1)
    # the most a gear search could gain: the gear's nominal best settled by 4 s (g8, 0.04 m;
    # "hyp" is not convex) against the circular pick, never above the gear pick's gain
    assert row["ceiling"] == pytest.approx(0.04 / 0.05 - 1) and row["ceiling"] <= row["gain"]
    # tried in order of rising peak: g8 to g4 and c6, c5; never the other kinds' designs
    # ("reg" is not tried: its nominal best is above shaping's pick)
    assert row["drawn"] == len({k for _, k, _ in calls}) == 7
    assert {f for f, _, _ in calls} == {"conv", "shape"}
    # a failing design stops at its first late batch: fewer draws than 4 per design
    assert row["draw_runs"] == len(calls) < 4 * 7
    assert len([c for c in calls if c[1] == "g8"]) == 2
    # an infeasible draw makes a design fail; nothing settled in every draw: None
    fronts["conv"] = [rec("gx", 0.01, 2.0)]
    [row] = robust_answer(fronts, kinds, [4.0], draws)
    assert row["convex"] is None and row["gain"] is None and row["circular"]["key"] == "c5"
    assert row["ceiling"] == pytest.approx(0.01 / 0.05 - 1)  # gx settles nominally
    [row] = robust_answer(fronts, kinds, [1.0], draws)
    assert row["circular"] is None and row["drawn"] == 0 and row["draw_runs"] == 0
    assert row["ceiling"] is None


def test_the_robust_answer_finds_the_pick_where_the_latest_draw_does_not_rise_along_the_front():
    from orchestrator.study.robust_answer import robust_answer

    # in order of rising peak: a0, a1 late; a2 settles in every draw; a3, a4 late; a5 settles
    # (a bisection, which assumes the latest draw falls with the peak, would pick a5)
    front = [rec(f"a{i}", 0.01 * (i + 1), 3.0) for i in range(6)]
    draws = _draws_of({"conv": 0.1}, [], late={"a0", "a1", "a3", "a4"})
    [row] = robust_answer({"conv": front}, {"conv": CONVEX}, [4.0], draws)
    assert row["convex"]["key"] == "a2" and row["drawn"] == 3


def test_design_draws_run_only_as_far_as_the_question_needs():
    calls = []
    draws = _draws_of({"conv": 1.0}, calls, batch=1)
    r = rec("g", 0.05, 3.0)  # draws settle at 3, 3.33, 3.67, 4 s
    assert not draws.settles("conv", r, 3.5)
    assert [k for _, _, k in calls] == [0, 1, 2]  # stopped at the first late draw
    # the draw that failed is tried first next time; draws already run are not run again
    r2 = rec("h", 0.04, 3.0)
    assert not draws.settles("conv", r2, 3.5)
    assert [k for _, key, k in calls if key == "h"] == [2]
    assert draws.settles("conv", r, 4.0)
    assert [k for _, key, k in calls if key == "g"] == [0, 1, 2, 3]
    assert not draws.settles("conv", r, 3.9)  # from the draws kept: nothing run
    assert draws.runs == len(calls) == 5
    s = draws.summary("conv", r2)  # the rest of h's draws
    assert s["settling_times"] == pytest.approx([3.0, 10 / 3, 11 / 3, 4.0])
    assert draws.runs == 8


def test_the_report_states_the_answer_settled_in_every_draw():
    from orchestrator.study.report import _settled
    from orchestrator.study.robust_answer import robust_answer

    gear = [rec(f"g{i}", 0.05 - 0.004 * i, 3.0 + 0.25 * i) for i in range(9)]
    circ = [rec(f"c{i}", 0.07 - 0.004 * i, 3.0 + 0.25 * i) for i in range(9)]
    fronts, kinds = {"conv": gear, "shape": circ}, {"conv": CONVEX, "shape": CIRCULAR}
    draws = _draws_of({"conv": 0.9, "shape": 0.05}, [])
    rows = robust_answer(fronts, kinds, [3.5, 4.0, 5.0], draws)
    text = "\n".join(_settled({"robust_answer": rows}))
    assert "## Settled by then in every draw" in text
    # 3.5 s: no gear design settles by then in every draw (g0's latest draw: 3.9 s); the
    # shaped command settled by 3.5 s nominally (c2) settles 0.05 s late in one: c1. Tried:
    # c2, c1, g2, g1, g0; draws run: a batch of 2 for c2, g2 and g1, all 4 of c1 and of g0
    # (whose third draw is the first late one)
    assert "| 3.5 | shape 0.066 m (0.06303-0.06897 m, latest 3.3 s) | - | - | - | 5 | 14 |" in text
    assert ("| 4 | shape 0.058 m (0.05539-0.06061 m, latest 3.8 s) | conv 0.05 m (0.04775-"
            "0.05225 m, latest 3.9 s) | -14 % | holds | 7 | 14 |") in text
    assert ("- Settled by then in every draw, a convex noncircular gear has the smaller "
            "nominal peak at: 4, 5 s (of 4, 5 s); its peak range stays below the circular "
            "one's at: 4, 5 s.") in text
    # the ceiling: the gear's nominal best by then (g2 0.042 m at 3.5 s, g4 0.034 m at 4 s)
    # against the circular pick (0.066 and 0.058 m)
    assert [r["ceiling"] for r in rows[:2]] == pytest.approx([0.042 / 0.066 - 1,
                                                              0.034 / 0.058 - 1])
    assert ("whatever its search (its smallest nominal peak settled by then nominally, "
            "against the circular pick") in text
    assert f"): 3.5 s -36 %, 4 s -41 %, 5 s {100 * rows[2]['ceiling']:+.0f} %." in text
    assert _settled({"robust_answer": []}) == []


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning",
                            "ignore:invalid value encountered:RuntimeWarning")
def test_an_accurate_run_records_a_blow_up_instead_of_raising():
    """The accurate master's run of a design that blows up is a record (diverged or failed),
    as for the search's evaluations; a short horizon keeps it cheap."""
    from orchestrator.design.evaluation import evaluate, make_task
    from orchestrator.design.optimizer import fmu_hashes

    raw = json.loads(SHIPPED.read_text())
    raw["study"]["evaluation"]["stop"] = 0.3
    raw["study"]["families"] = {"regulator": raw["study"]["families"]["regulator"]}
    problem = study_spec(parse_scenario(raw, SHIPPED)).families[0].accurate
    params = problem.parameters(problem.design(problem.x0()))
    params = {k: (-100.0 * v if k.startswith("controller.G[") else v)
              for k, v in params.items()}  # positive feedback, a hundred times the gain
    rec = evaluate(make_task(problem, params, fmu_hashes(problem.evaluation)))
    assert rec["master"]["master"] == "model-exchange"
    assert rec["status"] in ("diverged", "failed") and not rec["feasible"]
    assert rec["status"] == "failed" or "left the finite range" in rec["message"] \
        or "diverged" in rec["message"]
    assert rec["constraints"]["stable"] < 0  # the static screen says why


# -- a family's own regulator -----------------------------------------------------------------

DC_STUDY = ROOT / "scenarios" / "single_beam_dc_study.json"


def test_a_family_regulator_designs_on_the_dc_drive_plant():
    """regulator_drive changes only the plant; its gains are the LQR of the DC plant at the
    family's motor and gear, where regulator's are the seed's unit-torque design."""
    from orchestrator.cosim.comparison import component_for
    from slewgear import design_gain
    from slewgear.regulator import design_drive_gain

    spec = study_spec(parse_scenario(json.loads(DC_STUDY.read_text()), DC_STUDY))
    fams = {f.name: f for f in spec.families}
    unit, drive = fams["regulator"].problem, fams["regulator_drive"].problem
    assert unit.regulator.get("plant", "unit_torque") == "unit_torque"
    assert drive.regulator["plant"] == "drive"
    assert drive.regulator["Q"] == unit.regulator["Q"]          # merged over study.regulator
    design = {"lqr.Q[1]": 800.0, "lqr.Q[5]": 30.0}
    params = drive.parameters(design)
    G = np.array([[params[f"controller.G[1,{k}]"] for k in range(1, 9)]])
    sc = drive.scenario.with_parameters({"drive.gear_law": 0})
    motor = component_for(sc, "drive")
    Q = np.array(unit.regulator["Q"])
    Q[0], Q[4] = 800.0, 30.0
    R = np.diag(unit.regulator["R"])
    beam = component_for(sc, "beam").structure
    np.testing.assert_allclose(G, design_drive_gain(beam, [motor.gear], np.diag(Q), R,
                                                    motors=[motor.motor]).G, rtol=1e-12)
    theirs = unit.parameters(design)
    assert not np.allclose(G, [[theirs[f"controller.G[1,{k}]"] for k in range(1, 9)]],
                           rtol=1e-2)
    np.testing.assert_allclose([[theirs[f"controller.G[1,{k}]"] for k in range(1, 9)]],
                               design_gain(beam, np.diag(Q), R).G, rtol=1e-12)


def test_a_drive_plant_held_at_another_angle_designs_on_that_angles_gear_ratio():
    """A free-form gear's ratio falls over the slew: ``angle`` holds it where the regulator
    settles the beam instead of at the start."""
    from orchestrator.cosim.comparison import component_for
    from slewgear.regulator import design_drive_gain

    raw = json.loads(DC_STUDY.read_text())
    fam = raw["study"]["families"]["freeform_convex"]
    fam["regulator"] = {"plant": "drive", "angle": math.pi / 2}
    spec = study_spec(parse_scenario(raw, DC_STUDY))
    free = next(f for f in spec.families if f.name == "freeform_convex").problem
    design = {**free.design(np.full(len(free.variables), 0.4)), "drive.knot[1]": 6.0,
              "drive.knot[2]": 3.0, "drive.knot[3]": 1.5, "drive.knot[4]": 0.5}
    params = free.parameters(design)
    G = np.array([[params[f"controller.G[1,{k}]"] for k in range(1, 9)]])
    sc = free.scenario.with_parameters({k: v for k, v in params.items()
                                        if k.startswith("drive.")})
    drive, beam = component_for(sc, "drive"), component_for(sc, "beam").structure
    Q, R = np.array(free.regulator["Q"], dtype=float), np.diag(free.regulator["R"])
    for name, value in design.items():
        if name.startswith("lqr.Q["):
            Q[int(name[6:-1]) - 1] = value
    at_target = design_drive_gain(beam, [drive.gear], np.diag(Q), R, motors=[drive.motor],
                                  angle=math.pi / 2).G
    at_start = design_drive_gain(beam, [drive.gear], np.diag(Q), R, motors=[drive.motor]).G
    np.testing.assert_allclose(G, at_target, rtol=1e-12)
    assert not np.allclose(G, at_start, rtol=1e-2)  # the knots differ: so do the ratios
    # an angle needs a drive to hold: refused on the unit-torque plant, at its place
    fam["regulator"] = {"angle": 1.0}
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, DC_STUDY))
    assert any(p.path.endswith("regulator.angle") and "expected 'plant': 'drive'" in p.message
               for p in info.value.problems), [(p.path, p.message) for p in info.value.problems]


def test_a_family_regulator_needs_the_study_regulator():
    raw = json.loads(SHIPPED.read_text())
    del raw["study"]["regulator"]
    del raw["study"]["families"]["regulator"]
    for fam in raw["study"]["families"].values():
        fam["variables"] = [v for v in fam["variables"] if not v["name"].startswith("lqr.")]
    raw["study"]["families"]["shaping"]["regulator"] = {"plant": "drive"}
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, SHIPPED))
    assert "$.study.families.shaping.regulator" in {p.path for p in info.value.problems}


def test_a_bad_family_regulator_is_reported_at_the_family():
    raw = json.loads(DC_STUDY.read_text())
    raw["study"]["families"]["regulator_drive"]["regulator"] = {"plant": "voltage"}
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, DC_STUDY))
    assert any(p.path.startswith("$.study.families.regulator_drive.regulator")
               for p in info.value.problems), [p.path for p in info.value.problems]


def test_a_design_whose_lqr_fails_is_a_failed_record_not_a_crash(monkeypatch, tmp_path):
    """The two-beam study stopped with a traceback when scipy's Riccati solver gave up on one
    shaping design; that design must be a failed evaluation, keyed and logged like any."""
    import orchestrator.design.problem as problem_module
    from orchestrator.design.evaluation import evaluate
    from orchestrator.design.evaluation_log import EvaluationLog
    from orchestrator.design.optimizer import Evaluator
    from orchestrator.errors import RegulatorDesignError

    def unsolvable(*_args, **_kwargs):
        raise ValueError("the problem is very ill-conditioned")

    spec = study_spec(parse_scenario(json.loads(SHIPPED.read_text()), SHIPPED))
    problem = next(f for f in spec.families if f.name == "regulator").problem
    x = problem.x0()
    ok = Evaluator(problem, None, EvaluationLog.open(tmp_path / "a.jsonl", False)).task(x)
    monkeypatch.setattr(problem_module, "design_gain", unsolvable)
    with pytest.raises(RegulatorDesignError, match="LQR design of controller's gains failed"):
        problem.parameters(problem.design(x))
    task = Evaluator(problem, None, EvaluationLog.open(tmp_path / "b.jsonl", False)).task(x)
    assert task["refused"] and task["key"] != ok["key"]
    rec = evaluate(task)
    assert rec["status"] == "failed" and not rec["feasible"]
    assert "ill-conditioned" in rec["message"] and "Q = diag(" in rec["message"]
    assert rec["objective"] is None and rec["terms"] == {}  # nothing was simulated
    log = EvaluationLog.open(tmp_path / "c.jsonl", False)
    [logged] = Evaluator(problem, None, log).records([x])
    assert logged["status"] == "failed" and log.records[-1]["key"] == task["key"]


# -- designs of earlier runs (another seed, a narrower box) ---------------------------------------

def _logged(evaluator, family, u, peak, settle, feasible=True):
    """The record an earlier run of ``family`` would have logged at search point ``u``."""
    x = np.full(len(family.problem.variables), u)
    task = evaluator.task(x)
    rec_ = rec(task["key"], peak, settle, feasible, **family.problem.design(x))
    rec_["x"] = [float(v) for v in x]
    return rec_


def test_a_familys_designs_from_earlier_runs_are_found_in_the_log(spec, tmp_path):
    from orchestrator.design.evaluation_log import EvaluationLog
    from orchestrator.design.optimizer import Evaluator
    from orchestrator.study.earlier import logged_designs

    fams = {f.name: f for f in spec.families}
    hyp, convex = fams["hyperbolic"], fams["hyperbolic_convex"]
    log = EvaluationLog.open(tmp_path / "evaluations.jsonl", False)
    ev_hyp = Evaluator(hyp.problem, None, log)
    ev_convex = Evaluator(convex.problem, None, log)
    mine = _logged(ev_convex, convex, 0.5, 0.03, 4.0)            # this run's
    earlier = _logged(ev_convex, convex, 0.4, 0.02, 5.0)         # an earlier run's
    infeasible = _logged(ev_convex, convex, 0.3, 0.01, 3.0, feasible=False)
    other = _logged(ev_hyp, hyp, 0.6, 0.01, 3.0)                 # same variables, not convex
    log.records.extend([mine, earlier, infeasible, other])
    found = logged_designs(convex, ev_convex, [mine])
    assert [r["key"] for r in found] == [earlier["key"]]
    np.testing.assert_allclose(found[0]["x"], earlier["x"], atol=1e-12)
    assert [r["key"] for r in logged_designs(hyp, ev_hyp, [])] == [other["key"]]

    # after the box of c1 is widened the earlier design is still the family's, at a new x
    raw = json.loads(SHIPPED.read_text())
    for name in ("hyperbolic_convex", "hyperbolic"):  # the second holds the first's box
        for v in raw["study"]["families"][name]["variables"]:
            if v["name"] == "drive.c1":
                v["upper"] *= 10
    wide = next(f for f in study_spec(parse_scenario(raw, SHIPPED)).families
                if f.name == "hyperbolic_convex")
    ev_wide = Evaluator(wide.problem, None, log)
    [moved] = logged_designs(wide, ev_wide, [mine])
    assert moved["key"] == earlier["key"] and moved["x"][0] < earlier["x"][0]
    assert wide.problem.design(moved["x"])["drive.c1"] == pytest.approx(
        earlier["design"]["drive.c1"], rel=1e-12)
    # served from the log to the widened family, the record carries the widened x: the
    # accurate re-simulation from it is the logged design (not the one the old x maps to)
    [served] = Evaluator(wide.problem, None, log).records([moved["x"]])
    assert served["key"] == earlier["key"] and served["x"] == moved["x"]
    assert earlier["x"] != moved["x"] and log.records[1]["x"] == earlier["x"]  # log as it was
    # a box narrowed past a design leaves that design out
    for v in raw["study"]["families"]["hyperbolic_convex"]["variables"]:
        if v["name"] == "drive.c1":
            v["upper"] = earlier["design"]["drive.c1"] * 0.99
    narrow = next(f for f in study_spec(parse_scenario(raw, SHIPPED)).families
                  if f.name == "hyperbolic_convex")
    assert logged_designs(narrow, Evaluator(narrow.problem, None, log), [mine]) == []


def test_what_earlier_designs_add_to_this_runs_front_is_reported():
    from orchestrator.study.earlier import run_alone
    from orchestrator.study.report import _earlier

    mine = [rec("a", 0.05, 3.0), rec("b", 0.03, 4.0)]
    earlier = [rec("c", 0.04, 3.0), rec("d", 0.08, 2.5)]
    rows = run_alone(mine, earlier, (2.5, 3.0, 4.0))
    assert rows == [{"settling": 2.5, "alone": None, "with_earlier": 0.08},
                    {"settling": 3.0, "alone": 0.05, "with_earlier": 0.04},
                    {"settling": 4.0, "alone": 0.03, "with_earlier": 0.03}]
    text = "\n".join(_earlier({"fam": {"earlier": {"designs": 2, "front_points": 2,
                                                   "at_equal_settling": rows}},
                               "other": {"earlier": {"designs": 0, "front_points": 0,
                                                     "at_equal_settling": []}}}))
    assert "| fam | 2 | 2 | 2.5 s: none -> 0.08 m; 3 s: 0.05 -> 0.04 m (-20 %) |" in text
    assert "| other |" not in text
    assert _earlier({"fam": {"earlier": {"designs": 0}}}) == []


# -- warm start ----------------------------------------------------------------------------------

def _fronts_file(path, rows, design_names):
    """A fronts.csv of the study's layout: family, the terms, a constraint, the design."""
    from orchestrator.study.fronts import COLUMNS

    head = (["family"] + [f"{n} [{u}]" for n, u in COLUMNS] + ["constraint stable"]
            + list(design_names))
    lines = [",".join(head)]
    for family, peak, settle, design in rows:
        terms = [repr(peak), repr(settle)] + ["0.1"] * (len(COLUMNS) - 2)
        lines.append(",".join([family] + terms + ["0.5"]
                              + [repr(design[d]) if d in design else "" for d in design_names]))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_design_maps_to_the_unit_cube_and_back_through_the_monotone_knots(spec):
    from orchestrator.study.search import to_unit_cube

    free = next(f for f in spec.families if f.name == "freeform_convex")
    rng = np.random.default_rng(4)
    for _ in range(20):
        x = rng.random(len(free.problem.variables))
        design = free.problem.design(to_problem_coordinates(free, x))
        back = to_unit_cube(free, design)
        again = free.problem.design(to_problem_coordinates(free, back))
        assert again == pytest.approx(design, rel=1e-9)
        np.testing.assert_allclose(back, x, atol=1e-9)


def test_a_warm_start_takes_the_familys_best_designs_inside_its_box(spec, tmp_path):
    from orchestrator.study.search import to_unit_cube
    from orchestrator.study.warm import first_generation, read_fronts

    hyp = next(f for f in spec.families if f.name == "hyperbolic_convex")
    names = [v.name for v in hyp.problem.variables]
    rng = np.random.default_rng(2)

    def design():
        return hyp.problem.design(rng.random(len(names)))

    good = [design() for _ in range(6)]
    outside = dict(design(), **{"drive.c1": 1e3})      # beyond the box of c1
    dominated = design()
    rows = [("hyperbolic_convex", 0.05 - 0.005 * i, 2.0 + i, d) for i, d in enumerate(good)]
    rows += [("hyperbolic_convex", 0.001, 2.0, outside),   # would dominate every one
             ("hyperbolic_convex", 0.06, 3.5, dominated),
             ("hyperbolic", 0.001, 1.0, design()),          # another family's
             ("hyperbolic_convex", 0.001, 1.0, dict(design(), **{"setpoint.T": 2.0}))]
    path = _fronts_file(tmp_path / "fronts.csv", rows, names + ["setpoint.T"])
    read = read_fronts(path)
    start = first_generation(hyp, read, population=8, seed=5, sources=[path])
    assert (start["rows"], start["outside_box"], start["designs"]) == (9, 2, 6)
    X = np.array(start["X"])
    assert X.shape == (8, len(names))
    for i, d in enumerate(good):  # by settling time, each as the search would ask for it
        np.testing.assert_allclose(X[i], to_unit_cube(hyp, d), atol=1e-12)
        assert hyp.problem.design(to_problem_coordinates(hyp, X[i])) == pytest.approx(d)
    # the random fill is the seed's; a population smaller than the files' front takes it whole
    assert start == first_generation(hyp, read, population=8, seed=5, sources=[path])
    few = np.array(first_generation(hyp, read, population=3, seed=5, sources=[path])["X"])
    np.testing.assert_allclose(few, X[:6], atol=1e-12)


def test_a_warm_start_takes_the_designs_of_a_family_it_contains_at_its_fixed_values(spec,
                                                                                   tmp_path):
    from orchestrator.study.warm import first_generation, read_fronts

    ratio = next(f for f in spec.families if f.name == "shaping_ratio")
    shaping = next(f for f in spec.families if f.name == "shaping")
    inner = [v.name for v in shaping.problem.variables]
    rng = np.random.default_rng(3)
    one_to_one = [shaping.problem.design(rng.random(len(inner))) for _ in range(3)]
    free = ratio.problem.design(rng.random(len(ratio.problem.variables)))
    rows = [("shaping", 0.04 - 0.01 * i, 3.0 + i, d) for i, d in enumerate(one_to_one)]
    rows += [("shaping_ratio", 0.035, 3.5, free),
             ("shaping", 0.001, 1.0, dict(one_to_one[0], **{"drive.Np": 0.01})),  # not 1:1
             ("shaping", 0.05, 4.5, one_to_one[0])]                               # dominated
    path = _fronts_file(tmp_path / "fronts.csv", rows, inner + ["drive.Np"])
    start = first_generation(ratio, read_fronts(path), population=6, seed=1, sources=[path])
    assert (start["rows"], start["outside_box"], start["designs"]) == (6, 1, 4)
    got = [ratio.problem.design(to_problem_coordinates(ratio, x)) for x in start["X"][:4]]
    # by settling time: the three 1:1 designs with free's between the first and the second
    for d, want in zip(got, [one_to_one[0], free, one_to_one[1], one_to_one[2]], strict=True):
        want = {"drive.Np": 9.3e-3 / 1.1, **want}
        assert d == pytest.approx(want, rel=1e-9)
    # the family it contains takes nothing of this one's
    alone = first_generation(shaping, read_fronts(path), population=6, seed=1, sources=[path])
    assert alone["designs"] == 3


@pytest.mark.parametrize("text, message", [
    ("family,x\nfoo,1\n", "expected the columns family, tip_peak [m], tip_settling_time [s]"),
    ("family,tip_peak [m],tip_settling_time [s],drive.c1\nfoo,0.1,3,abc\n",
     ":2: drive.c1: expected a finite number but found 'abc'"),
    ("family,tip_peak [m],tip_settling_time [s],drive.c1\nfoo,0.1,3\n",
     ":2: expected 4 values but found 3"),
    ("family,tip_peak [m],tip_settling_time [s]\nfoo,nan,3\n",
     ":2: tip_peak [m]: expected a finite number but found 'nan'"),
])
def test_a_bad_warm_start_file_is_refused_at_its_line(tmp_path, text, message):
    from orchestrator.study.warm import WarmStartError, read_fronts

    path = tmp_path / "fronts.csv"
    path.write_text(text)
    with pytest.raises(WarmStartError, match=message.replace("[", r"\[").replace("]", r"\]")):
        read_fronts(path)


def test_a_warm_started_search_asks_first_for_the_files_designs():
    family = _Family(problem=_Problem())
    search = {"population": 8, "generations": 5, "seed": 1,
              "convergence": {"tolerance": 0.005, "window": 3}}
    X = np.random.default_rng(0).random((8, 2))
    X[:3] = [[0.99, 0.0], [0.5, 0.0], [0.01, 0.0]]     # three front designs of the fake
    start = {"X": X.tolist(), "sources": ["f.csv"], "rows": 4, "outside_box": 1,
             "designs": 3}
    run = run_family(family, _FakeEvaluator(), search, (0.1, 8.0), progress=False,
                     warm_start=start)
    asked = {r["key"] for r in run.records[:8]}
    assert {f"{a:.17g},{b:.17g}" for a, b in X} == asked
    assert run.warm_start == {"sources": ["f.csv"], "rows": 4, "outside_box": 1,
                              "designs": 3}
    cold = run_family(family, _FakeEvaluator(), search, (0.1, 8.0), progress=False)
    assert cold.warm_start is None
    # the warm front holds the three designs from the start, so it is never worse
    assert run.history[0]["hypervolume"] >= cold.history[0]["hypervolume"]
    # a start larger than the population is simulated whole; NSGA-II then keeps a population
    big = np.random.default_rng(1).random((13, 2))
    ev = _FakeEvaluator()
    whole = run_family(family, ev, dict(search, generations=3), (0.1, 8.0), progress=False,
                       warm_start=dict(start, X=big.tolist(), designs=13))
    assert {r["key"] for r in whole.records[:13]} == {f"{a:.17g},{b:.17g}" for a, b in big}
    assert len(whole.records) == 13 + 8 + 8 and ev.calls == 3


def test_a_stored_warm_start_is_replayed_and_a_different_one_refused(spec, tmp_path):
    from orchestrator.study.warm import WarmStartError, load_or_make, read_fronts, save

    hyp = next(f for f in spec.families if f.name == "hyperbolic_convex")
    names = [v.name for v in hyp.problem.variables]
    d = hyp.problem.design(np.full(len(names), 0.3))
    path = _fronts_file(tmp_path / "fronts.csv", [("hyperbolic_convex", 0.03, 4.0, d)], names)
    rows = read_fronts(path)
    out = tmp_path / "out"
    assert load_or_make(out, hyp, 1, 8, [], [], resume=True) is None  # nothing: random
    start = load_or_make(out, hyp, 1, 8, rows, [str(path)], resume=False)
    assert start["new"] and start["designs"] == 1
    save(out, hyp, 1, start)
    again = load_or_make(out, hyp, 1, 8, [], [], resume=True)  # --resume without the file
    assert not again["new"] and again["X"] == start["X"]
    assert load_or_make(out, hyp, 2, 8, [], [], resume=True) is None  # another seed
    with pytest.raises(WarmStartError, match="was started from .*another --seed"):
        load_or_make(out, hyp, 1, 8, rows, [str(tmp_path / "other.csv")], resume=True)
    with pytest.raises(WarmStartError, match="population of at least 16"):
        load_or_make(out, hyp, 1, 16, [], [], resume=True)
    # a stored file is untrusted: one without its summary would fail the search mid-run
    stored = json.loads((out / "warm_start" / "hyperbolic_convex_seed1.json").read_text())
    del stored["rows"]
    (out / "warm_start" / "hyperbolic_convex_seed1.json").write_text(json.dumps(stored))
    with pytest.raises(WarmStartError, match="not the warm start of hyperbolic_convex"):
        load_or_make(out, hyp, 1, 8, [], [], resume=True)


def test_a_two_joint_knee_writes_both_gears_and_the_smaller_margin(tmp_path):
    """The two-beam report gave joint 1's convexity margin (0.98) for a knee whose joint-2
    gear is concave (-0.03): both drives are written, and the margin is the smaller."""
    from orchestrator.study.knees import write_knee
    from slewgear.gears import convexity, gear_from_parameters

    path = ROOT / "scenarios" / "two_beam_study.json"
    spec = study_spec(parse_scenario(json.loads(path.read_text()), path))
    hyp = next(f for f in spec.families if f.name == "hyperbolic")
    design = {**hyp.problem.design(np.full(len(hyp.problem.variables), 0.5)),
              "drive1.c1": 5.93, "drive1.c2": 5.02, "drive2.c1": 1.31, "drive2.c2": 3.29}
    rec = {"parameters": hyp.problem.parameters(design), "key": "0" * 64,
           "terms": {"tip_peak": 0.0345, "tip_settling_time": 8.33}}
    written = write_knee(spec, hyp, rec, tmp_path)
    margins = {d: convexity(gear_from_parameters(1, design[f"{d}.c1"], design[f"{d}.c2"])).margin
               for d in ("drive1", "drive2")}
    assert margins["drive1"] > 0.9 and margins["drive2"] < 0     # the case the report hid
    assert written["convexity_margin"] == pytest.approx(min(margins.values()), rel=1e-9)
    assert set(written["gears"]) == {"drive1", "drive2"}
    for d in ("drive1", "drive2"):
        assert (tmp_path / f"hyperbolic_gear_{d}" / "driver.dxf").is_file()
    assert written["gear"] == written["gears"]["drive1"]


def test_a_robustness_parameter_that_names_no_real_parameter_is_refused_before_the_search():
    """A typo in ``robustness.parameters`` is reported when the study is read, not after the
    whole search, when the draws would first need it."""
    raw = json.loads(SHIPPED.read_text())
    raw["study"]["robustness"]["parameters"] = ["beam.EI", "beam.nonexistent", "nobeam.rho"]
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, SHIPPED))
    paths = [p.path for p in info.value.problems]
    assert paths == ["$.study.robustness.parameters[1]", "$.study.robustness.parameters[2]"]
    assert "'beam.nonexistent'" in info.value.problems[0].message


# -- a family searched for robust settling -------------------------------------------------------

class _FakeDraws:
    """Two draws per design: a fast design (a > 0.7) settles 2 s later in a draw, one with
    b > 0.5 is infeasible in a draw (the fake evaluator's nominal plant knows neither)."""

    def __init__(self):
        self.asked = []

    def __call__(self, records, progress=None):
        from orchestrator.study.robust_search import ROBUST

        out = []
        for r in records:
            a, b = (float(v) for v in r["key"].split(","))
            nominal = r["terms"]["tip_settling_time"]
            if r["feasible"]:
                self.asked.append(r["key"])
                told = {"draws": 2, "infeasible": int(b > 0.5),
                        "settling": nominal + (2.0 if a > 0.7 else 0.1)}
            else:
                told = {"draws": 0, "infeasible": 0, "settling": None}
            out.append({**r, ROBUST: told})
        return out


def test_a_robust_search_is_told_the_latest_settling_over_its_draws():
    from orchestrator.study.robust_search import ROBUST, judged_front, told_view

    family = _Family(problem=_Problem())
    search = {"population": 8, "generations": 6, "seed": 1,
              "convergence": {"tolerance": 1e-9, "window": 10}}
    draws = _FakeDraws()
    run = run_family(family, _FakeEvaluator(), search, (0.1, 8.0), progress=False, draws=draws)
    nominal = run_family(family, _FakeEvaluator(), search, (0.1, 8.0), progress=False)
    # every nominally feasible design was drawn, once per time it was asked for
    assert sorted(draws.asked) == sorted(r["key"] for r in run.records if r["feasible"])
    assert all(ROBUST in r for r in run.records)
    # the hypervolume is of the front as told: latest settling, a design infeasible in a
    # draw off it
    told = [told_view(r) for r in run.records]
    assert run.history[-1]["hypervolume"] == pytest.approx(
        hypervolume(feasible_front(told), (0.1, 8.0)))
    assert feasible_front(run.records).tolist() == feasible_front(told).tolist()
    judged = judged_front(run.records)
    assert judged and all(r["robust"]["infeasible"] == 0 for r in judged)
    assert all(r["terms"] == next(o for o in run.records if o["key"] == r["key"])["terms"]
               for r in judged)  # the nominal records, not the told views
    # NSGA-II chose from the told values: after the first generation it asks for other
    # designs than the nominal search does
    assert [r["key"] for r in run.records[:8]] == [r["key"] for r in nominal.records[:8]]
    assert [r["key"] for r in run.records[8:16]] != [r["key"] for r in nominal.records[8:16]]
    # the told constraint: minus the share of infeasible draws
    bad = next(r for r in run.records if r["robust"]["infeasible"])
    assert told_view(bad)["constraints"]["robust_draws_feasible"] == -0.5
    assert not told_view(bad)["feasible"] and bad["feasible"]


def test_judged_front_keeps_the_designs_a_nominal_front_drops():
    from orchestrator.study.robust_search import judged_front

    a = {**rec("a", 0.02, 3.0), "robust": {"draws": 4, "infeasible": 0, "settling": 5.0}}
    b = {**rec("b", 0.025, 3.2), "robust": {"draws": 4, "infeasible": 0, "settling": 3.3}}
    c = {**rec("c", 0.01, 2.0), "robust": {"draws": 4, "infeasible": 1, "settling": 2.1}}
    assert [r["key"] for r in front([a, b, c])] == ["c"]  # nominally c dominates both
    assert [r["key"] for r in judged_front([a, b, c])] == ["b", "a"]
    assert judged_front([a, b, c])[0]["terms"]["tip_settling_time"] == 3.2
    assert [r["key"] for r in judged_front([rec("x", 0.1, 3.0), rec("y", 0.2, 2.0)])] == \
        ["y", "x"]  # a nominal search's front is front()


def test_robust_settling_takes_its_own_seed():
    raw = json.loads(SHIPPED.read_text())
    fams = raw["study"]["families"]
    fams["hyperbolic_convex"]["robust_settling"] = {"draws": 3}
    fams["regulator"]["robust_settling"] = {"draws": 2, "seed": 7}
    spec = study_spec(parse_scenario(raw, SHIPPED))
    by = {f.name: f for f in spec.families}
    assert by["hyperbolic_convex"].robust == {"draws": 3, "seed": spec.robustness["seed"] + 1,
                                              "corners": []}
    assert by["regulator"].robust == {"draws": 2, "seed": 7, "corners": []}
    assert by["shaping"].robust is None
    fams["regulator"]["robust_settling"]["seed"] = spec.robustness["seed"]
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, SHIPPED))
    [p] = info.value.problems
    assert p.path == "$.study.families.regulator.robust_settling.seed"
    assert "out of sample" in p.message or "other than study.robustness.seed" in p.message
    fams["regulator"]["robust_settling"] = {"draws": 0}
    with pytest.raises(ScenarioError) as info:
        parse_scenario(raw, SHIPPED)
    assert any("robust_settling" in p.path for p in info.value.problems)


def test_robust_settling_corners_name_the_drawn_parameters():
    raw = json.loads(SHIPPED.read_text())
    fams = raw["study"]["families"]
    soft = {"beam.EI": "low", "beam.rho": "high"}
    fams["regulator"]["robust_settling"] = {"draws": 2, "corners": [soft, {"beam.EI": "high"}]}
    spec = study_spec(parse_scenario(raw, SHIPPED))
    [reg] = [f for f in spec.families if f.name == "regulator"]
    assert reg.robust["corners"] == [soft, {"beam.EI": "high"}]
    fams["regulator"]["robust_settling"]["corners"] = [{"beam.E": "low"}]
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, SHIPPED))
    [p] = info.value.problems
    assert p.path == "$.study.families.regulator.robust_settling.corners[0].beam.E"
    assert "beam.EI" in p.message and "'beam.E'" in p.message
    for bad in ([{"beam.EI": "lowest"}], [{}], []):
        fams["regulator"]["robust_settling"]["corners"] = bad
        with pytest.raises(ScenarioError) as info:
            parse_scenario(raw, SHIPPED)
        assert any("corners" in p.path for p in info.value.problems), bad


def test_corner_points_put_the_named_parameters_at_their_ends():
    from orchestrator.design.problem import DesignVariable
    from orchestrator.study.robustness import corner_points

    class Problem:  # the variables robustness_problem makes: +/- 10 % about each value
        variables = [DesignVariable(n, v * 0.9 if v > 0 else v * 1.1,
                                    v * 1.1 if v > 0 else v * 0.9, v)
                     for n, v in (("beam.EI", 2.0), ("beam.rho", 0.5), ("drive.Kb", -0.3))]

    pts = corner_points(Problem(), [{"beam.EI": "low", "beam.rho": "high"},
                                    {"beam.EI": "high", "drive.Kb": "high", "drive.Im": "low"}],
                        0.1)
    values = [{v.name: v.from_search(u) for v, u in zip(Problem.variables, p, strict=True)}
              for p in pts]
    assert values[0] == pytest.approx({"beam.EI": 1.8, "beam.rho": 0.55, "drive.Kb": -0.3})
    # "high" is value x 1.1 also for a negative value; drive.Im (value 0, not drawn) is skipped
    assert values[1] == pytest.approx({"beam.EI": 2.2, "beam.rho": 0.5, "drive.Kb": -0.33})
    assert corner_points(Problem(), [], 0.1).shape == (0, 3)


def test_the_reports_draws_end_with_the_corner_plants():
    from types import SimpleNamespace

    from orchestrator.design.problem import DesignVariable
    from orchestrator.study.robustness import design_draws, draw_points, report_points

    problem = SimpleNamespace(variables=[DesignVariable("beam.EI", 0.9, 1.1, 1.0),
                                         DesignVariable("beam.rho", 0.45, 0.55, 0.5)])
    spec = SimpleNamespace(robustness={"seed": 1, "spread": 0.1, "corners": [
        {"beam.EI": "low", "beam.rho": "high"}, {"beam.EI": "high", "beam.rho": "low"}]})
    pts = report_points(spec, problem, 3)
    assert pts.shape == (5, 2)
    assert np.array_equal(pts[:3], draw_points(1, problem, 3))  # draw i is draw i without
    assert pts[3:].round(12).tolist() == [[0.0, 1.0], [1.0, 0.0]]
    assert design_draws(spec, {}, None, None, 3, None).draws == 5
    plain = SimpleNamespace(robustness={"seed": 1, "spread": 0.1, "corners": []})
    assert np.array_equal(report_points(plain, problem, 3), draw_points(1, problem, 3))
    assert design_draws(plain, {}, None, None, 3, None).draws == 3


def test_robustness_corners_name_the_drawn_parameters():
    raw = json.loads(SHIPPED.read_text())
    raw["study"].setdefault("robustness", {})["corners"] = [{"beam.EI": "low"}]
    assert study_spec(parse_scenario(raw, SHIPPED)).robustness["corners"] == [
        {"beam.EI": "low"}]
    raw["study"]["robustness"]["corners"] = [{"beam.EI": "low"}, {"lqr.Q[1]": "high"}]
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, SHIPPED))
    [p] = info.value.problems
    assert p.path == "$.study.robustness.corners[1].lqr.Q[1]"
    del raw["study"]["robustness"]["corners"]
    assert study_spec(parse_scenario(raw, SHIPPED)).robustness["corners"] == []


def test_the_report_says_what_a_robust_search_was_told():
    from orchestrator.study.report import _robust_searches

    assert _robust_searches({"shaping": {"robust_settling": None}}) == []
    lines = _robust_searches({
        "shaping": {},
        "gear": {"robust_settling": {"draws": 4, "seed": 2, "draws_run": 1076,
                                     "candidates": 117,
                                     "told_at": {"3.5": None, "4": 0.02721}}}})
    assert "| gear | 4 | 2 | none | 1076 | 117 |" in lines
    [row] = [line for line in _robust_searches({"gear": {"robust_settling": {
        "draws": 4, "seed": 2, "draws_run": 60, "candidates": 9,
        "corners": [{"beam.EI": "low", "beam.rho": "high"}, {"beam.EI": "high"}]}}})
        if line.startswith("| gear")]
    assert row == "| gear | 4 + 2 | 2 | beam.EI low, beam.rho high; beam.EI high | 60 | 9 |"
    assert "| family | 3.5 s | 4 s |" in lines and "| gear | - | 0.02721 |" in lines


def test_a_robust_family_takes_the_designs_an_earlier_run_drew_and_only_those(monkeypatch):
    """Earlier runs' designs join a robust family's front only with every draw in the log,
    told as its search told them; a design whose nominal point a told point dominates is not
    looked up (its told point could not reach the front)."""
    from orchestrator.design.optimizer import LogEnded
    from orchestrator.study import earlier
    from orchestrator.study.robust_search import ROBUST

    def rec(key, peak, settling):
        return {"key": key, "feasible": True, "constraints": {},
                "terms": {"tip_peak": peak, "tip_settling_time": settling}}

    this_run = [{**rec("mine", 0.05, 8.0),
                 ROBUST: {"draws": 2, "infeasible": 0, "settling": 9.0}}]
    logged = [rec("drawn", 0.04, 8.5),        # drawn by an earlier run: joins, told 9.5 s
              rec("nominal", 0.03, 7.0),      # a nominal family's design, never drawn
              rec("late", 0.06, 9.5),         # nominally dominated by this run's told point
              rec("broken", 0.045, 8.6)]      # drawn, infeasible in a draw
    told = {"drawn": {"draws": 2, "infeasible": 0, "settling": 9.5},
            "broken": {"draws": 2, "infeasible": 1, "settling": 9.1}}
    asked = []

    def draws(records):
        (r,) = records
        asked.append(r["key"])
        if r["key"] not in told:
            raise LogEnded("not in the log")
        return [{**r, ROBUST: told[r["key"]]}]

    monkeypatch.setattr(earlier, "logged_designs", lambda fam, ev, recs: list(logged))
    got = earlier.logged_told_designs(None, None, this_run, draws)
    assert [r["key"] for r in got] == ["drawn", "broken"]
    assert got[0][ROBUST]["settling"] == 9.5
    assert "late" not in asked and set(asked) == {"drawn", "nominal", "broken"}


def test_the_report_gives_each_bound_its_probe_and_verdict():
    from orchestrator.study.report import bounds_section

    probe = {"tried": 3, "feasible": 2, "joined": 1, "fall": 0.123, "at": 9.0,
             "broken": {"final_angle": 1}, "verdict": "widen"}
    fams = {"regulator": {"at_bounds": [
        {"variable": "lqr.Q[4]", "bound": "upper", "value": 1e10, "points": 16,
         "binding": True, "probed_value": 2.09e10, "probe": probe},
        {"variable": "lqr.Q[3]", "bound": "lower", "value": 1e-6, "points": 2,
         "binding": False}]},
        "robust": {"at_bounds": [{"variable": "lqr.Q[1]", "bound": "lower", "value": 0.25,
                                  "points": 1, "binding": True}]}}
    text = "\n".join(bounds_section(fams))
    assert ("| regulator | lqr.Q[4] | upper | 1e+10 | 16 | **yes** | 2.09e+10 | 2 / 3 | 1 | "
            "final_angle (1) | **widen**: 12.3 % at 9 s |") in text
    assert "| regulator | lqr.Q[3] | lower | 1e-06 | 2 | no | - | - | - | - | - |" in text
    assert "| robust | lqr.Q[1] | lower | 0.25 | 1 | **yes** | - | - | - | - | - |" in text
    assert all(f"*{k}*" in text for k in VERDICTS)
    assert bounds_section({"regulator": {"at_bounds": []}})[2].startswith("No variable")
    fams["regulator"]["at_bounds"][0]["probe"] = dict(probe, verdict="between", fall=0.004)
    assert "| between (0.4 % at 9 s) |" in "\n".join(bounds_section(fams))


def test_a_search_is_measured_against_the_pool_at_the_compared_times():
    from orchestrator.study.report import _most_above

    times = [2.0, 3.0, 4.0]
    assert _most_above([None, 0.05, 0.04], [None, 0.05, 0.02], times) == ("+100 %", 4.0)
    # the pool has a design settled by 3 s and this search none: it is not there at all
    assert _most_above([None, None, 0.02], [None, 0.05, 0.02], times) == ("none settled", 3.0)
    assert _most_above([0.1, 0.05, 0.02], [0.1, 0.05, 0.02], times) == ("0 %", None)
