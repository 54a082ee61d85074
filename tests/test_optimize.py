"""The integrated-design optimiser: problem checks, evaluations, Dask, the log and --resume.

Budgets are small: each evaluation here is a co-simulation of 0.1 s (single beam, implicit
coupling at 1 ms, about 0.2 s of wall time).
"""

import copy
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.cosim.master import Master
from orchestrator.design.evaluation import evaluate as run_evaluation
from orchestrator.design.evaluation import make_task
from orchestrator.design.evaluation_log import EvaluationLog
from orchestrator.design.optimizer import Evaluator, fmu_hashes, optimize
from orchestrator.design.problem import design_problem
from orchestrator.fmu.slave import InstancePool
from orchestrator.scenario import ScenarioError, load_scenario, parse_scenario
from slewgear import paper
from tests.session_fmus import session_fmus

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "scenarios" / "single_beam_optimize.json"
T_K = 0.1
TRUE_GAINS = {"controller.G[1,1]": -0.8944, "controller.G[1,5]": -1.1315}  # Table 2b


def small_raw(tmp_path, **optimize_changes):
    """Table 3's problem cut down: 0.1 s evaluations, a 0.3 s report, gains G11 and G15."""
    raw = json.loads(SHIPPED.read_text())
    raw["experiment"]["stop"] = 0.3
    raw["output_dir"] = str(tmp_path / "out")
    opt = raw["optimize"]
    opt["variables"] = [
        {"name": "controller.G[1,1]", "lower": -2.0, "upper": -0.2, "start": -0.5},
        {"name": "controller.G[1,5]", "lower": -2.0, "upper": -0.2, "start": -1.6}]
    opt["objective"][0]["time"] = T_K
    opt["constraints"] = [{"type": "min_ratio", "drive": "drive", "minimum": 0.1},
                          {"type": "stable"}]
    opt["evaluation"] = {"step": 0.001, "coupling": {"algorithm": "implicit"}}
    opt["algorithm"] = {"method": "SLSQP", "options": {"maxiter": 40, "ftol": 1e-12}}
    opt.update(optimize_changes)
    return raw


def write(tmp_path, raw, name="problem.json"):
    path = tmp_path / name
    path.write_text(json.dumps(raw))
    return path


def problem_of(raw, built_fmus, tmp_path):
    return design_problem(parse_scenario(copy.deepcopy(raw), tmp_path / "p.json",
                                         resolve_fmu=built_fmus.__getitem__))


def states_at(problem, params, t):
    """theta and theta_dot of the evaluation scenario at t for the given parameters."""
    res = Master(problem.evaluation.with_parameters(params)).run()
    k = int(round((t - res.t[0]) / problem.evaluation.coupling.step))
    return res.data["beam.theta"][k], res.data["beam.theta_dot"][k]


@pytest.fixture
def fmu_env(built_fmus, monkeypatch):
    """Built-in model names resolve to the session's FMUs, in this process and children."""
    import orchestrator.fmu.build

    directory = Path(next(iter(built_fmus.values()))).parent
    monkeypatch.setenv("SLEWGEAR_FMU_DIR", str(directory))
    monkeypatch.setattr(orchestrator.fmu.build, "ensure_built",
                        session_fmus(built_fmus))
    return directory


def target_problem(tmp_path, built_fmus, t_k=T_K):
    """The 2-variable problem whose optimum is known: hit Table 2b's own theta(t_k) and
    theta_dot(t_k) from a different start.

    At t_k = 0.1 s both states depend almost only on the first command G11 * pi/2 (a long,
    flat valley); by 0.3 s the rate gain has shaped them and the optimum is well defined.
    """
    raw = small_raw(tmp_path)
    raw["optimize"]["objective"][0]["time"] = t_k
    p = problem_of(raw, built_fmus, tmp_path)
    th, thd = states_at(p, TRUE_GAINS, t_k)
    raw["optimize"]["objective"] = [{"type": "point", "time": t_k, "scale": 1e4, "terms": [
        {"signal": "beam.theta", "target": float(th), "weight": 1.0},
        {"signal": "beam.theta_dot", "target": float(thd), "weight": 1.0}]}]
    return raw


# -- the problem --------------------------------------------------------------------------------
def test_shipped_problems_load_with_table3_start(fmu_env):
    p = design_problem(load_scenario(SHIPPED))
    assert p.names[:2] == ["drive.c1", "drive.c2"] and len(p.names) == 10
    start = p.design(p.x0())
    assert start["drive.c1"] == 0.153083 and start["drive.c2"] == 1.81478
    assert start["controller.G[1,2]"] == pytest.approx(-19.0884)
    assert p.evaluation.stop == pytest.approx(0.6)  # t_k of Table 3
    assert p.constraint_names() == ["min_ratio:drive", "signal_bounds:controller.E.lower",
                                    "signal_bounds:controller.E.upper", "stable"]
    convex = design_problem(load_scenario(ROOT / "scenarios" / "single_beam_optimize_convex.json"))
    assert "convex:drive" in convex.constraint_names()
    two = design_problem(load_scenario(ROOT / "scenarios" / "two_beam_optimize.json"))
    assert len(two.names) == 28 and two.evaluation.stop == pytest.approx(0.64)


def test_table3_problem_from_its_start_improves_within_a_small_budget(fmu_env, tmp_path):
    """The shipped problem itself: Table 3's z0, the first gradient step lowers Eq 33 and
    keeps every constraint (the full run is in docs/reproduction.md)."""
    p = design_problem(load_scenario(SHIPPED))
    p = dataclasses.replace(p, max_evaluations=13)
    log = EvaluationLog.open(tmp_path / "e.jsonl", resume=False)
    try:
        result = optimize(p, Evaluator(p, None, log, None, p.max_evaluations))
    finally:
        log.close()
    assert result.start["feasible"] and result.start["objective"] > 100  # ours: 184.4
    assert result.best["objective"] < 0.95 * result.start["objective"]
    assert all(v >= 0 for v in result.best["constraints"].values())


def test_search_coordinates_are_normalised_and_exact_at_the_bounds(fmu_env, tmp_path,
                                                                   built_fmus):
    raw = small_raw(tmp_path)
    raw["optimize"]["variables"].append({"name": "drive.c2", "lower": 0.5, "upper": 50.0,
                                         "start": 5.0, "scale": "log"})
    p = problem_of(raw, built_fmus, tmp_path)
    assert p.bounds() == [(0.0, 1.0)] * 3
    x0 = p.x0()
    assert x0[2] == pytest.approx(0.5)  # log10(5) halfway between log10(0.5) and log10(50)
    d = p.design([0.0, 1.0, 1.0])
    assert d == {"controller.G[1,1]": -2.0, "controller.G[1,5]": -0.2, "drive.c2": 50.0}


def test_every_problem_of_the_optimize_section_is_listed_with_its_path(fmu_env, tmp_path,
                                                                       built_fmus):
    raw = small_raw(tmp_path)
    opt = raw["optimize"]
    opt["variables"] = [
        {"name": "drive.c9", "lower": 0, "upper": 1},                       # unknown
        {"name": "drive.c1", "lower": 0.3, "upper": 0.2},                    # order
        {"name": "drive.c2", "lower": 1, "upper": 2, "start": 3},            # start outside
        {"name": "drive.gear_law", "lower": 0, "upper": 1},                  # Integer
        {"name": "beam.theta", "lower": 0, "upper": 1},                      # an output
        {"name": "lqr.Q[1]", "lower": 1, "upper": 2},                        # no regulator
        {"name": "controller.G[1,2]", "lower": -1, "upper": 1, "start": 0.5, "scale": "log"}]
    opt["objective"] = [{"type": "point", "time": 0.1005, "terms": [
        {"signal": "beam.thetta", "weight": 1}]}]
    opt["constraints"] = [{"type": "min_ratio", "drive": "beam", "minimum": 0.1},
                          {"type": "signal_bounds", "signal": "controller.E"}]
    with pytest.raises(ScenarioError) as err:
        problem_of(raw, built_fmus, tmp_path)
    paths = [p.path for p in err.value.problems]
    text = str(err.value)
    assert paths == ["$.optimize.variables[0].name", "$.optimize.variables[1].upper",
                     "$.optimize.variables[2].start", "$.optimize.variables[3].name",
                     "$.optimize.variables[4].name", "$.optimize.variables[5].name",
                     "$.optimize.variables[6].lower", "$.optimize.objective[0].time",
                     "$.optimize.objective[0].terms[0].signal",
                     "$.optimize.constraints[0].drive", "$.optimize.constraints[1]"], text
    assert "c1, c2" in text  # the unknown variable's message lists the parameters
    assert "communication grid" in text and "did you mean 'theta'" in text


def test_schema_rejects_a_misspelt_field_with_a_hint(fmu_env, tmp_path, capsys):
    raw = small_raw(tmp_path)
    raw["optimize"]["objective"][0]["wieght"] = 2
    assert main(["optimize", str(write(tmp_path, raw)), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "$.optimize.objective[0].wieght" in err and "did you mean 'weight'" in err
    assert not (tmp_path / "o").exists()


def test_lqr_weights_parametrisation_gives_the_table2b_gain(fmu_env, tmp_path, built_fmus):
    raw = small_raw(tmp_path, regulator={
        "controller": "controller", "Q": np.diag(paper.TABLE2A_Q).tolist(),
        "R": np.diag(paper.TABLE2A_R).tolist()})
    raw["optimize"]["variables"] = [
        {"name": "lqr.Q[1]", "lower": 1.0, "upper": 1e4, "scale": "log"},
        {"name": "lqr.R[1]", "lower": 1.0, "upper": 1e4, "scale": "log"}]
    p = problem_of(raw, built_fmus, tmp_path)
    params = p.parameters(p.design(p.x0()))
    G = np.array([[params[f"controller.G[1,{k}]"] for k in range(1, 9)]])
    np.testing.assert_allclose(G, paper.TABLE2B_G, atol=paper.TABLE2B_TOL)
    heavier = p.parameters({"lqr.Q[1]": 800.0, "lqr.R[1]": 100.0})
    assert heavier["controller.G[1,1]"] < G[0, 0]  # more angle weight, stiffer angle gain


# -- one evaluation -----------------------------------------------------------------------------
def test_point_objective_is_the_seed_cost_of_table3(fmu_env):
    from orchestrator.design.evaluation import objective_terms
    from slewgear.objectives import seed_cost_single

    p = design_problem(load_scenario(SHIPPED))
    e_k = [0.18159, 0.050333, -0.0004777, -0.0000778, 0.53284, -0.01669, -0.00444, 0.00049]
    names = ["beam.theta", "beam.q[1]", "beam.q[2]", "beam.q[3]", "beam.theta_dot"]
    values = dict(zip(names, e_k[:5], strict=True))
    t = np.array([0.0, 0.6])
    data = {k: np.array([0.0, v]) for k, v in values.items()}
    terms = objective_terms(t, data, p.objective)
    assert terms["eq33"] == pytest.approx(seed_cost_single(e_k))
    assert terms["eq33"] == pytest.approx(42.6998, abs=1e-3)


def test_trajectory_objectives_and_constraints_on_a_known_signal():
    from orchestrator.design.evaluation import constraint_values, objective_terms

    t = np.linspace(0.0, 2.0, 2001)
    theta = (np.pi / 2) * (1 - np.exp(-3 * t))
    q = 0.1 * np.exp(-t) * np.sin(20 * t)
    data = {"b.theta": theta, "b.q[1]": q, "c.E": np.cos(t)}
    terms = objective_terms(t, data, [
        {"type": "modal_ise", "name": "ise", "signals": ["b.q[1]"]},
        {"type": "peak", "name": "peak", "signal": "b.q[1]"},
        {"type": "settling_time", "name": "ts", "signal": "b.theta", "target": np.pi / 2,
         "band": 0.02}])
    # int_0^2 0.01 e^-2t sin^2(20 t) dt = 0.005 (int e^-2t dt - int e^-2t cos(40 t) dt)
    cos_part = (np.exp(-4) * (-2 * np.cos(80) + 40 * np.sin(80)) + 2) / 1604
    exact_ise = 0.005 * ((1 - np.exp(-4)) / 2 - cos_part)
    assert terms["ise"] == pytest.approx(exact_ise, rel=1e-4)  # trapezoidal, 1 ms grid
    assert terms["peak"] == pytest.approx(np.max(np.abs(q)))
    assert terms["ts"] == pytest.approx(np.log(50) / 3, abs=2e-3)  # e^-3t = 0.02
    cons = constraint_values(t, data, [
        {"type": "final_angle", "name": "fa", "signal": "b.theta", "target": np.pi / 2,
         "tolerance": 0.01},
        {"type": "signal_bounds", "name": "E", "signal": "c.E", "lower": -0.5, "upper": 1.0}])
    assert cons["fa"] == pytest.approx(0.01 - (np.pi / 2) * np.exp(-6))
    assert cons["E.lower"] == pytest.approx(np.cos(2.0) + 0.5)
    assert cons["E.upper"] == pytest.approx(0.0)


def test_bad_designs_are_records_never_crashes(fmu_env, tmp_path, built_fmus):
    raw = small_raw(tmp_path)
    p = problem_of(raw, built_fmus, tmp_path)
    h = fmu_hashes(p.evaluation)
    ok = run_evaluation(make_task(p, dict(TRUE_GAINS), h))
    assert ok["status"] == "ok" and ok["feasible"] and np.isfinite(ok["objective"])
    # a positive angle gain: the linearised loop is unstable -> infeasible, still simulated
    unstable = run_evaluation(make_task(p, {"controller.G[1,1]": 0.5}, h))
    assert unstable["status"] == "infeasible" and unstable["constraints"]["stable"] < 0
    assert "stable" in unstable["message"]
    # a gear the drive refuses (N_g < min_ratio): infeasible without simulating
    refused = run_evaluation(make_task(p, {"drive.c2": 0.01}, h))
    assert refused["status"] == "infeasible" and refused["objective"] is None
    assert "min_ratio" in refused["message"]
    # explicit coupling far above its stability limit (stiff gains of Table 3's start, whose
    # fastest pole is beyond 2/H): the run blows up -> diverged
    raw["optimize"]["evaluation"] = {"step": 0.002, "coupling": {"algorithm": "gauss-seidel"}}
    raw["optimize"]["objective"][0]["time"] = 0.3
    p2 = problem_of(raw, built_fmus, tmp_path)
    table3 = [-0.8944, -19.0884, -160.9831, -449.1275, -1.5449, -4.7363, 0.2093, 0.5421]
    stiff = {f"controller.G[1,{k}]": g for k, g in enumerate(table3, start=1)}
    div = run_evaluation(make_task(p2, stiff, fmu_hashes(p2.evaluation)))
    assert div["status"] == "diverged" and not div["feasible"] and div["objective"] is None
    assert "beam." in div["message"]  # names the signal that blew up (master's or ours)


def test_instance_pool_resets_instead_of_reinstantiating(fmu_env, tmp_path, built_fmus):
    p = problem_of(small_raw(tmp_path), built_fmus, tmp_path)
    pool = InstancePool()
    runs = [Master(p.evaluation.with_parameters(d), pool=pool).run()
            for d in (TRUE_GAINS, {"controller.G[1,1]": -0.5}, TRUE_GAINS)]
    fresh = Master(p.evaluation.with_parameters(TRUE_GAINS)).run()
    assert pool.instantiated == 3 and pool.reused == 6
    assert all(r.complete for r in runs)
    np.testing.assert_array_equal(runs[2].data["beam.theta"], fresh.data["beam.theta"])
    assert not np.array_equal(runs[1].data["beam.theta"], runs[0].data["beam.theta"])
    pool.close()


# -- the loop --------------------------------------------------------------------------------
@pytest.mark.slow
def test_two_variable_problem_converges_on_a_two_worker_dask_cluster(fmu_env, tmp_path,
                                                                     built_fmus):
    from orchestrator.design.optimizer import start_client

    raw = target_problem(tmp_path, built_fmus, t_k=0.3)
    raw["optimize"]["algorithm"]["fd_step"] = 1e-4
    p = problem_of(raw, built_fmus, tmp_path)
    log = EvaluationLog.open(tmp_path / "evaluations.jsonl", resume=False)
    client = start_client(workers=2)
    try:
        assert len(client.scheduler_info()["workers"]) == 2
        result = optimize(p, Evaluator(p, client, log, None, 120))
    finally:
        cluster = client.cluster
        client.close()
        cluster.close()
        log.close()
    assert result.success, result.message
    found = result.best["design"]
    assert found["controller.G[1,1]"] == pytest.approx(TRUE_GAINS["controller.G[1,1]"],
                                                       abs=1e-3)
    assert found["controller.G[1,5]"] == pytest.approx(TRUE_GAINS["controller.G[1,5]"],
                                                       abs=1e-3)
    assert result.best["objective"] < 1e-6 * result.start["objective"]
    lines = (tmp_path / "evaluations.jsonl").read_text().splitlines()
    recs = [json.loads(x) for x in lines]
    assert len(recs) == result.new and [r["id"] for r in recs] == list(range(len(recs)))
    workers = {r["worker"] for r in recs}
    assert len(workers) == 2  # both workers did evaluations
    for w in workers:  # each worker instantiated the 3 FMUs once and reset them afterwards
        last = [r for r in recs if r["worker"] == w][-1]
        assert last["fmi"]["instantiated"] == 3 and last["fmi"]["reused"] > 0


def test_cli_uses_an_existing_scheduler(fmu_env, tmp_path, built_fmus):
    import logging

    from distributed import LocalCluster

    raw = target_problem(tmp_path, built_fmus)
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=logging.ERROR)
    try:
        out = tmp_path / "o"
        code = main(["optimize", str(write(tmp_path, raw)), "--out", str(out), "--scheduler",
                     cluster.scheduler_address, "--max-evaluations", "4", "--no-report",
                     "--no-progress"])
        assert code == 0
        recs = [json.loads(x) for x in (out / "evaluations.jsonl").read_text().splitlines()]
        assert len(recs) == 4 and all(r["worker"].split(":")[1] != str(os.getpid())
                                      for r in recs)
        summary = json.loads((out / "result.json").read_text())
        assert summary["status"] == "budget" and summary["workers"] == 1
        assert len(cluster.scheduler_info["workers"]) == 1  # the CLI left the cluster alone
    finally:
        cluster.close()


def test_an_unreachable_scheduler_is_a_clear_error_and_leaves_nothing(fmu_env, tmp_path,
                                                                     monkeypatch, capsys):
    import orchestrator.design.optimizer

    def refuse(scheduler=None, workers=None):
        raise OSError(f"Timed out trying to connect to {scheduler}")

    monkeypatch.setattr(orchestrator.design.optimizer, "start_client", refuse)
    out = tmp_path / "o"
    code = main(["optimize", str(write(tmp_path, small_raw(tmp_path))), "--out", str(out),
                 "--scheduler", "tcp://127.0.0.1:9"])
    assert code == 2 and not out.exists()
    assert "--scheduler tcp://127.0.0.1:9: cannot connect" in capsys.readouterr().err


def test_differential_evolution_runs_in_vectorised_batches(fmu_env, tmp_path, built_fmus):
    raw = target_problem(tmp_path, built_fmus)
    raw["optimize"]["algorithm"] = {"method": "differential_evolution", "seed": 3,
                                    "options": {"maxiter": 2, "popsize": 3}}
    p = problem_of(raw, built_fmus, tmp_path)
    log = EvaluationLog.open(tmp_path / "e.jsonl", resume=False)
    result = optimize(p, Evaluator(p, None, log, None, None))
    log.close()
    assert result.best is not None and result.best["feasible"]
    assert result.best["objective"] <= result.start["objective"]
    assert result.new == len(log.records) >= 6  # population of 3 x 2 variables, and more


def test_trust_constr_runs_within_its_budget(fmu_env, tmp_path, built_fmus):
    raw = target_problem(tmp_path, built_fmus)
    raw["optimize"]["algorithm"] = {"method": "trust-constr", "max_evaluations": 15}
    p = problem_of(raw, built_fmus, tmp_path)
    log = EvaluationLog.open(tmp_path / "e.jsonl", resume=False)
    result = optimize(p, Evaluator(p, None, log, None, p.max_evaluations))
    log.close()
    assert result.status == "budget" and result.evaluations == 15 == len(log.records)
    assert result.best["objective"] < result.start["objective"]


def test_a_worker_that_sees_another_fmu_stops_the_run(fmu_env, tmp_path, built_fmus):
    from orchestrator.errors import EvaluationError

    p = problem_of(small_raw(tmp_path), built_fmus, tmp_path)
    hashes = dict(fmu_hashes(p.evaluation), beam="0" * 64)
    with pytest.raises(EvaluationError, match="instance 'beam'.*environment fault"):
        run_evaluation(make_task(p, dict(TRUE_GAINS), hashes))


def test_cache_and_resume_never_simulate_a_design_twice(fmu_env, tmp_path, built_fmus,
                                                        capsys):
    raw = target_problem(tmp_path, built_fmus)
    raw["optimize"]["algorithm"]["options"] = {"maxiter": 4}
    path = write(tmp_path, raw)
    out = tmp_path / "run"
    args = ["optimize", str(path), "--out", str(out), "--workers", "0", "--no-progress"]
    assert main(args) == 0
    lines = (out / "evaluations.jsonl").read_text().splitlines()
    first = json.loads((out / "result.json").read_text())
    assert first["simulated"] == len(lines) and first["cached"] == 0
    # the same design asked twice in one batch is simulated once
    p = problem_of(raw, built_fmus, tmp_path)
    log = EvaluationLog.open(tmp_path / "x.jsonl", resume=False)
    ev = Evaluator(p, None, log, None, None)
    recs = ev.records([p.x0(), p.x0()])
    assert recs[0] is recs[1] and ev.new == 1
    log.close()
    # without --resume an existing log is refused, and untouched
    assert main(args) == 2
    assert "--resume" in capsys.readouterr().err
    assert (out / "evaluations.jsonl").read_text().splitlines() == lines
    # with --resume the whole optimisation replays from the cache
    assert main(args + ["--resume"]) == 0
    again = json.loads((out / "result.json").read_text())
    assert again["simulated"] == 0 and again["cached"] == first["evaluations"]
    assert (out / "evaluations.jsonl").read_text().splitlines() == lines
    assert again["best"]["design"] == first["best"]["design"]
    # the optimised scenario runs as it is
    sc = json.loads((out / "optimized.json").read_text())
    assert "optimize" not in sc and sc["instances"]["controller"]["parameters"]
    assert main(["run", str(out / "optimized.json"), "--out", str(tmp_path / "r")]) == 0
    report = (out / "report.md").read_text()
    assert "## Design variables" in report and "optimized" in report
    assert (out / "history.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "fig6_slew.png").read_bytes()[:4] == b"\x89PNG"


def test_the_key_leaves_out_names_and_paths_and_a_log_keyed_with_them_is_found(
        fmu_env, tmp_path, built_fmus):
    """The cache key does not change with the scenario's name, description or output
    directory (a moved log, a renamed study file), but does with the physics; a record logged
    under the key that held them (``legacy_key``) is still found, and a new one is logged
    under the key."""
    raw = small_raw(tmp_path)
    p = problem_of(raw, built_fmus, tmp_path)
    h = fmu_hashes(p.evaluation)
    x0 = p.x0()
    task = make_task(p, p.parameters(p.design(x0)), h)
    moved = dict(copy.deepcopy(raw), name="renamed", description="another text",
                 output_dir=str(tmp_path / "elsewhere"))
    again = make_task(problem_of(moved, built_fmus, tmp_path), p.parameters(p.design(x0)), h)
    assert again["key"] == task["key"]
    assert len({task["key"], task["legacy_key"], again["legacy_key"]}) == 3
    stiffer = copy.deepcopy(raw)
    stiffer["instances"]["beam"].setdefault("parameters", {})["EI"] = 1.5
    assert make_task(problem_of(stiffer, built_fmus, tmp_path), p.parameters(p.design(x0)),
                     h)["key"] != task["key"]
    rec = run_evaluation(task)
    log = EvaluationLog.open(tmp_path / "e.jsonl", resume=False)
    log.append({**rec, "key": task["legacy_key"]})  # as an earlier version logged it
    try:
        [found] = Evaluator(p, None, log, log_only=True).records([x0])  # not re-simulated
        assert found["key"] == task["legacy_key"] and found["objective"] == rec["objective"]
        other = np.asarray(x0) * 0.9
        ev = Evaluator(p, None, log)
        [new] = ev.records([other])
        assert ev.new == 1 and new["key"] == make_task(p, p.parameters(p.design(other)),
                                                       h)["key"]
        assert [r["key"] for r in log.records] == [task["legacy_key"], new["key"]]
    finally:
        log.close()


def test_log_is_locked_and_a_torn_last_line_is_dropped(tmp_path):
    from orchestrator.errors import LogError

    path = tmp_path / "e.jsonl"
    log = EvaluationLog.open(path, resume=False)
    log.append({"key": "a", "objective": 1.0, "constraints": {"c": float("nan")}})
    with pytest.raises(LogError, match="another 'orchestrate optimize'"):
        EvaluationLog.open(path, resume=True)
    log.close()
    with open(path, "a") as f:
        f.write('{"key": "b", "objec')
    again = EvaluationLog.open(path, resume=True)
    assert [r["key"] for r in again.records] == ["a"] and np.isnan(
        again.records[0]["constraints"]["c"])
    again.append({"key": "c", "objective": None, "constraints": {}})
    again.close()
    assert [json.loads(x)["key"] for x in path.read_text().splitlines()] == ["a", "c"]


def test_resume_refuses_the_log_of_another_problem(fmu_env, tmp_path, built_fmus, capsys):
    raw = target_problem(tmp_path, built_fmus)
    raw["optimize"]["algorithm"]["max_evaluations"] = 2
    out = tmp_path / "run"
    args = ["optimize", "--out", str(out), "--workers", "0", "--no-progress", "--no-report"]
    main(args + [str(write(tmp_path, raw))])
    capsys.readouterr()
    # the same problem under another name, description and output directory is this log's
    renamed = dict(copy.deepcopy(raw), name="renamed", description="another text",
                   output_dir=str(tmp_path / "elsewhere"))
    assert main(args + [str(write(tmp_path, renamed, "renamed.json")), "--resume"]) == 0
    raw["optimize"]["variables"][0]["upper"] = -0.3
    assert main(args + [str(write(tmp_path, raw, "other.json")), "--resume"]) == 2
    assert "another problem" in capsys.readouterr().err


def test_sigterm_stops_cleanly_with_exit_143(fmu_env, tmp_path):
    raw = small_raw(tmp_path)
    raw["optimize"]["algorithm"]["options"] = {"maxiter": 200}
    path = write(tmp_path, raw)
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator", "optimize", str(path),
                             "--workers", "0", "--no-progress", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    log = out / "evaluations.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (log.exists() and log.read_bytes().count(b"\n")):
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err  # 128 + SIGTERM, as orchestrate run
    assert "--resume" in err and "Traceback" not in err
    assert all(x.endswith("}") for x in log.read_text().splitlines())


def test_sigkill_then_resume_keeps_every_completed_evaluation_exactly_once(fmu_env, tmp_path,
                                                                           built_fmus):
    raw = target_problem(tmp_path, built_fmus)
    raw["optimize"]["algorithm"] = {"method": "SLSQP", "options": {"maxiter": 6}}
    path = write(tmp_path, raw)
    ref_out, out = tmp_path / "uninterrupted", tmp_path / "killed"
    base = [sys.executable, "-m", "orchestrator", "optimize", str(path), "--workers", "0",
            "--no-progress", "--no-report"]
    env = dict(os.environ)
    subprocess.run(base + ["--out", str(ref_out)], check=True, env=env, capture_output=True,
                   timeout=300)
    reference = [json.loads(x)["key"] for x in
                 (ref_out / "evaluations.jsonl").read_text().splitlines()]
    assert len(reference) >= 10
    proc = subprocess.Popen(base + ["--out", str(out)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    log = out / "evaluations.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if log.exists() and log.read_bytes().count(b"\n") >= 5:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = [json.loads(x)["key"] for x in log.read_text().splitlines() if x.endswith("}")]
    assert 5 <= len(before) < len(reference)
    with open(log, "ab") as f:  # as if the kill had cut a line in half
        f.write(b'{"key": "half-writ')
    done = subprocess.run(base + ["--out", str(out), "--resume"], env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    after = [json.loads(x) for x in log.read_text().splitlines()]
    keys = [r["key"] for r in after]
    assert keys[:len(before)] == before  # nothing completed was lost
    assert len(keys) == len(set(keys))  # nothing was done twice
    assert sorted(keys) == sorted(reference)  # and the run is the uninterrupted one
    assert [r["id"] for r in after] == list(range(len(after)))
    summary = json.loads((out / "result.json").read_text())
    assert summary["cached"] == len(before)
    assert summary["best"]["design"] == json.loads(
        (ref_out / "result.json").read_text())["best"]["design"]
