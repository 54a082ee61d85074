"""The FMUs in a native FMI host: a C process without Python (``tests/native/fmi2_host.c``).

The host loads each FMU's ``binaries/linux64/<id>.so`` as FMIL-based tools do
(``dlopen(RTLD_NOW | RTLD_LOCAL)``, no libpython preloaded) and runs the FMI 2.0 co-simulation
state machine. Its outputs must equal fmpy's on the same FMU and inputs: both run the same
pythonfmu binary and the same bundled Python, so the only tolerance is for printing (%.17g
round-trips exactly; 1e-12 is the issue's bound).
"""

import os
import shutil
import subprocess
import sys
import sysconfig
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from orchestrator.errors import NativeLoaderWarning

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the native loader is built for linux64 only")

HOST_SOURCE = Path(__file__).with_name("native") / "fmi2_host.c"
H, N = 1e-3, 300
MODELS = ["MotorGear", "FlexBeam", "ArticulatedBeam", "Controller", "ArticulatedController"]


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    cc = os.environ.get("CC", "cc")
    assert shutil.which(cc), f"the native host test needs a C compiler ({cc})"
    exe = tmp_path_factory.mktemp("host") / "fmi2_host"
    subprocess.run([cc, "-O2", "-Wall", "-o", str(exe), str(HOST_SOURCE), "-ldl", "-lm"],
                   check=True, capture_output=True)
    return exe


@pytest.fixture(scope="module")
def extracted(built_fmus, tmp_path_factory):
    root = tmp_path_factory.mktemp("extracted")
    return {m: (read_model_description(str(built_fmus[m])),
                Path(extract(str(built_fmus[m]), str(root / m)))) for m in MODELS}


def _plan_of(md):
    """Every Real input driven as a + b sin(w t) (a >= b keeps inertias >= 0), every output."""
    inputs = [v for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
    outputs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    drive = [(v, 0.02 * (j + 1), 0.01 * (j + 1), 3.0 + j) for j, v in enumerate(inputs)]
    return drive, outputs


def _host_env(**extra):
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONHOME", "SLEWGEAR_LIBPYTHON")}
    # the embedded Python imports numpy and scipy from this environment's site-packages
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(
        [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]))
    env.update(extra)
    return env


def _run_host(host, tmp_path, units, env):
    lines = []
    for name, (md, folder) in units.items():
        ident = md.coSimulation.modelIdentifier
        binary = folder / "binaries" / "linux64" / f"{ident}.so"
        lines.append(f"fmu {binary} {(folder / 'resources').as_uri()} {md.guid} {name}")
        drive, outputs = _plan_of(md)
        lines += [f"input {v.valueReference} {a!r} {b!r} {w!r}" for v, a, b, w in drive]
        lines += [f"output {v.valueReference}" for v in outputs]
    lines.append(f"run {H!r} {N}")
    plan = tmp_path / "plan.txt"
    plan.write_text("\n".join(lines) + "\n")
    return subprocess.run([str(host), str(plan)], capture_output=True, text=True, env=env,
                          timeout=600)


def _fmpy_run(md, folder, name):
    drive, outputs = _plan_of(md)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(folder),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    fmu.instantiate()
    try:
        fmu.setupExperiment(startTime=0.0, stopTime=H * N)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        out_vr = [v.valueReference for v in outputs]
        rows = [[0.0, *fmu.getReal(out_vr)]]
        for k in range(N):
            t = k * H
            if drive:
                fmu.setReal([v.valueReference for v, *_ in drive],
                            [a + b * np.sin(w * t) for _, a, b, w in drive])
            fmu.doStep(t, H)
            rows.append([(k + 1) * H, *fmu.getReal(out_vr)])
        fmu.terminate()
    finally:
        fmu.freeInstance()
    return np.array(rows)


def _table(stdout):
    lines = stdout.splitlines()
    assert lines[0] == "python-in-process-before-load: no"  # a process without Python
    return np.array([[float(x) for x in line.split()] for line in lines[1:]])


@pytest.mark.parametrize("model", MODELS)
def test_native_host_equals_fmpy(host, extracted, tmp_path, model):
    md, folder = extracted[model]
    proc = _run_host(host, tmp_path, {model: extracted[model]}, _host_env())
    assert proc.returncode == 0, proc.stderr
    native = _table(proc.stdout)
    reference = _fmpy_run(md, folder, model)
    assert native.shape == (N + 1, 1 + len(_plan_of(md)[1]))
    np.testing.assert_allclose(native, reference, rtol=1e-12, atol=1e-12)
    assert np.ptp(native[:, 1:], axis=0).max() > 0  # the inputs moved something


def test_three_fmus_in_one_native_process(host, extracted, tmp_path):
    """The first FMU brings libpython in; the others find its C API already there."""
    units = {m: extracted[m] for m in ("MotorGear", "FlexBeam", "Controller")}
    proc = _run_host(host, tmp_path, units, _host_env())
    assert proc.returncode == 0, proc.stderr
    native = _table(proc.stdout)
    expected = [_fmpy_run(md, folder, m)[:, 1:] for m, (md, folder) in units.items()]
    np.testing.assert_allclose(native[:, 1:], np.hstack(expected), rtol=1e-12, atol=1e-12)


def test_no_libpython_is_one_clear_fatal_message(host, extracted, tmp_path):
    missing = tmp_path / "no-such-libpython3.so"
    proc = _run_host(host, tmp_path, {"FlexBeam": extracted["FlexBeam"]},
                     _host_env(SLEWGEAR_LIBPYTHON=str(missing)))
    assert proc.returncode == 3, (proc.returncode, proc.stderr)  # a clean failure, no crash
    fatal = [line for line in proc.stderr.splitlines() if "[status 4]" in line]
    assert len(fatal) == 1, proc.stderr
    assert "SLEWGEAR_LIBPYTHON" in fatal[0] and str(missing) in fatal[0]
    assert "fmi2Instantiate returned NULL" in proc.stderr


def test_a_failed_import_is_logged_with_a_category(host, extracted, tmp_path):
    """pythonfmu logs it with a NULL category (OMSimulator aborted on that); the loader names it."""
    fake = tmp_path / "site" / "numpy"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text('raise ImportError("a fake numpy for this test")\n')
    env = _host_env()
    env["PYTHONPATH"] = str(fake.parent)
    proc = _run_host(host, tmp_path, {"FlexBeam": extracted["FlexBeam"]}, env)
    assert proc.returncode == 3, (proc.returncode, proc.stderr)
    logged = [line for line in proc.stderr.splitlines() if line.startswith("[FlexBeam]")]
    assert logged and all("[?]" not in line for line in logged), proc.stderr
    assert "[logStatusFatal][status 4]" in logged[0]
    assert "a fake numpy for this test" in proc.stderr


def test_the_second_fmu_in_a_native_process_is_wrapped_too(host, extracted, tmp_path):
    """The first FMU's loader brought Python in; the second still names NULL categories."""
    import shutil

    md, folder = extracted["FlexBeam"]
    broken = tmp_path / "broken"
    shutil.copytree(folder, broken)
    (broken / "resources" / "slewgear_broken_slave.py").write_text(
        'raise ImportError("this slave module cannot be imported")\n')
    (broken / "resources" / "slavemodule.txt").write_text("slewgear_broken_slave")
    proc = _run_host(host, tmp_path, {"beam": extracted["FlexBeam"], "broken": (md, broken)},
                     _host_env())
    assert proc.returncode == 3, (proc.returncode, proc.stderr)
    logged = [line for line in proc.stderr.splitlines() if line.startswith("[broken]")]
    assert logged and "[logStatusFatal][status 4]" in logged[0], proc.stderr
    assert "this slave module cannot be imported" in proc.stderr


def test_fmu_layout_loader_beside_pythonfmu_binary(built_fmus):
    for model in MODELS:
        with zipfile.ZipFile(built_fmus[model]) as zf:
            names = set(zf.namelist())
            loader = zf.read(f"binaries/linux64/{model}.so")
        assert {f"binaries/linux64/{model}.pythonfmu.so", "sources/slewgear_loader.c",
                f"binaries/win64/{model}.dll"} <= names
        assert b"Py_IsInitialized" in loader and len(loader) < 100_000


def test_build_without_c_compiler_warns_and_keeps_pythonfmu_binary(tmp_path, monkeypatch):
    from orchestrator.fmu.build import FMUS, build_fmu

    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    spec = next(s for s in FMUS if s.model == "Controller")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = build_fmu(spec, tmp_path)
    messages = [str(w.message) for w in caught if issubclass(w.category, NativeLoaderWarning)]
    assert len(messages) == 1 and "LD_PRELOAD" in messages[0] and "no C compiler" in messages[0]
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
    assert "binaries/linux64/Controller.so" in names
    assert "binaries/linux64/Controller.pythonfmu.so" not in names


def _single_plan(tmp_path, md, folder, name, extra, guid=None):
    binary = folder / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    plan = tmp_path / "plan.txt"
    plan.write_text(f"fmu {binary} {(folder / 'resources').as_uri()} {guid or md.guid} {name}\n"
                    + "".join(line + "\n" for line in extra) + f"run {H!r} 3\n")
    return plan


def test_native_host_misuse_is_refused_with_one_error_each(host, extracted, tmp_path):
    """Issue 12 (9, 10) without Python in the process: fmi2Error and one message, no crash."""
    md, folder = extracted["MotorGear"]
    vr = {v.name: v.valueReference for v in md.modelVariables}
    plan = _single_plan(tmp_path, md, folder, "drive",
                        [f"misuse {vr['tau']} {vr['Kt']} {vr['E']}"])
    proc = subprocess.run([str(host), str(plan)], capture_output=True, text=True,
                          env=_host_env(), timeout=600)
    assert proc.returncode == 0, (proc.returncode, proc.stderr)
    got = [tuple(line.split()[1:]) for line in proc.stdout.splitlines()
           if line.startswith("misuse ")]
    refused = {"getReal-invalid-vr", "getInteger-on-real", "getReal-null-array",
               "doStep-in-initialization", "setReal-output",
               "setReal-fixed-parameter-stepping", "doStep-after-terminate"}
    assert len(got) == 29, proc.stdout
    for label, status in got:
        assert status == ("3" if label in refused else "0"), (label, status, proc.stderr)
    errors = [line for line in proc.stderr.splitlines()
              if line.startswith("[drive][logStatusError][status 3]")]
    assert len(errors) == sum(1 for label, _ in got if label in refused), proc.stderr
    assert sum("9999" in line for line in errors) == 6
    assert any("tau" in line and "output" in line for line in errors)
    assert any("Kt" in line and "fixed parameter" in line for line in errors)
    assert any("fmi2DoStep" in line and "terminated" in line for line in errors)


def test_native_host_wrong_guid_is_refused(host, extracted, tmp_path):
    md, folder = extracted["FlexBeam"]
    wrong = "{00000000-0000-0000-0000-000000000000}"
    plan = _single_plan(tmp_path, md, folder, "beam", [], guid=wrong)
    proc = subprocess.run([str(host), str(plan)], capture_output=True, text=True,
                          env=_host_env(), timeout=600)
    assert proc.returncode == 3, (proc.returncode, proc.stderr)
    errors = [line for line in proc.stderr.splitlines()
              if line.startswith("[beam][logStatusError][status 3]")]
    assert len(errors) == 1 and f"expected GUID {md.guid}" in errors[0] and wrong in errors[0]
    assert "fmi2Instantiate returned NULL" in proc.stderr
