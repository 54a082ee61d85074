"""Scenario files: schema, loader, semantic checks against the FMUs' model descriptions."""

import copy
import json
import re
import zipfile
from pathlib import Path

import pytest
from jsonschema import Draft202012Validator

from orchestrator.scenario import (
    DEFAULT_IMPLICIT,
    DEFAULT_INIT_SWEEPS,
    DEFAULT_START,
    Connection,
    Problem,
    ScenarioError,
    load_scenario,
    load_schema,
    parse_scenario,
)
from slewgear.components import COMPONENTS
from tests.session_fmus import session_fmus

ROOT = Path(__file__).resolve().parents[1]

STATE = ["theta", "q[1]", "q[2]", "q[3]", "theta_dot", "q_dot[1]", "q_dot[2]", "q_dot[3]"]

# Index of each connection in BASE (docs/fmus.md wiring of the single beam)
C_E, C_THETA, C_THETA_DOT, C_TAU, C_J = 8, 9, 10, 11, 12

BASE = {
    "name": "single_beam_circular",
    "description": "test scenario",
    "instances": {
        "beam": {"fmu": "FlexBeam", "parameters": {"n_modes": 3}},
        "controller": {"fmu": "Controller", "parameters": {"G[1,1]": -0.8944}},
        "drive": {"fmu": "MotorGear", "parameters": {"Kb": 0, "Im": 0, "gear_law": 0}},
    },
    "connections": [
        *[[f"beam.{s}", f"controller.{s}"] for s in STATE],
        ["controller.E", "drive.E"],
        ["beam.theta", "drive.theta"],
        ["beam.theta_dot", "drive.theta_dot"],
        ["drive.tau", "beam.tau"],
        {"from": "drive.J_reflected", "to": "beam.J_drive"},
    ],
    "experiment": {"start": 0.0, "stop": 8.0, "step": 1e-4},
    "coupling": {"algorithm": "gauss-seidel", "init_sweeps": 10,
                 "implicit": {"max_iterations": 20, "tolerance": 1e-9, "method": "newton",
                              "reuse_jacobian": True},
                 "adaptive": None},
    "outputs": ["beam.theta", "beam.q[1]", "drive.tau"],
    "output_dir": "out/single_beam_circular",
    "cases": {"circular": {"drive.gear_law": 0},
              "general": {"drive.gear_law": 1, "drive.c1": 0.153083}},
    "reference": {"structure": "single", "beam": "beam", "drives": ["drive"],
                  "controller": "controller"},
    "optimize": None,
}

COUNTER_XML = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Counter"
  guid="{8c4e810f-3df3-4a00-8276-176fa3c9f000}" variableNamingConvention="structured"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="Counter"/>
  <ModelVariables>
    <ScalarVariable name="count" valueReference="0" causality="output" variability="discrete"
      initial="exact"><Integer start="0"/></ScalarVariable>
    <ScalarVariable name="enable" valueReference="1" causality="input" variability="discrete">
      <Boolean start="false"/></ScalarVariable>
    <ScalarVariable name="limit" valueReference="2" causality="parameter" variability="fixed"
      initial="exact"><Integer start="3" min="0" max="10"/></ScalarVariable>
    <ScalarVariable name="pi" valueReference="3" causality="local" variability="constant"
      initial="exact"><Real start="3.14"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="1"/></Outputs></ModelStructure>
</fmiModelDescription>
"""


@pytest.fixture(scope="module")
def resolver(built_fmus):
    return lambda model: built_fmus[model]


def base():
    return copy.deepcopy(BASE)


def write(tmp_path, data, name="scenario.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data, indent=2))
    return path


def add_counter(d, tmp):
    """A hand-written FMU (model description only) with Integer, Boolean, constant variables."""
    with zipfile.ZipFile(tmp / "Counter.fmu", "w") as z:
        z.writestr("modelDescription.xml", COUNTER_XML)
    d["instances"]["counter"] = {"fmu": "Counter.fmu"}
    return d


def problems_of(path, resolver):
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, resolve_fmu=resolver)
    return info.value


# ---------------------------------------------------------------------------------------------
# Mutations of BASE, each ONE mistake: (mutate(d, tmp) -> dict or JSON text, path, expected)

def _set(*keys, value):
    def mutate(d, tmp):
        node = d
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
        return d
    return mutate


def _do(fn):
    def mutate(d, tmp):
        fn(d, tmp)
        return d
    return mutate


def _syntax(d, tmp):
    text = json.dumps(d, indent=2)
    return text.replace('"description": "test scenario",', '"description": "test scenario"')


def _cut_short(d, tmp):
    """The file ends (with a newline) inside the top-level object: the error lies past the
    last line."""
    return json.dumps(d, indent=2).splitlines()[0] + ' "name": "x"\n'


def _cut_in_a_string(d, tmp):
    text = json.dumps(d, indent=2)
    return text[:text.index('"outputs"') + 5]  # a file cut short inside a key


def _duplicate(d, tmp):
    text = json.dumps(d, indent=2)
    return text.replace('"instances": {', '"instances": {"beam": {"fmu": "FlexBeam"},', 1)


def _garbage_fmu(d, tmp):
    (tmp / "garbage.fmu").write_bytes(b"not a zip file")
    d["instances"]["beam"]["fmu"] = "garbage.fmu"


def _file_as_output_dir(d, tmp):
    (tmp / "taken").write_text("")
    d["output_dir"] = str(tmp / "taken")


def _second_drive(d, tmp):
    d["instances"]["drive2"] = {"fmu": "MotorGear"}
    d["reference"]["drives"] = ["drive", "drive2"]


def _type_mismatch(d, tmp):
    add_counter(d, tmp)
    d["connections"][C_J] = ["counter.count", "beam.J_drive"]


def _counter_param(name, value):
    def mutate(d, tmp):
        add_counter(d, tmp)
        d["instances"]["counter"]["parameters"] = {name: value}
    return _do(mutate)


BAD = [
    pytest.param(_syntax, "$", r"invalid JSON at line \d+, column \d+: expected ',' delimiter",
                 id="json-syntax"),
    pytest.param(_cut_short, "$", r"invalid JSON at line 2, column 1: expected ',' delimiter "
                 r"but found the end of the file", id="json-cut-short"),
    pytest.param(_cut_in_a_string, "$", r"invalid JSON at line \d+, column \d+: expected "
                 r"the string that starts here to end with a double quote on its line but "
                 r"found '\"outp'",
                 id="json-open-string"),
    pytest.param(_duplicate, "$.instances.beam", "duplicate key 'beam'", id="duplicate-key"),
    pytest.param(_set("experiment", "step", value=float("nan")), "$.experiment.step",
                 "expected a finite number but found NaN", id="nan-number"),
    pytest.param(lambda d, tmp: "[1, 2]", "$", "expected a JSON object", id="not-an-object"),
    pytest.param(_do(lambda d, tmp: d["experiment"].pop("stop")), "$.experiment.stop",
                 "expected a number but found nothing \\(a required field\\)", id="missing-stop"),
    pytest.param(_do(lambda d, tmp: d.__setitem__("outptus", d.pop("outputs"))), "$.outptus",
                 "unknown field: expected one of .*did you mean 'outputs'", id="unknown-field"),
    pytest.param(_set("experiment", "stop", value="abc"), "$.experiment.stop",
                 "expected a number but found 'abc'", id="stop-not-a-number"),
    pytest.param(_set("coupling", "algorithm", value="gauss_seidel"), "$.coupling.algorithm",
                 "expected one of 'jacobi', 'gauss-seidel', 'implicit', 'model-exchange' but "
                 "found 'gauss_seidel';"
                 " did you mean 'gauss-seidel'", id="algorithm-enum"),
    pytest.param(_set("coupling", "implicit", "method", value="broyden"),
                 "$.coupling.implicit.method", "expected one of 'newton', 'fixed-point'",
                 id="implicit-method-enum"),
    pytest.param(_set("experiment", "step", value=-1e-4), "$.experiment.step",
                 "expected a number > 0 but found -0.0001", id="negative-step"),
    pytest.param(_set("coupling", "init_sweeps", value=2.5), "$.coupling.init_sweeps",
                 "expected an integer >= 0 but found 2.5", id="init-sweeps-fraction"),
    pytest.param(_set("instances", "extra.1", value={"fmu": "MotorGear"}),
                 '$.instances["extra.1"]', r"\(no '\.'\) as a key but found 'extra\.1'",
                 id="instance-name-with-dot"),
    pytest.param(_set("connections", 0, 0, value="beamtheta"), "$.connections[0][0]",
                 'expected "instance.variable" .* but found \'beamtheta\'',
                 id="connection-without-dot"),
    pytest.param(_do(lambda d, tmp: d["connections"][0].append("beam.q[1]")),
                 "$.connections[0]", r"expected a pair .* but found a list of 3 items",
                 id="connection-three-items"),
    pytest.param(_set("connections", C_J, value={"from": "drive.J_reflected"}),
                 f"$.connections[{C_J}].to", "but found nothing \\(a required field\\)",
                 id="connection-object-without-to"),
    pytest.param(_set("instances", "beam", "fmu", value="FlexBem"), "$.instances.beam.fmu",
                 "expected a built-in model \\(MotorGear, FlexBeam, .*\\) or a path to an .fmu "
                 "file but found 'FlexBem'; did you mean 'FlexBeam'", id="unknown-builtin"),
    pytest.param(_set("instances", "beam", "fmu", value="fmus/Nope.fmu"),
                 "$.instances.beam.fmu", "expected an .fmu file .* but found no file at .*Nope",
                 id="missing-fmu-file"),
    pytest.param(_do(_garbage_fmu), "$.instances.beam.fmu",
                 "expected an FMI 2.0 co-simulation FMU at .* could not read its model "
                 "description", id="unreadable-fmu"),
    pytest.param(_set("instances", "beam", "parameters", "n_mode", value=2),
                 "$.instances.beam.parameters.n_mode",
                 "unknown variable: expected a parameter or an input of 'beam' \\(FlexBeam\\) "
                 "but found 'n_mode'; did you mean 'n_modes'", id="unknown-parameter"),
    pytest.param(_set("instances", "beam", "parameters", "theta", value=1.0),
                 "$.instances.beam.parameters.theta",
                 "expected a parameter or an input .* but found 'theta', an output \\(outputs "
                 "cannot be set\\)", id="parameter-is-an-output"),
    pytest.param(_set("instances", "beam", "parameters", "n_modes", value=1.5),
                 "$.instances.beam.parameters.n_modes",
                 "expected an Integer \\(a whole number\\) in \\[1, 3\\] but found 1.5",
                 id="integer-given-fraction"),
    pytest.param(_set("instances", "beam", "parameters", "n_modes", value=5),
                 "$.instances.beam.parameters.n_modes",
                 "expected an Integer in \\[1, 3\\] but found 5", id="integer-out-of-range"),
    pytest.param(_set("instances", "drive", "parameters", "Kb", value="zero"),
                 "$.instances.drive.parameters.Kb",
                 "expected a Real \\(a finite number\\) >= 0 but found 'zero'",
                 id="real-given-string"),
    pytest.param(_set("instances", "drive", "parameters", "Kb", value=True),
                 "$.instances.drive.parameters.Kb", "expected a Real .* but found true",
                 id="real-given-bool"),
    pytest.param(_set("instances", "drive", "parameters", "Kt", value=-1),
                 "$.instances.drive.parameters.Kt", "expected a Real >= 0 but found -1",
                 id="real-below-min"),
    pytest.param(_counter_param("pi", 3.0), "$.instances.counter.parameters.pi",
                 "but found 'pi', a constant", id="parameter-is-a-constant"),
    pytest.param(_counter_param("enable", 1), "$.instances.counter.parameters.enable",
                 "expected a Boolean \\(true or false\\) but found 1", id="boolean-given-number"),
    pytest.param(_counter_param("limit", 11), "$.instances.counter.parameters.limit",
                 "expected an Integer in \\[0, 10\\] but found 11", id="custom-fmu-range"),
    pytest.param(_set("connections", C_E, value=["beam.tau", "drive.E"]),
                 f"$.connections[{C_E}][0]",
                 "expected an output of 'beam' \\(FlexBeam\\) as the connection source but found"
                 " 'tau', an input", id="source-not-an-output"),
    pytest.param(_set("connections", C_TAU, value=["drive.tau", "beam.theta"]),
                 f"$.connections[{C_TAU}][1]",
                 "expected an input of 'beam' \\(FlexBeam\\) as the connection target but found"
                 " 'theta', an output", id="target-not-an-input"),
    pytest.param(_do(_type_mismatch), f"$.connections[{C_J}]",
                 "expected a source and a target of the same type but found Integer "
                 "'counter.count' -> Real 'beam.J_drive'", id="type-mismatch"),
    pytest.param(_do(lambda d, tmp: d["connections"].append(["beam.theta_dot", "drive.theta"])),
                 f"$.connections[{len(BASE['connections'])}][1]",
                 re.escape(f"expected at most one connection into the input 'drive.theta' but "
                           f"found a second one (the first is $.connections[{C_THETA}][1])"),
                 id="input-connected-twice"),
    pytest.param(_set("connections", C_E, value=["controler.E", "drive.E"]),
                 f"$.connections[{C_E}][0]",
                 "unknown instance: expected one of beam, controller, drive but found "
                 "'controler'; did you mean 'controller'", id="connection-unknown-instance"),
    pytest.param(_set("connections", 0, value=["beam.thetta", "controller.theta"]),
                 "$.connections[0][0]",
                 "unknown variable: expected an output of 'beam' .* but found 'thetta'; did you "
                 "mean 'theta'", id="connection-unknown-variable"),
    pytest.param(_set("outputs", value=["beam.theta", "beam.tip"]), "$.outputs[1]",
                 "unknown variable: expected a variable of 'beam' \\(FlexBeam\\) but found "
                 "'tip'", id="output-unknown-variable"),
    pytest.param(_set("outputs", value=["beam.theta", "beem.theta"]), "$.outputs[1]",
                 "unknown instance: .* but found 'beem'; did you mean 'beam'",
                 id="output-unknown-instance"),
    pytest.param(_set("outputs", value="everything"), "$.outputs",
                 "expected \"all\" or a list of \"instance.variable\" but found 'everything'",
                 id="outputs-bad-string"),
    pytest.param(_set("outputs", value=["beam.theta", "drive.tau", "beam.theta"]),
                 "$.outputs[2]", "expected each output once but found 'beam.theta' again",
                 id="duplicate-output"),
    pytest.param(_set("cases", "general", "drive.gear_lw", value=1),
                 '$.cases.general["drive.gear_lw"]',
                 "unknown variable: .* but found 'gear_lw'; did you mean 'gear_law'",
                 id="case-unknown-variable"),
    pytest.param(_set("cases", "general", "drive.gear_law", value=3),
                 '$.cases.general["drive.gear_law"]',
                 "expected an Integer in \\[0, 2\\] but found 3", id="case-out-of-range"),
    pytest.param(_set("cases", "general", "gear_law", value=1), "$.cases.general.gear_law",
                 'expected "instance.variable" .* as a key but found \'gear_law\'',
                 id="case-key-without-instance"),
    pytest.param(_set("experiment", "start", value=8.0), "$.experiment.stop",
                 "expected stop > start = 8 but found 8", id="stop-not-after-start"),
    pytest.param(_set("experiment", "step", value=3e-3), "$.experiment.step",
                 "expected a step that divides stop - start = 8 into a whole number of steps "
                 "but found 0.003", id="step-does-not-divide-span"),
    pytest.param(_set("coupling", "adaptive",
                      value={"tolerance": 1e-6, "min_step": 1e-3, "max_step": 1e-2}),
                 "$.coupling.adaptive.min_step",
                 "expected min_step <= experiment.step = 0.0001 but found 0.001",
                 id="adaptive-min-step-above-step"),
    pytest.param(_set("coupling", "adaptive",
                      value={"tolerance": 1e-6, "min_step": 1e-5, "max_step": 5e-5}),
                 "$.coupling.adaptive.max_step",
                 "expected max_step >= experiment.step = 0.0001 but found 5e-05",
                 id="adaptive-max-step-below-step"),
    pytest.param(_set("coupling", "adaptive", value={"tolerance": 1e-6, "min_step": 1e-5}),
                 "$.coupling.adaptive.max_step", "expected a number > 0 but found nothing",
                 id="adaptive-missing-field"),
    pytest.param(_set("reference", "beam", value="bm"), "$.reference.beam",
                 "unknown instance: expected one of beam, controller, drive but found 'bm'",
                 id="reference-unknown-instance"),
    pytest.param(_do(_second_drive), "$.reference.drives",
                 "expected 1 drive \\(one per joint of the 'single' structure\\) but found 2",
                 id="reference-drives-count"),
    pytest.param(_set("reference", "controller", value="drive"), "$.reference.controller",
                 "expected an instance of Controller for the 'single' structure but found "
                 "'drive' \\(MotorGear\\)", id="reference-wrong-model"),
    pytest.param(_set("reference", "structure", value="one"), "$.reference.structure",
                 "expected one of 'single', 'two' but found 'one'", id="reference-structure"),
    pytest.param(_do(_file_as_output_dir), "$.output_dir",
                 "expected a directory \\(existing or to create\\) but found a file at",
                 id="output-dir-is-a-file"),
]


@pytest.mark.parametrize(("mutate", "where", "expected"), BAD)
def test_bad_input_is_reported_with_file_path_and_expectation(tmp_path, resolver, mutate, where,
                                                              expected):
    path = write(tmp_path, mutate(base(), tmp_path))
    err = problems_of(path, resolver)
    assert err.source == str(path)
    assert [p.path for p in err.problems] == [where], str(err)
    assert re.search(expected, err.problems[0].message), err.problems[0].message
    assert str(err) == f"{path}: {where}: {err.problems[0].message}"
    assert "expected" in err.problems[0].message


def test_bad_cases_are_many_and_distinct():
    ids = [p.id for p in BAD]
    assert len(ids) >= 22 and len(set(ids)) == len(ids)


def test_all_problems_of_a_file_are_reported_at_once(tmp_path, resolver):
    d = base()
    d["instances"]["beam"]["parameters"]["n_mode"] = 2
    d["connections"][C_TAU] = ["drive.tau", "beam.theta"]
    d["experiment"]["step"] = 3e-3
    path = write(tmp_path, d)
    err = problems_of(path, resolver)
    assert [p.path for p in err.problems] == ["$.instances.beam.parameters.n_mode",
                                              f"$.connections[{C_TAU}][1]", "$.experiment.step"]
    lines = str(err).splitlines()
    assert len(lines) == 3 and all(line.startswith(f"{path}: $.") for line in lines)


def test_schema_errors_do_not_build_but_reference_checks_still_run(tmp_path):
    calls = []

    def resolver(model):
        calls.append(model)
        raise AssertionError("must not build a file with schema errors")

    d = base()
    d["coupling"]["algorithm"] = "explicit"               # schema
    d["experiment"]["start"] = 9.0                          # semantic, no FMU needed
    d["connections"][C_E] = ["controller.E", "drv.E"]       # semantic, no FMU needed
    d["instances"]["beam"]["parameters"]["n_mode"] = 2      # needs the FMU: not checked
    err = problems_of(write(tmp_path, d), resolver)
    assert calls == []
    assert [p.path for p in err.problems] == ["$.coupling.algorithm",
                                              f"$.connections[{C_E}][1]", "$.experiment.stop"]


def test_several_schema_errors_come_in_file_order(tmp_path, resolver):
    d = base()
    d["name"] = "has space"
    d["experiment"]["stop"] = "8"
    d["outputs"] = [1]
    err = problems_of(write(tmp_path, d), resolver)
    assert [p.path for p in err.problems] == ["$.name", "$.experiment.stop", "$.outputs[0]"]


def test_missing_file_is_one_problem(tmp_path):
    err = problems_of(tmp_path / "nope.json", None)
    assert [p.path for p in err.problems] == ["$"]
    assert "could not read" in err.problems[0].message and "nope.json" in str(err)


def test_failed_build_is_a_problem_not_a_traceback(tmp_path, built_fmus):
    def resolver(model):
        if model == "Controller":
            raise RuntimeError("pythonfmu exploded")
        return built_fmus[model]

    err = problems_of(write(tmp_path, base()), resolver)
    assert [p.path for p in err.problems] == ["$.instances.controller.fmu"]
    assert "could not be built: RuntimeError: pythonfmu exploded" in err.problems[0].message


# ---------------------------------------------------------------------------------------------
# Valid files


def test_valid_scenario_round_trip(tmp_path, resolver, built_fmus, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = write(tmp_path, base())
    s = load_scenario(path, resolve_fmu=resolver)
    assert s.name == "single_beam_circular" and s.description == "test scenario"
    assert s.source == path.absolute()
    assert list(s.instances) == ["beam", "controller", "drive"]
    drive = s.instances["drive"]
    assert drive.builtin == "MotorGear" and drive.fmu == built_fmus["MotorGear"].absolute()
    assert drive.parameters == {"Kb": 0.0, "Im": 0.0, "gear_law": 0}
    assert isinstance(drive.parameters["Kb"], float) and isinstance(drive.parameters["gear_law"],
                                                                    int)
    assert len(s.connections) == len(BASE["connections"])
    assert s.connections[C_J] == Connection("drive", "J_reflected", "beam", "J_drive")
    assert s.connections[1].source_ref == "beam.q[1]"
    assert s.connections[1].target_ref == "controller.q[1]"
    assert (s.start, s.stop, s.coupling.step, s.n_steps) == (0.0, 8.0, 1e-4, 80000)
    assert s.coupling.algorithm == "gauss-seidel" and s.coupling.adaptive is None
    assert s.outputs == ("beam.theta", "beam.q[1]", "drive.tau")
    assert s.output_dir == tmp_path / "out" / "single_beam_circular"
    assert s.cases == {"circular": {"drive.gear_law": 0},
                       "general": {"drive.gear_law": 1, "drive.c1": 0.153083}}
    assert s.reference == BASE["reference"] and s.optimize is None
    assert s.raw == BASE


def test_minimal_scenario_gets_the_documented_defaults(tmp_path, resolver, monkeypatch):
    monkeypatch.chdir(tmp_path)
    d = {"name": "beam_alone", "instances": {"beam": {"fmu": "FlexBeam"}}, "connections": [],
         "experiment": {"stop": 1.0, "step": 0.01}, "coupling": {"algorithm": "jacobi"}}
    s = load_scenario(write(tmp_path, d), resolve_fmu=resolver)
    c = s.coupling
    assert (s.start, c.init_sweeps) == (DEFAULT_START, DEFAULT_INIT_SWEEPS)
    assert {"max_iterations": c.max_iterations, "tolerance": c.tolerance, "method": c.method,
            "reuse_jacobian": c.reuse_jacobian, "scheme": c.scheme} == DEFAULT_IMPLICIT
    assert s.description == "" and s.cases == {} and s.reference is None and s.optimize is None
    assert s.output_dir == tmp_path / "out" / "beam_alone"
    assert s.n_steps == 100 and s.instances["beam"].parameters == {}
    # the schema documents the same defaults as the code applies
    props = load_schema()["properties"]
    assert props["experiment"]["properties"]["start"]["default"] == DEFAULT_START
    assert props["coupling"]["properties"]["init_sweeps"]["default"] == DEFAULT_INIT_SWEEPS
    implicit = props["coupling"]["properties"]["implicit"]["properties"]
    assert {k: v["default"] for k, v in implicit.items()} == DEFAULT_IMPLICIT
    assert props["outputs"]["default"] == "all"


def test_all_outputs_expand_to_every_output_of_every_instance(tmp_path, resolver):
    d = base()
    d["outputs"] = "all"
    s = load_scenario(write(tmp_path, d), resolve_fmu=resolver)
    expected = tuple(f"{inst}.{p.name}" for inst, model in
                     (("beam", "FlexBeam"), ("controller", "Controller"), ("drive", "MotorGear"))
                     for p in COMPONENTS[model].ports if p.causality == "output")
    assert s.outputs == expected and "all" not in s.outputs
    assert "beam.q[3]" in s.outputs and "drive.J_reflected" in s.outputs


def test_relative_fmu_paths_are_relative_to_the_scenario_file(tmp_path, built_fmus):
    (tmp_path / "fmus").mkdir()
    (tmp_path / "scenarios").mkdir()
    fmu = tmp_path / "fmus" / "MyBeam.fmu"
    fmu.write_bytes(built_fmus["FlexBeam"].read_bytes())
    d = {"name": "custom", "instances": {"beam": {"fmu": "../fmus/MyBeam.fmu",
                                                  "parameters": {"n_modes": 2}}},
         "connections": [], "experiment": {"stop": 0.5, "step": 0.1},
         "coupling": {"algorithm": "jacobi"}, "outputs": ["beam.theta"]}

    def no_builds(model):
        raise AssertionError(f"{model} is a path, not a built-in")

    s = load_scenario(write(tmp_path / "scenarios", d), resolve_fmu=no_builds)
    beam = s.instances["beam"]
    assert beam.fmu == fmu.absolute() and beam.builtin is None
    assert beam.parameters == {"n_modes": 2} and s.n_steps == 5


def test_with_parameters_overrides_and_validates(tmp_path, resolver):
    s = load_scenario(write(tmp_path, base()), resolve_fmu=resolver)
    g = s.with_parameters(s.cases["general"])
    assert g.instances["drive"].parameters == {"Kb": 0.0, "Im": 0.0, "gear_law": 1,
                                               "c1": 0.153083}
    assert g.raw["instances"]["drive"]["parameters"]["gear_law"] == 1
    assert g.instances["beam"] == s.instances["beam"]
    assert s.instances["drive"].parameters["gear_law"] == 0      # the original is unchanged
    assert s.raw["instances"]["drive"]["parameters"]["gear_law"] == 0
    c = s.with_parameters({"controller.G[1,5]": -1, "beam.q_start[1]": 0.01})
    assert c.instances["controller"].parameters["G[1,5]"] == -1.0
    assert c.instances["beam"].parameters == {"n_modes": 3, "q_start[1]": 0.01}
    with pytest.raises(ScenarioError) as info:
        s.with_parameters({"drive.gear_law": 7, "drv.Kb": 0, "beam.thetaa": 1, "Kb": 0})
    err = info.value
    assert [p.path for p in err.problems] == ['overrides["drive.gear_law"]', 'overrides["drv.Kb"]',
                                              'overrides["beam.thetaa"]', "overrides.Kb"]
    assert "did you mean 'drive'" in err.problems[1].message
    assert all(line.startswith(str(s.source)) for line in str(err).splitlines())


def test_parse_scenario_takes_parsed_data(tmp_path, resolver):
    s = parse_scenario(base(), tmp_path / "virtual.json", resolve_fmu=resolver)
    assert s.source == (tmp_path / "virtual.json").absolute()
    with pytest.raises(ScenarioError) as info:
        parse_scenario({**base(), "experiment": {"stop": 1, "step": 0}}, "mem.json", resolver)
    assert str(info.value) == "mem.json: $.experiment.step: expected a number > 0 but found 0"


def test_problem_and_error_formatting():
    err = ScenarioError("a.json", [Problem("$.x", "expected 1 but found 2"),
                                   Problem("$.y[0]", "expected 3 but found 4")])
    assert isinstance(err, ValueError)
    assert str(err) == "a.json: $.x: expected 1 but found 2\na.json: $.y[0]: expected 3 but found 4"


def test_schema_is_valid_draft_2020_12_and_shipped():
    schema = load_schema()
    Draft202012Validator.check_schema(schema)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert (ROOT / "orchestrator" / "scenario" / "scenario.schema.json").is_file()
    assert not list(Draft202012Validator(schema).iter_errors(BASE))


def test_documented_examples_are_valid(tmp_path, resolver):
    text = (ROOT / "docs" / "scenario.md").read_text()
    examples = re.findall(r"```json\n(.*?)```", text, re.S)
    assert len(examples) == 2
    full, minimal = (load_scenario(write(tmp_path, e), resolve_fmu=resolver) for e in examples)
    assert full.reference["structure"] == "single" and set(full.cases) == {"circular", "general"}
    for case in full.cases.values():
        full.with_parameters(case)
    assert minimal.coupling.algorithm == "jacobi" and minimal.outputs[0] == "beam.theta"


@pytest.mark.parametrize("c2", [0.0, -1.0, 1e308])
def test_an_impossible_gear_is_refused_by_the_loader_and_nothing_is_written(
        tmp_path, resolver, built_fmus, monkeypatch, capsys, c2):
    """Issue 12 item 3: the drive's physics refuses the ratio before any run starts."""
    import orchestrator.fmu.build
    from orchestrator.cli import main

    raw = json.loads((ROOT / "scenarios" / "single_beam_general.json").read_text())
    raw["instances"]["drive"]["parameters"]["c2"] = c2
    raw["output_dir"] = str(tmp_path / "out")
    path = write(tmp_path, raw)
    err = problems_of(path, resolver)
    assert [p.path for p in err.problems] == ["$.instances.drive.parameters"]
    assert "invalid for MotorGear" in err.problems[0].message
    assert "c1, c2: expected" in err.problems[0].message
    monkeypatch.setattr(orchestrator.fmu.build, "ensure_built",
                        session_fmus(built_fmus))
    assert main(["run", str(path)]) == 2
    assert "invalid for MotorGear" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_an_impossible_gear_in_a_case_is_refused(tmp_path, resolver):
    raw = json.loads((ROOT / "scenarios" / "single_beam_general.json").read_text())
    raw["cases"] = {"bad": {"drive.c2": -1.0}, "good": {"drive.c2": 1.9}}
    err = problems_of(write(tmp_path, raw), resolver)
    assert [p.path for p in err.problems] == ["$.cases.bad"]
    assert "positive gear ratio" in err.problems[0].message


@pytest.mark.parametrize("changes, where, expected", [
    ({"stop": 1e6, "step": 1e-4}, "$.experiment.step", "expected at most 1e+08 communication"),
    ({"stop": 8.0, "step": 5e-324}, "$.experiment.step", "expected at most 1e+08 communication"),
    ({"stop": 1e308, "step": 1e-3}, "$.experiment.step", "expected at most 1e+08 communication"),
], ids=["1e10-steps", "denormal-step", "huge-stop"])
def test_absurd_step_counts_are_refused_up_front(tmp_path, resolver, changes, where, expected):
    """Issue 12 items 13 and 14: no run of 1e10 steps starts, and no traceback."""
    raw = json.loads((ROOT / "scenarios" / "single_beam_circular.json").read_text())
    raw["experiment"].update(changes)
    err = problems_of(write(tmp_path, raw), resolver)
    found = {p.path: p.message for p in err.problems}
    assert where in found and expected in found[where]


def test_a_beam_substep_that_never_finishes_is_refused(tmp_path, resolver):
    raw = json.loads((ROOT / "scenarios" / "single_beam_circular.json").read_text())
    raw["instances"]["beam"]["parameters"]["max_step"] = 1e-300
    err = problems_of(write(tmp_path, raw), resolver)
    assert [p.path for p in err.problems] == ["$.instances.beam.parameters.max_step"]
    assert ">= 1e-09" in err.problems[0].message


@pytest.mark.parametrize("target", ["file", "/dev/null", "/proc/self"])
def test_run_checks_the_output_location_before_simulating(tmp_path, built_fmus, monkeypatch,
                                                          capsys, target):
    """Issue 12 item 12: one line and exit 2 at once, not a FileExistsError after the run."""
    import orchestrator.fmu.build
    from orchestrator.cli import main

    monkeypatch.setattr(orchestrator.fmu.build, "ensure_built",
                        session_fmus(built_fmus))
    out = tmp_path / "results.txt" if target == "file" else Path(target)
    if target == "file":
        out.write_text("not a directory")
    assert main(["run", str(ROOT / "scenarios" / "single_beam_circular.json"), "--out",
                 str(out), "--no-plot"]) == 2
    err = capsys.readouterr().err
    assert f"--out {out}" in err and "expected a directory" in err and "Traceback" not in err


def test_run_refuses_an_out_whose_name_is_too_long_before_simulating(tmp_path, capsys,
                                                                     built_fmus, monkeypatch):
    """Issue 12 item 13: a 300-character --out is one line, exit 2 (no ENAMETOOLONG later)."""
    import orchestrator.fmu.build
    from orchestrator.cli import main

    monkeypatch.setattr(orchestrator.fmu.build, "ensure_built",
                        session_fmus(built_fmus))
    out = tmp_path / ("x" * 300)
    assert main(["run", str(ROOT / "scenarios" / "single_beam_circular.json"), "--out",
                 str(out), "--no-plot"]) == 2
    err = capsys.readouterr().err
    assert "at most 255 bytes" in err and "Traceback" not in err
