"""``orchestrate study``: the study section's validation, a tiny study end to end on 2 workers,
and resume after SIGKILL. The studies here are tiny (population 4, one generation, a 4 s
horizon instead of the shipped 8 s) so that they stay within seconds; they check the path,
not the physics."""

import copy
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.scenario import ScenarioError, parse_scenario
from orchestrator.study.command import study_main
from orchestrator.study.section import study_spec

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "scenarios" / "single_beam_study.json"


def tiny(tmp_path, families=("regulator", "shaping")) -> Path:
    raw = json.loads(SHIPPED.read_text())
    st = raw["study"]
    st["families"] = {k: v for k, v in st["families"].items() if k in families}
    st["evaluation"]["stop"] = 4.0  # short horizon: the test checks the path, not the front
    st["search"] = {"population": 4, "generations": 1, "seed": 3}
    raw["cases"] = {"circular": raw["cases"]["circular"]}
    path = tmp_path / "tiny_study.json"
    path.write_text(json.dumps(raw))
    return path


def problems_of(raw):
    with pytest.raises(ScenarioError) as info:
        study_spec(parse_scenario(raw, SHIPPED))
    return {p.path: p.message for p in info.value.problems}


def test_shipped_study_resolves_every_family():
    spec = study_spec(parse_scenario(json.loads(SHIPPED.read_text()), SHIPPED))
    assert [f.name for f in spec.families] == ["regulator", "shaping", "hyperbolic",
                                               "hyperbolic_convex", "freeform_convex"]
    free = spec.families[-1]
    assert len(free.monotone) == 4 and "convex:drive" in free.problem.constraint_names()


def test_study_problems_are_reported_at_their_place_in_the_study():
    raw = json.loads(SHIPPED.read_text())
    bad = copy.deepcopy(raw)
    fams = bad["study"]["families"]
    fams["regulator"]["variables"][0]["name"] = "drive.nonexistent"
    fams["shaping"]["connections"][0] = ["setpoint.theta_ref", "controller.nope"]
    fams["freeform_convex"]["monotone"] = ["drive.knot[1]", "drive.knot[9]"]
    bad["study"]["constraints"][1]["signal"] = "beam.nothing"
    found = problems_of(bad)
    assert any(p.startswith("$.study.families.regulator.variables[0]") for p in found)
    assert any(p.startswith("$.study.families.shaping.connections[0]") for p in found)
    assert "$.study.families.freeform_convex.monotone[1]" in found
    assert any(p.startswith("$.study.constraints[1]") for p in found)


def test_study_schema_names_the_field(tmp_path):
    raw = json.loads(SHIPPED.read_text())
    raw["study"]["search"]["population"] = 2
    raw["study"]["families"]["bad name!"] = raw["study"]["families"]["regulator"]
    with pytest.raises(ScenarioError) as info:
        parse_scenario(raw, SHIPPED)
    paths = [p.path for p in info.value.problems]
    assert any("$.study.search.population" in p for p in paths)
    assert any("$.study.families" in p for p in paths)


def test_cli_refuses_bad_input_with_one_line(tmp_path, capsys):
    assert study_main([str(tiny(tmp_path)), "--out", str(tmp_path / "o"), "--families",
                       "nope", "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert "--families" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_tiny_study_on_two_workers(tmp_path):
    out = tmp_path / "out"
    rc = study_main([str(tiny(tmp_path)), "--out", str(out), "--workers", "2",
                     "--no-progress", "--robustness", "2"])
    assert rc == 0
    log = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    keys = [r["key"] for r in log]
    assert len(keys) == len(set(keys)) >= 1 + 2 * 4  # the seed case, two families
    rows = (out / "fronts.csv").read_text().splitlines()
    assert rows[0].startswith("family,q1_peak [m],settling_time [s]")
    families = {r.split(",")[0] for r in rows[1:]}
    assert families <= {"regulator", "shaping"}
    for fam in families:  # every front has a knee: a scenario 'orchestrate run' accepts
        sc = parse_scenario(json.loads((out / "knees" / f"{fam}.json").read_text()),
                            out / "knees" / f"{fam}.json")
        assert "study" not in sc.raw
        assert (out / "knees" / f"{fam}_gear" / "driver.dxf").is_file()
    assert (out / "fronts.png").stat().st_size > 0
    report = (out / "report.md").read_text()
    assert report.startswith("# Design study:") and "| family |" in report
    # a second run without --resume refuses to touch the log
    assert study_main([str(tiny(tmp_path)), "--out", str(out), "--workers", "0"]) == 2


def test_resume_after_sigkill_loses_nothing(tmp_path):
    scenario = tiny(tmp_path, families=("regulator",))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "orchestrator", "study", str(scenario), "--out", str(out),
           "--workers", "0", "--no-progress", "--generations", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    log = out / "evaluations.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and len(log.read_bytes().splitlines()) >= 3:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the study ended before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    done = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    after = [json.loads(line) for line in log.read_text().splitlines()]
    keys = [r["key"] for r in after]
    assert len(keys) == len(set(keys))  # nothing twice
    assert [r["key"] for r in after[: len(before)]] == [r["key"] for r in before]  # kept
    assert len(after) > len(before)
    assert (out / "fronts.csv").is_file()
