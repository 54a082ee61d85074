"""``orchestrate study``: the study section's validation, a tiny study end to end on 2 workers,
resume after SIGKILL and across a change of budget, the command line's refusals and signals.
The studies here are tiny (population 4, one or two generations, a 4 s horizon instead of the
shipped 8 s, constraints so wide that the first designs are feasible) so that they stay within
seconds; they check the path, not the physics."""

import copy
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.scenario import ScenarioError, parse_scenario
from orchestrator.study.command import study_main
from orchestrator.study.fronts import front
from orchestrator.study.section import study_spec

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "scenarios" / "single_beam_study.json"


COSIM = {"algorithm": "implicit",
         "implicit": {"method": "newton", "tolerance": 1e-7, "max_iterations": 20,
                      "reuse_jacobian": True, "scheme": "midpoint"},
         "adaptive": {"tolerance": 0.01, "min_step": 1.5625e-05, "max_step": 0.002,
                      "estimator": "extrapolation"}}
"""The tiny studies' search: the co-simulation at H = 2 ms (cheap, and the same path wherever
the model-exchange master runs)."""


def tiny(tmp_path, families=("regulator", "hyperbolic"), cosim=False) -> Path:
    """A tiny copy of the shipped study, searched by :data:`COSIM`.

    ``cosim``: the accurate simulations by that co-simulation too instead of the
    model-exchange master (for the shaping family: the Setpoint has no FMI 3.0 build yet).
    """
    raw = json.loads(SHIPPED.read_text())
    st = raw["study"]
    st["families"] = {k: v for k, v in st["families"].items() if k in families}
    for fam in st["families"].values():  # a family may hold only the families kept
        fam["contains"] = [c for c in fam.get("contains", [])
                           if (c if isinstance(c, str) else c["family"]) in families]
    # short horizon: the test checks the path, not the front
    st["evaluation"] = {"stop": 4.0, "step": 0.002, "coupling": COSIM}
    st["search"] = {"population": 4, "generations": 1, "seed": 3}
    st["robustness"]["draws"] = 0  # --robustness N asks for them
    st["robustness"].pop("corners", None)  # the tests that check corners name their own
    for c in st["constraints"]:  # a tiny search is far from the shipped bounds: widen them
        if c["type"] == "tip_deflection":
            c["fraction"] = 0.9
        elif c["type"] == "final_angle":
            c["tolerance"] = 0.5
        elif c["type"] == "signal_bounds":
            c["lower"], c["upper"] = -10.0, 10.0
    if cosim:
        st["accurate"] = {"coupling": COSIM, "step": 0.002}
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
    assert [f.name for f in spec.families] == ["regulator", "shaping", "shaping_ratio",
                                               "hyperbolic", "hyperbolic_convex",
                                               "freeform_convex"]
    free = spec.families[-1]
    assert len(free.monotone) == 1 and len(free.monotone[0]) == 4
    assert "convex:drive" in free.problem.constraint_names()


def test_shipped_two_beam_and_dc_studies_resolve():
    for name, drives in (("two_beam_study", ("drive1", "drive2")),
                         ("single_beam_dc_study", ("drive",))):
        path = ROOT / "scenarios" / f"{name}.json"
        spec = study_spec(parse_scenario(json.loads(path.read_text()), path))
        dc_only = ["regulator_drive"] if len(drives) == 1 else []
        assert [f.name for f in spec.families] == ["regulator", *dc_only, "shaping",
                                                   "shaping_ratio", "hyperbolic",
                                                   "hyperbolic_convex", "freeform_convex",
                                                   "freeform_convex_robust"]
        # the free-form gear is searched a second time for robust settling, with random
        # draws other than the report's and the beam's two frequency corners, which every
        # shipped study's report draws end with too
        freq = [{"beam.EI": "low", "beam.rho": "high"}, {"beam.EI": "high", "beam.rho": "low"}]
        assert [f.robust for f in spec.families if f.robust] == [
            {"draws": 4, "seed": 2, "corners": freq}]
        assert spec.robustness["seed"] != 2
        assert spec.robustness["corners"] == freq
        # started from this study's nominal free-form and convex hyperbolic fronts
        assert spec.families[-1].start_from == ("freeform_convex", "hyperbolic_convex")
        # the free-ratio circular baseline varies every drive's step-down box; on the DC drive
        # its LQR is designed on the drive plant at that ratio
        ratio = next(f for f in spec.families if f.name == "shaping_ratio").problem
        assert {f"{d}.Np" for d in drives} <= set(ratio.names)
        plant = ratio.regulator.get("plant", "unit_torque")
        assert plant == ("drive" if dc_only else "unit_torque")
        free = spec.families[-2]
        assert free.name == "freeform_convex"
        assert len(free.monotone) == len(drives)  # one knot sequence per drive
        assert {f"convex:{d}" for d in drives} <= set(free.problem.constraint_names())
        for fam in spec.families:  # the search and the re-simulation by model exchange
            assert fam.problem.evaluation.coupling.algorithm == "model-exchange"
            assert fam.accurate.evaluation.coupling.algorithm == "model-exchange"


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
    good = copy.deepcopy(raw)
    good["study"]["search"]["convergence"]["compared"] = 0.01
    assert study_spec(parse_scenario(good, SHIPPED)).search["convergence"] == {
        "tolerance": 0.005, "window": 5, "compared": 0.01}
    raw["study"]["search"]["population"] = 2
    raw["study"]["search"]["convergence"]["compared"] = 0
    raw["study"]["families"]["bad name!"] = raw["study"]["families"]["regulator"]
    with pytest.raises(ScenarioError) as info:
        parse_scenario(raw, SHIPPED)
    paths = [p.path for p in info.value.problems]
    assert any("$.study.search.population" in p for p in paths)
    assert any("$.study.search.convergence.compared" in p for p in paths)
    assert any("$.study.families" in p for p in paths)


def test_cli_refuses_bad_input_with_one_line(tmp_path, capsys):
    assert study_main([str(tiny(tmp_path)), "--out", str(tmp_path / "o"), "--families",
                       "nope", "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert "--families" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_tiny_study_on_two_workers(tmp_path):
    from orchestrator.cosim.subcommands import run_main

    out = tmp_path / "out"
    rc = study_main([str(tiny(tmp_path)), "--out", str(out), "--workers", "2",
                     "--no-progress", "--robustness", "2"])
    assert rc == 0
    log = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    keys = [r["key"] for r in log]
    assert len(keys) == len(set(keys)) >= 1 + 2 * 4  # the seed case, two families
    rows = (out / "fronts.csv").read_text().splitlines()
    assert rows[0].startswith("family,tip_peak [m],tip_settling_time [s],hub_settling_time "
                              "[s],residual_vibration [m],q1_peak [m]")
    families = {r.split(",")[0] for r in rows[1:]}
    assert families and families <= {"regulator", "hyperbolic"}
    result = json.loads((out / "study.json").read_text())
    spec = study_spec(parse_scenario(json.loads(tiny(tmp_path).read_text()), SHIPPED))
    accurate = {f.name: f.accurate for f in spec.families}
    by_key = {r["key"]: r for r in log}
    for fam in families:
        entry = result["families"][fam]
        # the knee and every front point are records of the accurate (model-exchange) runs
        keys = _accurate_keys(log, accurate[fam])
        assert entry["knee"]["key"] in keys
        peaks = [float(line.split(",")[1]) for line in rows[1:] if line.startswith(fam + ",")]
        assert sorted(peaks) == sorted(r["terms"]["tip_peak"]
                                       for r in front([by_key[k] for k in keys]))
        assert entry["hypervolume"][0]["generation"] == 1 and entry["search_front"] >= 1
        assert all(len(h["compared"]) == len(spec.comparison) for h in entry["hypervolume"])
        assert accurate[fam].evaluation.coupling.algorithm == "model-exchange"
        knee_path = out / "knees" / f"{fam}.json"  # a scenario 'orchestrate run' accepts
        sc = parse_scenario(json.loads(knee_path.read_text()), knee_path)
        assert "study" not in sc.raw and sc.coupling.algorithm == "model-exchange"
        assert (out / "knees" / f"{fam}_gear" / "driver.dxf").is_file()
    fam = sorted(families)[0]
    assert run_main([str(out / "knees" / f"{fam}.json"), "--out", str(tmp_path / "run")]) == 0
    assert json.loads((tmp_path / "run" / "results.json").read_text())["status"] == "complete"
    assert (out / "fronts.png").stat().st_size > 0 and (out / "hypervolume.png").is_file()
    report = (out / "report.md").read_text()
    assert report.startswith("# Design study:") and "| family |" in report
    assert "| compared peaks moved, last " in report  # the convergence table's last column
    for section in ("## Convergence of the search", "## Families at equal settling times",
                    "## Is a noncircular gear worth it?", "## Robustness",
                    "## Settled by then in every draw",
                    "What the accurate simulation changed"):
        assert section in report
    # the answer again between designs settled in both draws: a row per compared time
    assert [r["settling"] for r in result["robust_answer"]] == list(spec.comparison)
    # a second run without --resume refuses to touch the log
    assert study_main([str(tiny(tmp_path)), "--out", str(out), "--workers", "0"]) == 2


def _accurate_keys(log, problem) -> set:
    """Keys of the log's records that are evaluations of ``problem`` (its tasks' keys).

    The seed's cases (their one variable is ``controller.E_max``) are left out: the circular
    case is an evaluation of the regulator family's scenario too.
    """
    from orchestrator.design.evaluation import make_task
    from orchestrator.design.optimizer import fmu_hashes

    hashes = fmu_hashes(problem.evaluation)
    logged = {r["key"] for r in log}
    designs = [r["parameters"] for r in log if "controller.E_max" not in r["parameters"]]
    return {k for k in (make_task(problem, p, hashes)["key"] for p in designs) if k in logged}


@pytest.mark.slow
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


def test_negative_workers_are_refused_in_one_line(tmp_path):
    """Issue 22 item 8: --workers -2 hung (a local cluster of -2 workers never starts) and
    ignored SIGTERM; it is refused like optimize refuses it. A subprocess with a timeout, so
    that the hang fails the test instead of hanging it."""
    done = subprocess.run([sys.executable, "-m", "orchestrator", "study", str(tiny(tmp_path)),
                           "--out", str(tmp_path / "o"), "--workers", "-2"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "orchestrate study: --workers: expected a whole number >= 0 but found -2"]
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_family_added_on_resume_reuses_the_others_log(tmp_path):
    """A study may gain a family on --resume: the families are not fingerprinted (their
    designs are keyed in the log), so the first family's evaluations are served from the log;
    what every family shares still is, so a changed constraint is refused."""
    out = tmp_path / "out"
    args = ["--out", str(out), "--workers", "0", "--no-progress"]
    assert study_main([str(tiny(tmp_path, families=("regulator",)))] + args) == 0
    first = (out / "evaluations.jsonl").read_text().splitlines()
    assert study_main([str(tiny(tmp_path)), "--resume"] + args) == 0
    after = (out / "evaluations.jsonl").read_text().splitlines()
    assert after[: len(first)] == first
    new = [json.loads(line) for line in after[len(first):]]
    regulator = {json.loads(line)["key"] for line in first}
    assert new and not {r["key"] for r in new} & regulator
    result = json.loads((out / "study.json").read_text())
    assert set(result["families"]) == {"regulator", "hyperbolic"}
    raw = json.loads(tiny(tmp_path).read_text())
    raw["study"]["constraints"][0]["fraction"] = 0.8
    changed = tmp_path / "changed.json"
    changed.write_text(json.dumps(raw))
    assert study_main([str(changed), "--resume"] + args) == 2


def test_resume_takes_a_log_of_this_study_whatever_its_names_and_refuses_another(tmp_path):
    """The fingerprint leaves out the names and descriptions (a log of the study under
    another name or description is its log, as are logs fingerprinted with them before), but
    not the physics, objectives or constraints."""
    from orchestrator.study.command import _check_resume, _fingerprint, _Refused

    raw = json.loads(SHIPPED.read_text())

    def spec_of(change=None):
        data = copy.deepcopy(raw)
        if change:
            change(data)
        return study_spec(parse_scenario(data, SHIPPED))

    out = tmp_path / "out"
    out.mkdir()
    (out / "evaluations.jsonl").write_text('{"key": "a", "objective": 1.0}\n')
    for stored in (_fingerprint(spec_of()), _fingerprint(spec_of(), legacy=True)):
        (out / "study.json").write_text(json.dumps({"fingerprint": stored, "runs": []}))

        def renamed(d):
            d.update(name="another", description="another text")
            d["study"]["description"] = "another question"

        assert _check_resume(out, spec_of(), True) == []
        if stored == _fingerprint(spec_of()):
            assert _check_resume(out, spec_of(renamed), True) == []

        def stiffer(d):
            d["study"]["constraints"][0]["fraction"] = 0.05

        with pytest.raises(_Refused, match="belongs to another study"):
            _check_resume(out, spec_of(stiffer), True)
    assert _fingerprint(spec_of()) != _fingerprint(spec_of(), legacy=True)


def test_replay_only_needs_resume(tmp_path, capsys):
    out = tmp_path / "o"
    assert study_main([str(tiny(tmp_path)), "--out", str(out), "--replay-only"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "orchestrate study: --replay-only: expected --resume (it reports what the log of a "
        "study holds)"]
    assert not out.exists()


def test_a_family_named_twice_is_refused(tmp_path, capsys):
    """Issue 22 item 11: --families regulator,regulator was accepted."""
    assert study_main([str(tiny(tmp_path)), "--out", str(tmp_path / "o"), "--families",
                       "regulator,regulator", "--workers", "0", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["orchestrate study: --families: expected each family once but found "
                   "regulator more than once"]
    assert not (tmp_path / "o").exists()


def test_a_problem_of_the_study_section_is_printed_once(tmp_path, capsys):
    """Issue 22 item 13: a problem shared by the families was printed once per family."""
    raw = json.loads(SHIPPED.read_text())
    raw["study"]["constraints"][1]["signal"] = "beam.nothing"
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(raw))
    assert study_main([str(path), "--out", str(tmp_path / "o"), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("$.study.constraints[1].signal") == 1 and "Traceback" not in err


def test_sigterm_stops_a_running_study(tmp_path):
    """Issue 22 item 8: SIGTERM must stop the study (exit 143, the log kept for --resume)."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "orchestrator", "study", str(tiny(tmp_path)), "--out",
           str(out), "--workers", "0", "--no-progress", "--generations", "3"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    log = out / "evaluations.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and len(log.read_bytes().splitlines()) >= 2:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the study ended before it could be stopped"
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=60)  # one evaluation in flight: seconds
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 143, err[-2000:]
    assert "--resume" in err and not (out / "report.md").exists()


@pytest.mark.slow
def test_resume_with_a_larger_budget_goes_on_and_counts_every_run(tmp_path):
    """Resume across a change of budget: --generations 1, then --resume --generations 2 asks
    for the first generation again (served by the log) and runs the second; the report's
    wall time is the sum over both runs. The shaping family with its categorical profile and
    shaper, re-simulated by the co-simulation (the Setpoint has no FMI 3.0 build)."""
    scenario = tiny(tmp_path, families=("shaping",), cosim=True)
    raw = json.loads(scenario.read_text())
    variables = [v["name"] for v in raw["study"]["families"]["shaping"]["variables"]]
    assert "setpoint.profile" in variables and "setpoint.shaper" in variables
    out = tmp_path / "out"
    args = [str(scenario), "--out", str(out), "--workers", "0", "--no-progress"]
    assert study_main(args + ["--generations", "1"]) == 0
    first = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    one = json.loads((out / "study.json").read_text())
    assert one["families"]["shaping"]["generations"] == 1
    assert study_main(args + ["--generations", "2", "--resume"]) == 0
    after = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    assert [r["key"] for r in after[: len(first)]] == [r["key"] for r in first]
    assert len(after) > len(first) and len({r["key"] for r in after}) == len(after)
    two = json.loads((out / "study.json").read_text())
    assert two["families"]["shaping"]["generations"] == 2
    assert [h["generation"] for h in two["families"]["shaping"]["hypervolume"]] == [1, 2]
    assert two["families"]["shaping"]["hypervolume"][0] == one["families"]["shaping"][
        "hypervolume"][0]
    assert len(two["runs"]) == 2
    assert two["total_wall_time"] == pytest.approx(sum(r["wall_time"] for r in two["runs"]))
    assert two["runs"][0]["wall_time"] == pytest.approx(one["wall_time"], rel=0.05)
    report = (out / "report.md").read_text()
    assert f"Wall time: {two['total_wall_time']:.0f} s over 2 run(s)" in report
    profiles = {r["design"]["setpoint.profile"] for r in after
                if "setpoint.profile" in r.get("design", {})}
    assert profiles and profiles <= {1, 2}
    # --replay-only with a larger cap searches nothing new: the report of what the log holds
    assert study_main(args + ["--generations", "5", "--resume", "--replay-only"]) == 0
    replayed = (out / "evaluations.jsonl").read_text().splitlines()
    assert len(replayed) == len(after)
    three = json.loads((out / "study.json").read_text())
    assert three["families"]["shaping"]["generations"] == 2
    assert three["families"]["shaping"]["log_ended"] is True
    assert three["families"]["shaping"]["hypervolume"] == two["families"]["shaping"][
        "hypervolume"]
    assert "**no** (the log ends there: --replay-only)" in (out / "report.md").read_text()



def _regulator_fronts(path, q) -> Path:
    """A fronts.csv with one regulator design (the layout ``orchestrate study`` writes)."""
    from orchestrator.study.fronts import COLUMNS

    head = ["family"] + [f"{n} [{u}]" for n, u in COLUMNS] + [f"lqr.Q[{i}]" for i in
                                                                range(1, 9)]
    row = ["regulator", "0.05", "3.0"] + ["0.1"] * (len(COLUMNS) - 2) + [repr(v) for v in q]
    path.write_text(",".join(head) + "\n" + ",".join(row) + "\n")
    return path


def test_a_bad_warm_start_is_refused_before_anything_runs(tmp_path, capsys):
    scenario = str(tiny(tmp_path, families=("regulator",)))
    out = tmp_path / "o"
    bad = tmp_path / "bad.csv"
    bad.write_text("family,tip_peak [m],tip_settling_time [s]\nregulator,x,3\n")
    for source, message in ((tmp_path / "missing.csv", "missing.csv: cannot read it"),
                            (bad, "bad.csv:2: tip_peak [m]: expected a finite number")):
        assert study_main([scenario, "--out", str(out), "--workers", "0", "--warm-start",
                           str(source)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0] and err[0].startswith(
            "orchestrate study: --warm-start: ")
        assert not out.exists()


def test_a_kept_first_generation_that_does_not_fit_is_refused_on_resume(tmp_path, capsys):
    """The kept start (warm_start/) is the study's own file, not a --warm-start one: its
    refusal says so, and leaves it where it is."""
    scenario = str(tiny(tmp_path, families=("regulator",)))
    out = tmp_path / "o"
    kept = out / "warm_start" / "regulator_seed3.json"  # tiny() searches with seed 3
    kept.parent.mkdir(parents=True)
    kept.write_text('{"X": [[0.5]], "sources": []}')
    assert study_main([scenario, "--out", str(out), "--workers", "0", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        "orchestrate study: --resume: kept first generation ") and (
        "regulator_seed3.json: not the warm start of regulator" in err[0])
    assert kept.read_text() == '{"X": [[0.5]], "sources": []}'


@pytest.mark.slow
def test_a_warm_started_study_asks_for_the_files_designs_and_replays_them(tmp_path, capsys):
    """--warm-start: the file's regulator design is in the first generation, the start is
    kept beside the log, the report says so, and --resume without the file replays it."""
    scenario = str(tiny(tmp_path, families=("regulator",)))
    q = [80.0, 2e-3, 3e-3, 1e-3, 100.0, 1e-3, 5e-3, 1e-3]
    source = _regulator_fronts(tmp_path / "fronts.csv", q)
    out = tmp_path / "out"
    args = [scenario, "--out", str(out), "--workers", "0", "--no-progress"]
    assert study_main(args + ["--warm-start", str(source)]) == 0
    logged = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    wanted = {f"lqr.Q[{i + 1}]": v for i, v in enumerate(q)}
    assert any(r.get("design") == pytest.approx(wanted, rel=1e-12) for r in logged
               if set(r.get("design", {})) == set(wanted))
    assert (out / "warm_start" / "regulator_seed3.json").exists()
    summary = json.loads((out / "study.json").read_text())["families"]["regulator"]
    assert summary["warm_start"] == {"sources": [str(source)], "rows": 1, "outside_box": 0,
                                     "designs": 1}
    assert "First generation from earlier fronts" in (out / "report.md").read_text()
    assert study_main(args + ["--resume", "--replay-only"]) == 0  # the stored start
    again = json.loads((out / "study.json").read_text())["families"]["regulator"]
    assert again["hypervolume"] == summary["hypervolume"] and not again["log_ended"]
    other = _regulator_fronts(tmp_path / "other.csv", q)
    capsys.readouterr()
    assert study_main(args + ["--resume", "--warm-start", str(other)]) == 2
    assert "another --seed" in capsys.readouterr().err


@pytest.mark.slow
def test_a_family_started_from_an_earlier_front_asks_for_its_designs(tmp_path, capsys):
    """start_from: the free-form family's first generation holds the hyperbolic front's
    designs as the free-form laws through their ratios at the knots; the start is kept
    beside the log and replayed on --resume, and without its source it is refused."""
    import math

    path = tiny(tmp_path, families=("hyperbolic", "freeform_convex"))
    raw = json.loads(path.read_text())
    raw["study"]["families"]["freeform_convex"]["start_from"] = ["hyperbolic"]
    path.write_text(json.dumps(raw))
    out = tmp_path / "out"
    args = [str(path), "--out", str(out), "--workers", "0", "--no-progress"]
    assert study_main(args) == 0
    result = json.loads((out / "study.json").read_text())
    from orchestrator.study.warm import read_fronts

    hyperbolic = [r for r in read_fronts(out / "fronts.csv") if r["family"] == "hyperbolic"]
    started = result["families"]["freeform_convex"]["warm_start"]
    assert started["sources"] == ["front of hyperbolic (start_from)"]
    assert started["rows"] == len(hyperbolic) > 0
    assert started["designs"] == started["rows"] - started["outside_box"] > 0
    logged = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    knots = [[r["design"][f"drive.knot[{j}]"] for j in range(1, 5)] for r in logged
             if "drive.knot[1]" in r.get("design", {})]
    asked = 0
    for r in hyperbolic:
        c1, c2 = r["values"]["drive.c1"], r["values"]["drive.c2"]
        want = [c2 / (c1 + (j - 1) * math.pi / 6) for j in range(1, 5)]
        asked += any(k == pytest.approx(want, rel=1e-9) for k in knots)
    assert asked == started["designs"]
    assert (out / "warm_start" / "freeform_convex_seed3.json").exists()
    assert "`front of hyperbolic (start_from)`" in (out / "report.md").read_text()
    before = (out / "evaluations.jsonl").read_text()
    assert study_main(args + ["--resume", "--replay-only"]) == 0  # the stored start
    assert (out / "evaluations.jsonl").read_text() == before
    again = json.loads((out / "study.json").read_text())["families"]["freeform_convex"]
    assert again["hypervolume"] == result["families"]["freeform_convex"]["hypervolume"]
    capsys.readouterr()
    fresh = tmp_path / "fresh"
    assert study_main([str(path), "--out", str(fresh), "--workers", "0", "--families",
                       "freeform_convex"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "starts from the front of hyperbolic" in err[0]
    assert not fresh.exists()


@pytest.mark.slow
def test_a_family_searched_for_robust_settling_is_told_its_own_draws(tmp_path):
    """robust_settling: every nominally feasible design of the family is simulated again under
    its draws (seed 2, the search's master: the co-simulation here), NSGA-II is told the
    latest settling, and the report's draws (seed 1, the accurate master) are other plants."""
    from orchestrator.design.evaluation import make_task
    from orchestrator.design.optimizer import fmu_hashes
    from orchestrator.study.knees import knee_scenario
    from orchestrator.study.robustness import corner_points, draw_points, robustness_problem

    path = tiny(tmp_path, families=("hyperbolic",))
    raw = json.loads(path.read_text())
    fam = copy.deepcopy(raw["study"]["families"]["hyperbolic"])
    fam["robust_settling"] = {"draws": 2, "corners": [{"beam.EI": "low", "beam.rho": "high"}]}
    raw["study"]["families"]["hyperbolic_robust"] = fam
    raw["study"].setdefault("robustness", {})["corners"] = [{"beam.EI": "high"}]
    path.write_text(json.dumps(raw))
    out = tmp_path / "out"
    assert study_main([str(path), "--out", str(out), "--workers", "0", "--no-progress",
                       "--robustness", "2"]) == 0
    log = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    by_key = {r["key"]: r for r in log}
    result = json.loads((out / "study.json").read_text())
    entry = result["families"]["hyperbolic_robust"]
    spec = study_spec(parse_scenario(raw, path))
    robust = next(f for f in spec.families if f.name == "hyperbolic_robust")
    searched = [r for r in log if r["key"] in _accurate_keys(log, robust.problem)]
    feasible = [r for r in searched if r["feasible"]]
    assert feasible, "the tiny search found no feasible design: nothing was drawn"
    told = entry["robust_settling"]
    assert {k: told[k] for k in ("draws", "seed", "corners", "draws_run")} == {
        "draws": 2, "seed": 2, "corners": [{"beam.EI": "low", "beam.rho": "high"}],
        "draws_run": 3 * len(feasible)}  # 2 random draws and the corner, per design
    # told: a design settled by t in its draws settled by t nominally, so the told best at t
    # is never below the nominal search's best at t
    assert list(told["told_at"]) == [f"{t:g}" for t in spec.comparison]
    for t, peak in told["told_at"].items():
        settled = [r["terms"]["tip_peak"] for r in feasible
                   if r["terms"]["tip_settling_time"] <= float(t)]
        assert peak is None or (settled and peak >= min(settled))
    assert result["families"]["hyperbolic"].get("robust_settling") is None
    for rec in feasible:
        kr = knee_scenario(spec, robust, rec, out / "knees", accurate=False)
        problem = robustness_problem(spec, robust, kr, evaluation=raw["study"]["evaluation"])
        assert problem.evaluation.coupling.algorithm == "implicit"  # the search's master
        hashes = fmu_hashes(problem.evaluation)
        keys = [make_task(problem, problem.parameters(problem.design(x)), hashes)["key"]
                for x in draw_points(2, problem, 2)]
        assert all(k in by_key for k in keys)  # drawn and logged
        [corner] = corner_points(problem, told["corners"], spec.robustness["spread"])
        values = problem.design(corner)  # the softest beam, every other parameter nominal
        start = {v.name: v.start for v in problem.variables}
        assert values["beam.EI"] == pytest.approx(0.9 * start["beam.EI"], rel=1e-12)
        assert values["beam.rho"] == pytest.approx(1.1 * start["beam.rho"], rel=1e-12)
        assert all(values[n] == pytest.approx(start[n], rel=1e-12) for n in values
                   if n not in ("beam.EI", "beam.rho"))
        assert make_task(problem, problem.parameters(values), hashes)["key"] in by_key
        others = [make_task(problem, problem.parameters(problem.design(x)), hashes)["key"]
                  for x in draw_points(1, problem, 2)]
        assert not set(others) & set(keys)  # the report's seed draws other plants
    # the hypervolume as told is at most the nominal family's (the same first generation:
    # same seed and box; a told settling is never earlier, a told feasible design never more)
    hv = entry["hypervolume"][-1]["hypervolume"]
    assert 0.0 <= hv <= result["families"]["hyperbolic"]["hypervolume"][-1]["hypervolume"]
    report = (out / "report.md").read_text()
    assert "Searched for robust settling" in report
    # the report's draws: its 2 random draws, then the stiff beam (robustness.corners)
    assert result["robustness"] and all(r["draws"] == 3 for r in result["robustness"].values())
    assert "then the 1 corner plant beam.EI high" in report
    # the log moved to another directory and resumed by a renamed copy of the study file:
    # every evaluation is found (a draw's knee scenario names both), none is simulated again
    moved, renamed = tmp_path / "moved", tmp_path / "renamed_study.json"
    shutil.copytree(out, moved)
    renamed.write_text(path.read_text())
    before = (moved / "evaluations.jsonl").read_text()
    assert study_main([str(renamed), "--out", str(moved), "--workers", "0", "--no-progress",
                       "--robustness", "2", "--resume"]) == 0
    assert (moved / "evaluations.jsonl").read_text() == before
    assert json.loads((moved / "study.json").read_text())["robustness"] == result["robustness"]


def test_a_binding_bound_is_probed_past_it_and_the_probe_is_logged(tmp_path):
    """The regulator front of one design with Q[3] on its upper bound: probe_bounds simulates
    that design again (in this process) with Q[3] moved past the bound and nothing else, logs
    it, and judges it against the front; a replay of the log asks for nothing new."""
    from orchestrator.design.evaluation_log import EvaluationLog
    from orchestrator.design.optimizer import Evaluator
    from orchestrator.study.bounds import PROBE_STEP, probe_bounds

    spec = study_spec(parse_scenario(json.loads(tiny(tmp_path).read_text()), SHIPPED))
    fam = next(f for f in spec.families if f.name == "regulator")
    names = fam.problem.names
    i = names.index("lqr.Q[3]")
    x = list(fam.problem.x0())  # the seed's weights, but Q[3] on its upper bound
    x[i] = 1.0
    log = EvaluationLog.open(tmp_path / "evaluations.jsonl", resume=False)
    try:
        at_bound = Evaluator(fam.accurate, None, log).records([x])[0]
        assert at_bound["feasible"], at_bound["message"]
        fronts = {f.name: ([at_bound] if f is fam else []) for f in spec.families}
        found = probe_bounds(spec, fronts, None, log, progress=False)
        n = len(log.records)
    finally:
        log.close()
    entry = next(e for e in found["regulator"] if e["variable"] == "lqr.Q[3]")
    assert entry["bound"] == "upper" and entry["binding"]
    v = fam.problem.variables[i]
    assert entry["probed_value"] == pytest.approx(v.from_search(1.0 + PROBE_STEP))
    probe = entry["probe"]
    assert probe["tried"] == 1 and n == 2  # the design at the bound, and its probe
    logged = [json.loads(line) for line in (tmp_path / "evaluations.jsonl").read_text()
              .splitlines()][-1]
    assert logged["design"]["lqr.Q[3]"] == pytest.approx(entry["probed_value"])
    assert {k: val for k, val in logged["design"].items() if k != "lqr.Q[3]"} == pytest.approx(
        {k: val for k, val in at_bound["design"].items() if k != "lqr.Q[3]"})
    assert probe["feasible"] == int(bool(logged["feasible"]))
    assert probe["verdict"] in {"edge", "dominated", "between", "widen"}
    # a replay: every probe is in the log, so nothing is simulated and the verdict is the same
    log = EvaluationLog.open(tmp_path / "evaluations.jsonl", resume=True)
    try:
        again = probe_bounds(spec, fronts, None, log, progress=False, log_only=True)
    finally:
        log.close()
    assert next(e for e in again["regulator"] if e["variable"] == "lqr.Q[3]")["probe"] == probe


def test_a_report_stopped_in_its_probes_leaves_the_previous_reports_files(tmp_path,
                                                                          monkeypatch):
    """The fronts' files are written with report.md, not before the report's draws and
    probes: a stop there leaves the previous report's fronts.csv and plots beside its
    report.md (not new fronts beside an old report), and the resumed run writes them all.
    (study.json is the runs' clock as well, saved at every generation and at the stop.)"""
    import orchestrator.study.command as command

    scenario = tiny(tmp_path, families=("regulator",))
    out = tmp_path / "out"
    args = [str(scenario), "--out", str(out), "--workers", "0", "--no-progress"]
    assert study_main(args + ["--generations", "1"]) == 0
    files = ("fronts.csv", "fronts.png", "hypervolume.png", "report.md")
    before = {n: (out / n).stat().st_mtime_ns for n in files}

    def stopped(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(command, "probe_bounds", stopped)
    assert study_main(args + ["--generations", "2", "--resume"]) != 0
    assert {n: (out / n).stat().st_mtime_ns for n in files} == before
    monkeypatch.undo()
    assert study_main(args + ["--generations", "2", "--resume"]) == 0
    assert all((out / n).stat().st_mtime_ns > before[n] for n in files)
    result = json.loads((out / "study.json").read_text())
    assert result["families"]["regulator"]["generations"] == 2
    assert [r["complete"] for r in result["runs"]] == [True, False, True]


def test_restarts_search_each_family_from_the_next_seeds_and_pool_the_fronts(tmp_path):
    """search.restarts 2: a second NSGA-II from seed + 1 (a random first generation, its own
    rule), the same as a run with --seed 4 alone; the front pools both, the report gives each
    search's compared peaks against the pool; a resume with more restarts replays the first
    two and runs a third."""
    from orchestrator.study.search import compared_peaks, feasible_front

    scenario = tiny(tmp_path, families=("regulator",))
    out, alone = tmp_path / "out", tmp_path / "alone"
    base = [str(scenario), "--workers", "0", "--no-progress"]
    assert study_main(base + ["--out", str(alone), "--seed", "4"]) == 0
    assert study_main(base + ["--out", str(out), "--restarts", "2"]) == 0
    result = json.loads((out / "study.json").read_text())
    entry = result["families"]["regulator"]
    assert entry["seed"] == 3 and [r["seed"] for r in entry["restarts"]] == [4]
    second = entry["restarts"][0]
    other = json.loads((alone / "study.json").read_text())["families"]["regulator"]
    assert second["hypervolume"] == other["hypervolume"]  # seed 4, as a search of its own
    log = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    searched = [r for r in log if "controller.E_max" not in r["parameters"]]
    spec = study_spec(parse_scenario(json.loads(scenario.read_text()), SHIPPED))
    keys = _accurate_keys(log, next(f.accurate for f in spec.families
                                    if f.name == "regulator"))
    # the evaluations the search asked for (the accurate runs have other keys)
    pooled = [r for r in searched if r["key"] not in keys]
    assert entry["evaluations"] == len(pooled) > entry["hypervolume"][-1]["evaluations"]
    assert entry["pooled_compared"] == compared_peaks(feasible_front(pooled),
                                                      spec.comparison)
    report = (out / "report.md").read_text()
    assert "### Independent searches" in report
    assert "| regulator (seed 3) | 1 |" in report and "| regulator (seed 4) | 1 |" in report
    assert "| regulator | pooled |" in report
    assert "2 independent searches per family, seeds 3 to 4, pooled" in report
    n = len(log)
    assert study_main(base + ["--out", str(out), "--restarts", "3", "--resume"]) == 0
    again = json.loads((out / "study.json").read_text())["families"]["regulator"]
    assert [r["seed"] for r in again["restarts"]] == [4, 5]
    assert again["restarts"][0]["hypervolume"] == second["hypervolume"]
    assert len((out / "evaluations.jsonl").read_text().splitlines()) > n
