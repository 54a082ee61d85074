"""The six shipped seed scenarios carry the paper's numbers (issue 16, item 4).

Each value that shapes the simulated slew is checked as the FMU will use it: the scenario's
parameter if it sets one, else the FMU's port default. Sources of the expected numbers:

* gear parameters (c1, c2) and gains: :mod:`slewgear.paper` (Tables 2b, 5b, Eqs 37, 38, the
  Section 5 gear parameters);
* motor and beam data, which :mod:`slewgear.paper` does not hold: the pinned set of
  docs/model.md, written out below (Tables 1a, 1b, 4a, 4b as read there: L = 1.0 m, beam-2
  R_a = 1.1 Ohm), with the ideal drive (K_b = I_m = C_v = 0) that docs/model.md pins for the
  six figures' scenarios;
* project choices (N_p = K_t/R_a, C = 0.10 m, min ratio 0.1, slew range pi/2, hub inertia 0,
  the printed Eq 21 mass matrix, set-points pi/2, no saturation, 8 s from rest): docs/model.md's
  pinned set too.

Floats are compared to 1e-15 relative: the files hold the paper's numbers in full (pi/10 as
0.3141592653589793), so only the last bit of a decimal round trip may differ.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from slewgear import paper
from slewgear.components import COMPONENTS

ROOT = Path(__file__).resolve().parents[1]

# docs/model.md, "Equations and pinned parameters"
BEAM = {"L": 1.0, "EI": 0.71, "rho": 0.47916, "h": 0.041e-2, "hub_inertia": 0.0}
IDEAL = {"Kb": 0.0, "Im": 0.0, "Cv": 0.0, "Np": 0.0}  # Np 0 means the pinned Kt/Ra
GEAR_PINS = {"C": 0.10, "min_ratio": 0.1, "theta_max": math.pi / 2}
TABLE1A = {"Kt": 9.3e-3, "Ra": 1.1}
TABLE4A = ({"Kt": 0.0346, "Ra": 4.0}, {"Kt": 9.3e-3, "Ra": 1.1})

CASES = [(s, c) for s in ("single", "two") for c in paper.CASES]


def _expected(structure, case):
    """``{instance: {variable: (value, source)}}`` for one shipped scenario."""
    two = structure == "two"
    if two:
        gain = paper.EQ38_G if case == "optimal" else paper.TABLE5B_G
        gsrc = "Eq 38" if case == "optimal" else "Table 5b"
        gears = paper.TWO_BEAM_GEARS[case]
        drives = {"drive1": (TABLE4A[0], gears[0]), "drive2": (TABLE4A[1], gears[1])}
    else:
        gain = paper.EQ37_G if case == "optimal" else paper.TABLE2B_G
        gsrc = "Eq 37" if case == "optimal" else "Table 2b"
        drives = {"drive": (TABLE1A, paper.SINGLE_GEARS[case])}
    want = {"beam": {k: (v, "docs/model.md Table 1b/4b") for k, v in BEAM.items()},
            "controller": {}}
    if two:
        want["beam"]["mass_matrix"] = (0, "docs/model.md: printed Eq 21")
        refs = ("theta_ref[1]", "theta_ref[2]")
        starts = ([f"theta_start[{j}]" for j in (1, 2)] + [f"theta_dot_start[{j}]" for j in (1, 2)]
                  + [f"q_start[{k}]" for k in range(1, 5)]
                  + [f"q_dot_start[{k}]" for k in range(1, 5)])
    else:
        want["beam"]["n_modes"] = (3, "docs/model.md: 3 modes")
        refs = ("theta_ref",)
        starts = (["theta_start", "theta_dot_start"] + [f"q_start[{k}]" for k in range(1, 4)]
                  + [f"q_dot_start[{k}]" for k in range(1, 4)])
    want["beam"].update({s: (0.0, "docs/model.md: from rest") for s in starts})
    ctl = want["controller"]
    for i, row in enumerate(gain, start=1):
        for k, g in enumerate(row, start=1):
            ctl[f"G[{i},{k}]"] = (float(g), f"slewgear.paper {gsrc}")
    ctl.update({r: (math.pi / 2, "docs/model.md: 90 degree slew") for r in refs})
    ctl["E_max"] = (0.0, "docs/model.md: no saturation")
    for name, (motor, gear) in drives.items():
        d = {k: (v, "docs/model.md Table 1a/4a") for k, v in motor.items()}
        d.update({k: (v, "docs/model.md: ideal drive") for k, v in IDEAL.items()})
        d.update({k: (v, "docs/model.md: pinned gear geometry") for k, v in GEAR_PINS.items()})
        if gear is None:
            d["gear_law"] = (0, f"slewgear.paper {case}: circular 1:1")
        else:
            d["gear_law"] = (1, f"slewgear.paper {case}: hyperbolic")
            d["c1"] = (gear[0], f"slewgear.paper {case} gears")
            d["c2"] = (gear[1], f"slewgear.paper {case} gears")
        want[name] = d
    return want


def _same(a, b):
    return a == b if isinstance(b, int) else math.isclose(a, b, rel_tol=1e-15, abs_tol=0.0)


@pytest.mark.parametrize("structure,case", CASES, ids=[f"{s}_beam_{c}" for s, c in CASES])
def test_shipped_scenario_carries_the_papers_numbers(structure, case):
    name = f"{structure}_beam_{case}.json"
    raw = json.loads((ROOT / "scenarios" / name).read_text())
    wrong = []
    for inst, variables in _expected(structure, case).items():
        if inst not in raw["instances"]:
            wrong.append(f"{name}: no instance {inst!r}")
            continue
        spec = raw["instances"][inst]
        defaults = {p.name: p.start for p in COMPONENTS[spec["fmu"]].ports}
        for var, (want, source) in variables.items():
            if var in spec["parameters"]:
                got, origin = spec["parameters"][var], "set in the file"
            elif var in defaults:
                got, origin = defaults[var], f"{spec['fmu']} FMU default"
            else:
                wrong.append(f"{name}: {inst}.{var}: not a parameter of {spec['fmu']}")
                continue
            if not _same(got, want):
                wrong.append(f"{name}: {inst}.{var} = {got!r} ({origin}) but expected {want!r} "
                             f"({source})")
    exp = raw["experiment"]
    if (exp["start"], exp["stop"]) != (0.0, 8.0):
        wrong.append(f"{name}: experiment {exp['start']} to {exp['stop']} s but the seed "
                     f"simulates 0 to 8 s (docs/model.md)")
    assert not wrong, "\n".join(wrong)


def test_the_check_names_a_changed_value(tmp_path, monkeypatch):
    """A scenario with one gain changed fails, naming file, instance and variable."""
    raw = json.loads((ROOT / "scenarios" / "two_beam_optimal.json").read_text())
    raw["instances"]["controller"]["parameters"]["G[2,6]"] = -236.0
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "two_beam_optimal.json").write_text(json.dumps(raw))
    monkeypatch.setattr(f"{__name__}.ROOT", tmp_path)
    with pytest.raises(AssertionError, match=r"two_beam_optimal\.json: controller\.G\[2,6\] "
                                             r"= -236\.0 \(set in the file\) but expected "
                                             r"-236\.191"):
        test_shipped_scenario_carries_the_papers_numbers("two", "optimal")
    assert np.isclose(paper.EQ38_G[1, 5], -236.191)
