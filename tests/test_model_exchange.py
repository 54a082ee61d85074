"""The model-exchange master (``coupling.algorithm: "model-exchange"``) on the FMI 3.0 FMUs."""

import json
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cosim.comparison import compare, reference_for
from orchestrator.cosim.model_exchange import ModelExchangeMaster, column_groups
from orchestrator.errors import CoSimulationError
from orchestrator.scenario import ScenarioError, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def fmu_dir(built_fmus):
    """The session's FMU directory, with the FMI 3.0 FMUs built into its ``fmi3/`` (once)."""
    from orchestrator.fmu.build3 import FMUS3, ensure_built3

    root = next(iter(built_fmus.values())).parent
    for spec in FMUS3:
        ensure_built3(spec.model, root / "fmi3")
    return root


@pytest.fixture
def fmus_env(fmu_dir, monkeypatch):
    monkeypatch.setenv("SLEWGEAR_FMU_DIR", str(fmu_dir))
    return fmu_dir


def _me_copy(tmp_path, name, **experiment):
    raw = json.loads((ROOT / "scenarios" / f"{name}.json").read_text())
    raw["coupling"] = {"algorithm": "model-exchange"}
    raw["experiment"].update(experiment)
    raw["output_dir"] = str(tmp_path / "out")
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(raw))
    return path


SHIPPED_SIX = ["single_beam_circular", "single_beam_general", "single_beam_optimal",
               "two_beam_circular", "two_beam_general", "two_beam_optimal"]


@pytest.mark.parametrize("name", SHIPPED_SIX)
def test_model_exchange_agrees_with_the_monolithic_reference(fmus_env, tmp_path, name):
    # the full 8 s slew of each shipped seed scenario, every recorded signal, at its own 1 ms
    # output grid (issue #18's evidence)
    sc = load_scenario(_me_copy(tmp_path, name, step=1e-3))
    result = ModelExchangeMaster(sc).run()
    assert result.complete, result.message
    assert result.stats["rhs_evaluations"] > 0 and result.t[-1] == pytest.approx(sc.stop)
    # the reference at rtol 1e-7 is within ~1e-6 of a peak of its rtol-1e-9 self: 1,000 times
    # below the bound, at a third of the cost
    ref = reference_for(sc, rtol=1e-7, atol=1e-9)
    table = compare(result.t, result.data, ref.t, ref.data)
    assert set(table) == set(sc.outputs)
    worst = {k: v["max_error_rel_peak"] for k, v in table.items()
             if v["max_error_rel_peak"] > 1e-3}
    assert not worst  # 0.1 % of each signal's peak (issue #18)


def test_a_pass_reads_each_fmu_once_and_states_from_the_state_vector(fmus_env, tmp_path):
    """The seed loop: no get from the beam (its outputs are states), one get and one set for
    the controller and the drive, the beam's torque and inertia set once."""
    sc = load_scenario(_me_copy(tmp_path, "single_beam_circular"))
    master = ModelExchangeMaster(sc)
    master._initialize()
    try:
        from_states, to_links, ops = master._waves_plan
        calls = [(kind, batch.inst.name, batch.n) for kind, batch in ops]
        x = master.instances[0].states() + 0.01  # the beam's states, moved
        master._put_states(0.25, x)
        by_ref = dict(zip((link.ref_dst for link in master.links), master._link_values,
                          strict=True))
    finally:
        master._release()
    assert calls == [("set", "controller", 8), ("get", "controller", 1), ("set", "drive", 3),
                     ("get", "drive", 2), ("set", "beam", 2)]
    assert to_links.size == 10  # 8 states to the controller, theta and theta_dot to the drive
    # the values passed on are the states just set, in the beam's state order
    assert by_ref["controller.theta"] == x[0] and by_ref["drive.theta_dot"] == x[4]
    assert by_ref["controller.q_dot[3]"] == x[7]


def test_orchestrate_run_writes_the_usual_results(fmus_env, tmp_path):
    from orchestrator.cosim.results import check_results, read_csv
    from orchestrator.cosim.subcommands import run_main

    path = _me_copy(tmp_path, "single_beam_circular", stop=0.5)
    assert run_main([str(path), "--no-plot"]) == 0
    out = tmp_path / "out"
    assert check_results(out) == ""
    meta = json.loads((out / "results.json").read_text())
    assert meta["master"]["algorithm"] == "model-exchange"
    assert meta["stats"]["method"] == "LSODA"
    assert all(Path(f["fmu"]).parent.name == "fmi3" for f in meta["fmus"].values())
    t, data = read_csv(out / "results.csv")
    assert t.size == 501 and "beam.theta" in data and np.all(np.isfinite(data["beam.theta"]))


def test_a_file_fmu_is_refused_for_model_exchange(fmus_env, tmp_path):
    path = _me_copy(tmp_path, "single_beam_circular")
    raw = json.loads(path.read_text())
    raw["instances"]["beam"]["fmu"] = str(fmus_env / "FlexBeam.fmu")
    with pytest.raises(ScenarioError, match=r"instances\.beam\.fmu.*built-in model"):
        parse_scenario(raw, path)


def test_bad_model_exchange_settings_name_the_field(fmus_env, tmp_path):
    path = _me_copy(tmp_path, "single_beam_circular")
    raw = json.loads(path.read_text())
    raw["coupling"]["model_exchange"] = {"method": "RK45"}
    with pytest.raises(ScenarioError, match=r"coupling\.model_exchange\.method"):
        parse_scenario(raw, path)


def test_an_algebraic_loop_is_refused(fmus_env, tmp_path):
    path = _me_copy(tmp_path, "single_beam_circular")
    raw = json.loads(path.read_text())
    # the drive's torque (depends on E) into the controller, whose E feeds the drive
    raw["connections"] = [c for c in raw["connections"] if c[1] != "controller.theta"]
    raw["connections"].append(["drive.tau", "controller.theta"])
    sc = parse_scenario(raw, path)
    with pytest.raises(CoSimulationError, match="algebraic loop"):
        ModelExchangeMaster(sc)


def test_jacobian_pattern_follows_the_declared_dependencies(fmus_env, tmp_path):
    sc = load_scenario(_me_copy(tmp_path, "single_beam_circular"))
    master = ModelExchangeMaster(sc)
    master._initialize()
    try:
        pattern = master.sparsity()
    finally:
        master._release()
    # x = [theta, q1..q3, theta_dot, q_dot1..3]: der(xi) = xi_dot, and the accelerations
    # depend on every state through the regulator's command
    assert np.array_equal(pattern[:4], np.hstack([np.zeros((4, 4)), np.eye(4)]).astype(bool))
    assert pattern[4:].all()
    assert column_groups(pattern) == 8  # no two columns share no row: FD costs 8 evaluations
    assert column_groups(np.eye(5, dtype=bool)) == 1


def test_the_master_is_chosen_by_the_algorithm(fmus_env, tmp_path):
    from orchestrator.cosim.master import Master
    from orchestrator.cosim.model_exchange import make_master

    sc = load_scenario(_me_copy(tmp_path, "single_beam_circular"))
    assert isinstance(make_master(sc), ModelExchangeMaster)
    co = load_scenario(ROOT / "scenarios" / "single_beam_circular.json")
    assert isinstance(make_master(co), Master)
