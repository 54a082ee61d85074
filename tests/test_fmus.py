"""The FMUs: conformance, standalone runs, equality with slewgear, state, isolation, errors."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

import slewgear
from slewgear.components import (
    COMPONENTS,
    ArticulatedBeamComponent,
    FlexBeamComponent,
    MotorGearComponent,
)
from tests.fmi_host import Slave
from tests.machine_env import numerics_env

MODELS = list(COMPONENTS)
H = 1e-3


@pytest.mark.parametrize("model", MODELS)
def test_fmpy_validate_finds_no_problem(built_fmus, model):
    assert validate_fmu(str(built_fmus[model])) == []


@pytest.mark.parametrize("model", MODELS)
def test_fmutool_check_passes(built_fmus, model):
    exe = shutil.which("fmutool") or str(Path(sys.executable).with_name("fmutool"))
    proc = subprocess.run([exe, "-input", str(built_fmus[model]), "-check"],
                          capture_output=True, text=True)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "No semantic error" in out and "ERROR" not in out


@pytest.mark.parametrize("model", MODELS)
def test_simulates_standalone_with_default_start_values(built_fmus, model):
    res = fmpy.simulate_fmu(str(built_fmus[model]), stop_time=0.05, output_interval=H)
    assert res["time"][-1] == pytest.approx(0.05)  # no silent Discard
    for name in res.dtype.names:
        assert np.all(np.isfinite(res[name])), name


@pytest.mark.parametrize("model", MODELS)
def test_model_description_declares_units_and_structure(built_fmus, model):
    from fmpy import read_model_description

    md = read_model_description(str(built_fmus[model]))
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    comp = COMPONENTS[model]
    ports = {p.name: p for p in comp.ports}
    for v in md.modelVariables:
        assert f"[{ports[v.name].unit}]" in v.description  # unit in every description
        if v.type == "Real" and ports[v.name].unit != "1":
            assert v.unit == ports[v.name].unit
    deps = {u.variable.name: {d.name for d in (u.dependencies or [])} for u in md.outputs}
    for name, inputs in comp.feedthrough.items():
        assert deps[name] == set(inputs)


def test_build_is_reproducible(built_fmus, tmp_path):
    from orchestrator.fmu.build import build_all

    again = build_all(tmp_path, ["Controller"])[0]
    assert again.read_bytes() == built_fmus["Controller"].read_bytes()


@pytest.mark.parametrize("model", MODELS)
def test_bundled_physics_is_byte_equal_to_the_package(built_fmus, model):
    root = Path(slewgear.__file__).parent
    with zipfile.ZipFile(built_fmus[model]) as z:
        bundled = {n[len("resources/slewgear/"):]: z.read(n) for n in z.namelist()
                   if n.startswith("resources/slewgear/")}
    ours = {p.name: p.read_bytes() for p in root.glob("*.py")}
    assert bundled == ours


def _lockstep(slave, comp, inputs, k):
    """Set the same inputs, step FMU and component once; return the largest output difference."""
    for name, value in inputs.items():
        slave[name] = value
        comp.set(name, value)
    slave.fmu.doStep(k * H, H)
    comp.step(k * H, H)
    fmu_out, direct = slave.outputs(), comp.outputs()
    return max(abs(fmu_out[n] - direct[n]) for n in direct)


def _run(slave, comp, inputs_at, n):
    """Step an FMU and a component side by side; return max abs difference of outputs."""
    return max(_lockstep(slave, comp, inputs_at(k), k) for k in range(n))


def test_beam_fmu_equals_direct_component(built_fmus):
    s = Slave(built_fmus["FlexBeam"], "beam")
    c = FlexBeamComponent()
    params = {"theta_start": 0.1, "q_start[1]": 0.01}
    s.initialize(params)
    for k, v in params.items():
        c.set(k, v)
    c.initialize()
    worst = _run(s, c, lambda k: {"tau": 0.3 * np.cos(0.01 * k), "J_drive": 1e-3}, 200)
    s.close()
    assert worst <= 1e-12


def test_motor_gear_fmu_equals_direct_component(built_fmus):
    s = Slave(built_fmus["MotorGear"], "drive")
    c = MotorGearComponent()
    params = {"gear_law": 1, "c1": 0.14, "c2": 1.81692}
    s.initialize(params)
    for k, v in params.items():
        c.set(k, v)
    c.initialize()
    worst = _run(s, c, lambda k: {"E": 1.0 - k / 100, "theta": 0.01 * k, "theta_dot": 0.5}, 100)
    s.close()
    assert worst <= 1e-12


def test_feedthrough_outputs_follow_inputs_without_a_step(built_fmus):
    s = Slave(built_fmus["Controller"], "ctl")
    s.initialize()
    assert s["E"] == pytest.approx(-0.8944 * (0 - np.pi / 2))
    s["theta"] = np.pi / 2
    assert s["E"] == pytest.approx(0.0, abs=1e-15)
    s["G[1,1]"] = -2.0  # tunable gain
    s["theta"] = 0.0
    assert s["E"] == pytest.approx(np.pi)
    s.close()


def test_two_motor_gears_and_an_articulated_beam_in_one_process(built_fmus):
    a, b = Slave(built_fmus["MotorGear"], "joint1"), Slave(built_fmus["MotorGear"], "joint2")
    beam = Slave(built_fmus["ArticulatedBeam"], "beams")
    ca, cb, cbeam = MotorGearComponent(), MotorGearComponent(), ArticulatedBeamComponent()
    pa = {"gear_law": 1, "c1": 0.29, "c2": 1.9, "Kt": 0.0346, "Kb": 0.0342, "Ra": 4.0,
          "Im": 4.7e-6}
    pb = {"gear_law": 0}
    for slave, comp, p in ((a, ca, pa), (b, cb, pb), (beam, cbeam, {})):
        slave.initialize(p)
        for k, v in p.items():
            comp.set(k, v)
        comp.initialize()
    worst = 0.0
    for k in range(150):
        for slave, comp, inputs in (
                (a, ca, {"E": 1.2, "theta": 0.004 * k, "theta_dot": 0.3}),
                (b, cb, {"E": -0.4, "theta": -0.002 * k, "theta_dot": -0.1}),
                (beam, cbeam, {"tau[1]": 0.2, "tau[2]": -0.05, "J_drive[1]": 1e-3,
                               "J_drive[2]": 2e-4})):
            worst = max(worst, _lockstep(slave, comp, inputs, k))
    assert a["N_g"] != b["N_g"]  # really different instances
    for s in (a, b, beam):
        s.close()
    assert worst <= 1e-12


def _state_roundtrip(path, inputs, params=None):
    s = Slave(path, "state")
    s.initialize(params)
    for n, v in inputs.items():
        s[n] = v

    def advance(k0, n):
        for k in range(k0, k0 + n):
            s.fmu.doStep(k * H, H)
        return s.outputs()

    advance(0, 100)
    state = s.fmu.getFMUstate()
    blob = s.fmu.serializeFMUstate(state)
    first = advance(100, 100)
    s.fmu.setFMUstate(state)
    replay = advance(100, 100)
    s.fmu.freeFMUstate(state)
    s.close()
    fresh = Slave(path, "restored")
    fresh.initialize()
    restored = fresh.fmu.deSerializeFMUstate(blob)
    fresh.fmu.setFMUstate(restored)
    for n, v in inputs.items():
        fresh[n] = v
    for k in range(100, 200):
        fresh.fmu.doStep(k * H, H)
    from_blob = fresh.outputs()
    fresh.fmu.freeFMUstate(restored)
    fresh.close()
    return first, replay, from_blob


@pytest.mark.parametrize("model, inputs", [
    ("FlexBeam", {"tau": 0.4, "J_drive": 5e-4}),
    ("ArticulatedBeam", {"tau[1]": 0.3, "tau[2]": 0.1}),
], ids=["FlexBeam", "ArticulatedBeam"])
def test_get_set_and_serialised_state_replay_exactly(built_fmus, model, inputs):
    first, replay, from_blob = _state_roundtrip(built_fmus[model], inputs)
    assert first["energy"] > 0  # the steps did something
    for name in first:
        assert replay[name] == pytest.approx(first[name], rel=0, abs=1e-15), name
        assert from_blob[name] == pytest.approx(first[name], rel=0, abs=1e-15), name


_CHILD = textwrap.dedent("""
    import importlib.util, json, sys
    assert importlib.util.find_spec("slewgear") is None, "slewgear must not be importable"
    assert importlib.util.find_spec("pythonfmu") is None, "pythonfmu must not be importable"
    sys.path.insert(0, sys.argv[2])
    from tests_fmi_host import Slave
    s = Slave(sys.argv[1], "isolated")
    s.initialize()
    s["tau"] = 0.25
    for k in range(50):
        s.fmu.doStep(k * 1e-3, 1e-3)
    out = s.outputs()
    s.close()
    print(json.dumps({"out": out, "slewgear": sys.modules["slewgear"].__file__}), flush=True)
    import os
    os._exit(0)  # see orchestrator.cli.entry: pythonfmu can corrupt the heap at shutdown
""")


def test_fmu_works_without_the_project_importable(built_fmus, tmp_path):
    """A process whose only third-party packages are numpy, scipy and fmpy (and fmpy's own
    dependencies) runs the FMU on its bundled slewgear."""
    import attr
    import lxml
    import scipy

    farm = tmp_path / "site"
    farm.mkdir()
    for mod in (np, scipy, fmpy, attr, lxml):
        src = Path(mod.__file__).parent
        (farm / src.name).symlink_to(src)
    import attrs
    (farm / "attrs").symlink_to(Path(attrs.__file__).parent)
    host = tmp_path / "host"
    host.mkdir()
    shutil.copy(Path(__file__).with_name("fmi_host.py"), host / "tests_fmi_host.py")
    env = {"PATH": os.environ.get("PATH", ""), "PYTHONPATH": str(farm), **numerics_env(),
           "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-S", "-c", _CHILD, str(built_fmus["FlexBeam"]),
                           str(host)], capture_output=True, text=True, env=env,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "/resources/slewgear/" in result["slewgear"]
    c = FlexBeamComponent()
    c.initialize()
    c.set("tau", 0.25)
    for k in range(50):
        c.step(k * 1e-3, 1e-3)
    for name, value in c.outputs().items():
        assert result["out"][name] == pytest.approx(value, rel=0, abs=1e-12)


_BAD_GEAR = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, sys.argv[2])
    from fmpy.fmi1 import FMICallException
    from tests_fmi_host import Slave
    params = json.loads(sys.argv[3])
    s = Slave(sys.argv[1], "bad")
    s.initialize(params)
    try:
        s.fmu.doStep(0.0, 1e-3)
        status = "stepped"
    except FMICallException as exc:
        status = exc.status
    s.close()  # terminate + freeInstance must not crash
    print(json.dumps({"status": status, "messages": s.messages}), flush=True)
    import os
    os._exit(0)  # see orchestrator.cli.entry: pythonfmu can corrupt the heap at shutdown
""")


@pytest.mark.parametrize("model, params, name", [
    ("MotorGear", {"gear_law": 1, "c1": -0.5}, "c1"),
    ("MotorGear", {"gear_law": 1, "c2": 0.05}, "c1, c2"),
    ("MotorGear", {"Im": -2e-6}, "Im"),
    ("MotorGear", {"gear_law": 7}, "gear_law"),
    ("FlexBeam", {"EI": -0.71}, "EI"),
    ("FlexBeam", {"n_modes": 5}, "n_modes"),
    ("ArticulatedBeam", {"rho": 0.0}, "rho"),
    ("Controller", {"E_max": -1.0}, "E_max"),
], ids=["singular-gear", "ratio-below-min", "negative-inertia", "unknown-law",
        "negative-stiffness", "too-many-modes", "zero-density", "negative-limit"])
def test_impossible_parameters_fail_initialisation_clearly(built_fmus, tmp_path, model, params,
                                                           name):
    host = tmp_path / "host"
    host.mkdir()
    shutil.copy(Path(__file__).with_name("fmi_host.py"), host / "tests_fmi_host.py")
    proc = subprocess.run([sys.executable, "-c", _BAD_GEAR, str(built_fmus[model]), str(host),
                           json.dumps(params)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr  # the host survived terminate/free
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["status"] == 2  # fmi2Discard: the step is refused
    errors = [m for st, m in result["messages"] if st == 3]
    assert errors, result["messages"]
    assert f"invalid parameter {name}: expected" in errors[0]
    assert "Traceback" not in errors[0]


def test_non_convex_gear_is_a_warning_with_its_margin(built_fmus):
    s = Slave(built_fmus["MotorGear"], "warn")
    s.initialize({"gear_law": 1})  # the seed's general gear: driver curve not convex
    warnings = [m for st, m in s.messages if st == 1]
    s.fmu.doStep(0.0, H)  # still runs
    s.close()
    assert warnings and "not convex (margin -12.48" in warnings[0]


def test_step_failure_is_a_discard_with_a_traceback_not_fatal(built_fmus):
    s = Slave(built_fmus["FlexBeam"], "blowup")
    s.initialize({"integrator": 1, "max_step": 1.0})  # one RK4 step of 1 s: unstable here
    s["tau"] = 1e6
    with pytest.raises(FMICallException) as err:
        for k in range(1000):
            s.fmu.doStep(k * 1.0, 1.0)
    assert err.value.status == 2
    assert any("not finite" in m for st, m in s.messages if st == 2)
    s.close()


def test_port_tables_in_docs_are_current():
    from orchestrator.fmu.port_docs import DOC, render

    text = DOC.read_text()
    assert render(text) == text, "run: python -m orchestrator.fmu.port_docs"
    for model in MODELS:
        assert f"### {model}" in text


@pytest.mark.parametrize("fmi, platform", [("2", "linux64"), ("3", "x86_64-linux")])
def test_concurrent_first_use_builds_each_fmu_once_and_whole(tmp_path, fmi, platform):
    """Several processes (Dask workers, parallel runs) meeting a stale FMU at once: one builds,
    the others wait for it; nobody writes into another's file.

    FMI 3.0 too (issue 23): main's ``ensure_built3`` took no build lock, so each of three
    processes built the FMI 3.0 FMU itself and they saw three different files.
    """
    import subprocess
    import sys
    import zipfile

    code = ("import sys; from orchestrator.fmu.build import ensure_built; "
            "print(ensure_built('Controller', sys.argv[1], fmi=sys.argv[2]).stat().st_mtime_ns)")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path), fmi],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(3)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert len({o.strip() for o, _ in outs}) == 1  # built once: everyone saw the same file
    assert sum("building" in err for _, err in outs) == 1
    names = zipfile.ZipFile(tmp_path / "Controller.fmu").namelist()
    assert f"binaries/{platform}/Controller.so" in names and "modelDescription.xml" in names
    assert not list(tmp_path.glob("*.part"))


def test_one_spec_list_for_both_fmi_versions():
    """One build module: every spec names its FMI version; each version has its own folder."""
    from orchestrator.fmu import build

    versions = {(s.model, s.fmi) for s in build.FMUS}
    assert {m for m, v in versions if v == "2"} == set(MODELS)
    assert {m for m, v in versions if v == "3"} <= set(MODELS)
    assert all(s.script.is_file() for s in build.FMUS)
    assert build.default_build_dir("3") == build.default_build_dir() / "fmi3"
    with pytest.raises(ValueError, match="'2' or '3'"):
        build.FmuSpec("Controller", build.FMUS[0].script, "4")
    with pytest.raises(ValueError, match="'2' or '3'"):
        build.ensure_built("Controller", fmi="9")
    with pytest.raises(KeyError):
        build.ensure_built("NoSuchModel", fmi="3")
    assert not Path(build.__file__).with_name("build3.py").exists()


def _build_cli(args, capsys):
    from orchestrator.cli import main

    status = main(["build", *args])
    err = capsys.readouterr().err
    return status, [line for line in err.splitlines() if line.strip()]


@pytest.mark.parametrize("args, words", [
    (["--fmi", "all", "Controller"], ["Controller has no FMI 3.0 build"]),
    (["--fmi", "3", "MotorGear", "NoSuchModel"], ["NoSuchModel"]),
], ids=["fmi2-only", "unknown"])
def test_build_checks_the_whole_request_before_writing(tmp_path, capsys, monkeypatch, args,
                                                       words):
    """Issue 22 item 9: ``build --fmi all Setpoint --out DIR`` wrote DIR/Setpoint.fmu first.

    A model with an FMI 2.0 build only (here Controller, its FMI 3.0 spec taken out, as the
    Setpoint had none) and ``--fmi all``: main built the FMI 2.0 FMU, then refused.
    """
    from orchestrator.fmu import build

    monkeypatch.setattr(build, "FMUS", tuple(s for s in build.FMUS
                                             if (s.model, s.fmi) != ("Controller", "3")))
    out = tmp_path / "out"
    status, err = _build_cli([*args, "--out", str(out)], capsys)
    assert status == 2 and len(err) == 1 and all(w in err[0] for w in words), err
    assert not out.exists()  # nothing written, not even the directory


@pytest.mark.parametrize("fmi", ["2", "3", "all"])
def test_build_out_that_is_a_file_is_one_line(tmp_path, capsys, fmi):
    """Issue 22 item 10: ``build --out FILE`` (FMI 2 and 3) was a traceback."""
    out = tmp_path / "results.txt"
    out.write_text("not a directory")
    status, err = _build_cli(["--fmi", fmi, "--out", str(out), "Controller"], capsys)
    assert status == 2 and len(err) == 1, err
    assert str(out) in err[0] and "is a file, not a directory" in err[0]
    assert out.read_text() == "not a directory" and sorted(tmp_path.iterdir()) == [out]


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc (Linux)")
def test_build_out_that_cannot_be_created_is_one_line(capsys):
    """Issue 22 item 10: ``build --out /proc/nope`` was a traceback."""
    status, err = _build_cli(["--out", "/proc/nope", "Controller"], capsys)
    assert status == 2 and len(err) == 1, err
    assert "/proc/nope" in err[0] and "cannot write FMUs" in err[0]
    assert not Path("/proc/nope").exists()


_PICKLE_HOST = textwrap.dedent("""
    import json, pickle, sys
    sys.path.insert(0, sys.argv[2])
    from tests_fmi_host import Slave
    from tests_native_hosts import envelope  # the loader's, so that the bytes reach the glue

    class Payload:  # would create the marker file if unpickled
        def __reduce__(self):
            return (open, (sys.argv[3], "w"))

    results = {}
    for label, blob in (("pickle", pickle.dumps(Payload())), ("garbage", b"\\x00" * 64),
                        ("wrong-format", json.dumps({"format": "x"}).encode()),
                        ("huge", b" " * (2**20 + 1))):
        s = Slave(sys.argv[1], label)  # a fresh instance each: nothing may follow fmi2Fatal
        s.initialize()
        try:
            s.fmu.deSerializeFMUstate(envelope(2, 4, s.md.guid, blob))
            results[label] = "accepted"
        except Exception as exc:  # fmpy raises on a status worse than warning
            results[label] = type(exc).__name__
    print(json.dumps(results), flush=True)
    import os
    os._exit(0)
""")


def test_a_crafted_fmu_state_is_refused_and_runs_no_code(built_fmus, tmp_path):
    """Issue 12 item 6: fmi2DeSerializeFMUstate never unpickles what it is given."""
    import shutil
    import sys

    host = tmp_path / "host"
    host.mkdir()
    shutil.copy(Path(__file__).with_name("fmi_host.py"), host / "tests_fmi_host.py")
    shutil.copy(Path(__file__).with_name("native_hosts.py"), host / "tests_native_hosts.py")
    marker = tmp_path / "pwned"
    proc = subprocess.run([sys.executable, "-c", _PICKLE_HOST, str(built_fmus["FlexBeam"]),
                           str(host), str(marker)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(results.values()) != {"accepted"} and "accepted" not in results.values(), results
    assert not marker.exists()


def test_a_state_of_another_model_is_refused_when_restored(built_fmus):
    """A well-formed state whose variables are not this model's: refused, not restored.

    The loader's envelope names the FMU a serialised state belongs to, so another FMU's state
    is refused as bytes already (fmi2Error); re-addressed to this FMU, the same bytes pass the
    loader and the glue refuses them when they are set.
    """
    from tests.fmi_host import Slave
    from tests.native_hosts import ENVELOPE, envelope

    beam = Slave(built_fmus["FlexBeam"], "beam")
    beam.initialize()
    blob = beam.fmu.serializeFMUstate(beam.fmu.getFMUstate())
    other = Slave(built_fmus["MotorGear"], "drive")
    other.initialize()
    with pytest.raises(FMICallException) as refused:
        other.fmu.deSerializeFMUstate(blob)
    assert refused.value.status == 3 and "not of this one" in other.messages[-1][1]
    other.fmu.reset()  # the instance is usable: reset and initialised again
    other.initialize()
    readdressed = envelope(2, blob[10], other.md.guid, blob[ENVELOPE:])
    state = other.fmu.deSerializeFMUstate(readdressed)  # well-formed: accepted as bytes
    with pytest.raises(Exception):  # noqa: B017 - fmpy raises a bare Exception on the status
        other.fmu.setFMUstate(state)
    beam.close()
