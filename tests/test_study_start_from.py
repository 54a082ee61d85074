"""``start_from``: a family's first generation from the fronts of earlier families of the study.

Checked on the shipped single-beam study's families (no simulation): the mapping of a design
of one family into another (shared values kept, a hyperbolic law sampled at a free-form
family's knots, designs outside the box or of another kind left out), the pooled first
generation, and the section's checks of the names."""

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

from orchestrator.scenario import ScenarioError, parse_scenario
from orchestrator.study.search import to_problem_coordinates
from orchestrator.study.section import study_spec
from orchestrator.study.start_from import knot_drives, labels, mapped_design, pooled_start

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "scenarios" / "single_beam_study.json"
Q = {f"lqr.Q[{i}]": v for i, v in enumerate([80.0, 2e-3, 3e-3, 1e-3, 100.0, 1e-3, 5e-3,
                                               1e-3], start=1)}


@pytest.fixture(scope="module")
def families():
    spec = study_spec(parse_scenario(json.loads(SHIPPED.read_text()), SHIPPED))
    return {f.name: f for f in spec.families}


def _rec(design, peak=0.05, settle=3.0):
    return {"feasible": True, "design": design,
            "terms": {"tip_peak": peak, "tip_settling_time": settle}}


def test_a_free_form_family_varies_the_knots_of_its_drive(families):
    assert knot_drives(families["freeform_convex"]) == {
        "drive": [f"drive.knot[{k}]" for k in range(1, 5)]}
    assert knot_drives(families["hyperbolic_convex"]) == {}


def test_a_hyperbolic_design_starts_the_free_form_family_as_its_law_at_the_knots(families):
    c1, c2 = 0.25, 2.0
    design = mapped_design(families["freeform_convex"], families["hyperbolic_convex"],
                           {**Q, "drive.c1": c1, "drive.c2": c2})
    # the knots are equally spaced on the 90 degree slew: N_g = c2 / (c1 + theta2) there
    want = {f"drive.knot[{j}]": c2 / (c1 + (j - 1) * math.pi / 6) for j in range(1, 5)}
    assert set(design) == set(Q) | set(want)
    assert {k: design[k] for k in want} == pytest.approx(want, rel=1e-12)
    assert {k: design[k] for k in Q} == Q


def test_a_design_outside_the_box_or_of_another_kind_is_left_out(families):
    free, hyp = families["freeform_convex"], families["hyperbolic_convex"]
    # c2 / c1 = 40 at the first knot: above the knots' box (25)
    assert mapped_design(free, hyp, {**Q, "drive.c1": 0.05, "drive.c2": 2.0}) is None
    # a set-point ramp's duration: the hyperbolic family has no set-point
    shaping = {**Q, "setpoint.T": 2.0, "setpoint.omega": 8.0, "setpoint.profile": 1,
               "setpoint.shaper": 1}
    assert mapped_design(hyp, families["shaping"], shaping) is None
    # the regulator's weights in the hyperbolic family: its own c1, c2 (the FMU's, inside)
    into = mapped_design(hyp, families["regulator"], Q)
    assert into == {**Q, "drive.c1": 0.153083, "drive.c2": 1.81478}
    # a contained family's design at the value the contains entry states (the 1:1 drive's
    # N_p), not the FMU's own 0 (which the drive reads as K_t/R_a, outside the box)
    ratio = families["shaping_ratio"]
    assert mapped_design(ratio, families["shaping"], shaping)["drive.Np"] == \
        ratio.contains_at["shaping"]["drive.Np"]


def test_a_pooled_start_keeps_every_front_whole_each_design_once(families):
    free, hyp = families["freeform_convex"], families["hyperbolic_convex"]
    started = copy.copy(free)
    object.__setattr__(started, "start_from", ("freeform_convex", "hyperbolic_convex"))
    knots = {"drive.knot[1]": 8.0, "drive.knot[2]": 3.0, "drive.knot[3]": 2.0,
             "drive.knot[4]": 1.5}
    own = [_rec({**Q, **knots}, 0.05, 3.0), _rec({**Q, **knots}, 0.05, 3.0)]  # twice
    # dominated by the free-form design on both objectives, and kept: a robust search
    # wants the designs a nominal front drops
    worse = _rec({**Q, "drive.c1": 0.25, "drive.c2": 2.0}, 0.09, 4.0)
    outside = _rec({**Q, "drive.c1": 0.05, "drive.c2": 2.0}, 0.2, 5.0)
    start = pooled_start(started, {"freeform_convex": (free, own),
                                   "hyperbolic_convex": (hyp, [worse, outside])},
                         population=6, seed=4)
    assert start["sources"] == labels(started) == [
        "front of freeform_convex (start_from)", "front of hyperbolic_convex (start_from)"]
    assert (start["rows"], start["outside_box"], start["designs"]) == (4, 1, 2)
    X = np.asarray(start["X"])
    assert X.shape == (6, len(free.problem.variables))
    assert bool(np.all((X >= 0) & (X <= 1)))
    first = free.problem.design(to_problem_coordinates(free, X[0]))
    assert first == pytest.approx({**Q, **knots}, rel=1e-9)
    second = free.problem.design(to_problem_coordinates(free, X[1]))
    assert second["drive.knot[1]"] == pytest.approx(2.0 / 0.25, rel=1e-9)
    # the random fill is the seed's, as a warm start's
    again = pooled_start(started, {"freeform_convex": (free, own),
                                   "hyperbolic_convex": (hyp, [worse, outside])},
                         population=6, seed=4)
    assert again["X"] == start["X"]
    # a --warm-start file's designs come first, its rows counted with the fronts'
    warm = {"sources": ["a.csv"], "rows": 3, "outside_box": 1, "designs": 1,
            "X": [list(X[1]), *np.random.default_rng(0).random((5, X.shape[1])).tolist()]}
    pooled = pooled_start(started, {"freeform_convex": (free, own),
                                    "hyperbolic_convex": (hyp, [worse])},
                          population=6, seed=4, warm=warm)
    assert pooled["sources"] == ["a.csv", *labels(started)]
    assert (pooled["rows"], pooled["outside_box"], pooled["designs"]) == (6, 1, 2)
    assert pooled["X"][0] == list(X[1])


def test_start_from_names_earlier_families_once():
    raw = json.loads(SHIPPED.read_text())
    fams = raw["study"]["families"]
    fams["freeform_convex"]["start_from"] = ["hyperbolic_convex", "hyperbolic_convex",
                                             "freeform_convex"]
    fams["regulator"]["start_from"] = ["shaping"]
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, SHIPPED))
    found = {p.path: p.message for p in info.value.problems}
    assert "again" in found["$.study.families.freeform_convex.start_from[1]"]
    assert "'freeform_convex'" in found["$.study.families.freeform_convex.start_from[2]"]
    assert "regulator is the first family" in found["$.study.families.regulator.start_from[0]"]
    good = json.loads(SHIPPED.read_text())
    good["study"]["families"]["freeform_convex"]["start_from"] = ["hyperbolic_convex",
                                                                  "regulator"]
    spec = study_spec(parse_scenario(good, SHIPPED))
    assert spec.families[-1].start_from == ("hyperbolic_convex", "regulator")


def test_a_kept_start_is_replayed_only_for_the_same_sources(families, tmp_path):
    """--resume: the start kept beside the log is used when it was made from this family's
    start_from fronts (and the same files, when files are given), refused otherwise."""
    from orchestrator.study.warm import WarmStartError, load_or_make, save

    free = copy.copy(families["freeform_convex"])
    object.__setattr__(free, "start_from", ("hyperbolic_convex",))
    n = len(free.problem.variables)
    X = np.random.default_rng(1).random((4, n)).tolist()
    own = labels(free)

    def kept(sources):
        save(tmp_path, free, 1, {"sources": sources, "rows": 1, "outside_box": 0,
                                 "designs": 1, "X": X})

    kept(["a.csv", *own])
    for files in ([], ["a.csv"]):  # the files may be left out on --resume
        start = load_or_make(tmp_path, free, 1, 4, [], files, True, own)
        assert start["X"] == X and not start["new"]
    with pytest.raises(WarmStartError, match="another --seed"):
        load_or_make(tmp_path, free, 1, 4, [], ["b.csv"], True, own)
    kept(["a.csv"])  # made before the family started from a front
    with pytest.raises(WarmStartError, match="front of hyperbolic_convex"):
        load_or_make(tmp_path, free, 1, 4, [], [], True, own)
    # a new one: nothing kept yet, no file, the fronts to come
    fresh = load_or_make(tmp_path / "new", free, 1, 4, [], [], False, own)
    assert fresh["new"] and fresh["designs"] == 0 and fresh["sources"] == []
