"""The FMI 3.0 FMUs in a native host: a C process without Python (``tests/native/fmi3_host.c``).

The host loads each FMU's ``binaries/x86_64-linux/<id>.so`` (the FMI 3.0 loader,
``fmus/native/slewgear_loader3.c``) with ``dlopen(RTLD_NOW | RTLD_LOCAL)``, no libpython
preloaded, and runs it as Co-Simulation or as Model Exchange (explicit Euler on a fixed grid).
Its outputs must equal fmpy's on the same FMU, inputs and scheme: both run the same pythonfmu3
binary and the same bundled Python, so the only tolerance is for printing (%.17g round-trips
exactly; 1e-12 is the issue's bound).
"""

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi3 import FMU3Model, FMU3Slave

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the native loader is built for x86_64-linux only")

HOST_SOURCE = Path(__file__).with_name("native") / "fmi3_host.c"
H, N = 1e-3, 300
MODELS = ["MotorGear", "FlexBeam", "ArticulatedBeam", "Controller", "ArticulatedController"]


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    cc = os.environ.get("CC", "cc")
    assert shutil.which(cc), f"the native host test needs a C compiler ({cc})"
    exe = tmp_path_factory.mktemp("host3") / "fmi3_host"
    subprocess.run([cc, "-O2", "-Wall", "-o", str(exe), str(HOST_SOURCE), "-ldl", "-lm"],
                   check=True, capture_output=True)
    return exe


@pytest.fixture(scope="module")
def fmi3_paths(built_fmus):
    """The FMI 3.0 FMUs in the session's FMU directory (``fmi3/``), built if missing."""
    from orchestrator.fmu.build3 import ensure_built3

    out = next(iter(built_fmus.values())).parent / "fmi3"
    return {m: ensure_built3(m, out) for m in MODELS}


@pytest.fixture(scope="module")
def extracted(fmi3_paths, tmp_path_factory):
    root = tmp_path_factory.mktemp("extracted3")
    return {m: (read_model_description(str(p)), Path(extract(str(p), str(root / m))))
            for m, p in fmi3_paths.items()}


def _plan_of(md):
    """Every Float64 input driven as a + b sin(w t) (a >= b keeps inertias >= 0), every output."""
    inputs = [v for v in md.modelVariables if v.causality == "input" and v.type == "Float64"]
    outputs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Float64"]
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


def _fmu_line(md, folder, name, token=None):
    binary = folder / "binaries" / "x86_64-linux" / f"{md.coSimulation.modelIdentifier}.so"
    return f"fmu {binary} {folder / 'resources'}/ {token or md.instantiationToken} {name}"


def _run_host(host, tmp_path, units, mode="cs", env=None, extra=()):
    lines = []
    for name, (md, folder) in units.items():
        lines.append(_fmu_line(md, folder, name))
        lines.append(f"mode {mode}")
        drive, outputs = _plan_of(md)
        lines += [f"input {v.valueReference} {a!r} {b!r} {w!r}" for v, a, b, w in drive]
        lines += [f"output {v.valueReference}" for v in outputs]
        lines += list(extra)
    lines.append(f"run {H!r} {N}")
    plan = tmp_path / "plan.txt"
    plan.write_text("\n".join(lines) + "\n")
    return subprocess.run([str(host), str(plan)], capture_output=True, text=True,
                          env=env or _host_env(), timeout=600)


def _inputs(drive, t):
    return [a + b * np.sin(w * t) for _, a, b, w in drive]


def _fmpy_cs(md, folder, name):
    drive, outputs = _plan_of(md)
    in_vr = [v.valueReference for v, *_ in drive]
    out_vr = [v.valueReference for v in outputs]
    fmu = FMU3Slave(guid=md.instantiationToken, unzipDirectory=str(folder),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    fmu.instantiate()
    try:
        fmu.enterInitializationMode(startTime=0.0, stopTime=H * N)
        if drive:
            fmu.setFloat64(in_vr, _inputs(drive, 0.0))
        fmu.exitInitializationMode()
        rows = [[0.0, *fmu.getFloat64(out_vr)]]
        for k in range(N):
            t = k * H
            if drive:
                fmu.setFloat64(in_vr, _inputs(drive, t))
            fmu.doStep(t, H)
            rows.append([(k + 1) * H, *fmu.getFloat64(out_vr)])
        fmu.terminate()
    finally:
        fmu.freeInstance()
    return np.array(rows)


def _fmpy_me_euler(md, folder, name):
    """The host's Model Exchange run, step for step: explicit Euler on the grid."""
    import ctypes

    drive, outputs = _plan_of(md)
    in_vr = [v.valueReference for v, *_ in drive]
    out_vr = [v.valueReference for v in outputs]
    fmu = FMU3Model(guid=md.instantiationToken, unzipDirectory=str(folder),
                    modelIdentifier=md.modelExchange.modelIdentifier, instanceName=name)
    fmu.instantiate()
    try:
        fmu.enterInitializationMode(startTime=0.0, stopTime=H * N)
        if drive:
            fmu.setFloat64(in_vr, _inputs(drive, 0.0))
        fmu.exitInitializationMode()
        fmu.enterContinuousTimeMode()
        nx = fmu.getNumberOfContinuousStates()
        x, dx = (ctypes.c_double * max(nx, 1))(), (ctypes.c_double * max(nx, 1))()
        if nx:
            fmu.getContinuousStates(x, nx)
        rows = []
        for k in range(N + 1):
            t = k * H
            fmu.setTime(t)
            if drive:
                fmu.setFloat64(in_vr, _inputs(drive, t))
            if nx:
                fmu.setContinuousStates(x, nx)
            rows.append([t, *fmu.getFloat64(out_vr)])
            if nx and k < N:
                fmu.getContinuousStateDerivatives(dx, nx)
                for j in range(nx):
                    x[j] += H * dx[j]
        fmu.terminate()
    finally:
        fmu.freeInstance()
    return np.array(rows)


def _table(stdout):
    lines = stdout.splitlines()
    assert lines[0] == "python-in-process-before-load: no"  # a process without Python
    return np.array([[float(x) for x in line.split()] for line in lines[1:]])


@pytest.mark.parametrize("model", MODELS)
def test_native_host_cs_equals_fmpy(host, extracted, tmp_path, model):
    md, folder = extracted[model]
    proc = _run_host(host, tmp_path, {model: extracted[model]})
    assert proc.returncode == 0, proc.stderr
    native = _table(proc.stdout)
    reference = _fmpy_cs(md, folder, model)
    assert native.shape == (N + 1, 1 + len(_plan_of(md)[1]))
    np.testing.assert_allclose(native, reference, rtol=1e-12, atol=1e-12)
    assert np.ptp(native[:, 1:], axis=0).max() > 0  # the inputs moved something


@pytest.mark.parametrize("model", ["FlexBeam", "ArticulatedBeam", "MotorGear"])
def test_native_host_me_equals_fmpy(host, extracted, tmp_path, model):
    md, folder = extracted[model]
    proc = _run_host(host, tmp_path, {model: extracted[model]}, mode="me")
    assert proc.returncode == 0, proc.stderr
    native = _table(proc.stdout)
    reference = _fmpy_me_euler(md, folder, model)
    np.testing.assert_allclose(native, reference, rtol=1e-12, atol=1e-12)
    assert np.ptp(native[:, 1:], axis=0).max() > 0


def test_three_fmus_in_one_native_process(host, extracted, tmp_path):
    """The first FMU brings libpython in; the others find its C API already there."""
    units = {m: extracted[m] for m in ("MotorGear", "FlexBeam", "Controller")}
    proc = _run_host(host, tmp_path, units)
    assert proc.returncode == 0, proc.stderr
    native = _table(proc.stdout)
    expected = [_fmpy_cs(md, folder, m)[:, 1:] for m, (md, folder) in units.items()]
    np.testing.assert_allclose(native[:, 1:], np.hstack(expected), rtol=1e-12, atol=1e-12)


def test_what_pythonfmu3_lacks_is_refused_not_a_crash(host, extracted, tmp_path):
    """pythonfmu3 0.3.4 throws a C++ exception there, which ends a C host (std::terminate)."""
    proc = _run_host(host, tmp_path, {"beam": extracted["FlexBeam"]}, extra=["probe"])
    assert proc.returncode == 0, (proc.returncode, proc.stderr)
    got = dict(tuple(line.split()[1:]) for line in proc.stdout.splitlines()
               if line.startswith("probe "))
    assert got == {"instantiateScheduledExecution": "NULL", "getFloat32": "3",
                   "evaluateDiscreteStates": "3", "getFloat64-unknown-instance": "3",
                   "getFloat64": "0", "terminate": "0"}, proc.stdout
    errors = [line for line in proc.stderr.splitlines()
              if line.startswith("[beam][logStatusError][status 3]")]
    assert len(errors) == 3, proc.stderr
    assert "ScheduledExecution" in errors[0] and "fmi3GetFloat32" in errors[1]
    assert "not an instance of this FMU" in proc.stderr


def test_wrong_token_is_refused(host, extracted, tmp_path):
    md, folder = extracted["FlexBeam"]
    wrong = "{00000000-0000-0000-0000-000000000000}"
    plan = tmp_path / "plan.txt"
    plan.write_text(_fmu_line(md, folder, "beam", token=wrong) + f"\nrun {H!r} 3\n")
    proc = subprocess.run([str(host), str(plan)], capture_output=True, text=True,
                          env=_host_env(), timeout=600)
    assert proc.returncode == 3, (proc.returncode, proc.stderr)
    errors = [line for line in proc.stderr.splitlines()
              if line.startswith("[beam][logStatusError][status 3]")]
    assert len(errors) == 1 and f"expected instantiationToken {md.instantiationToken}" in \
        errors[0] and wrong in errors[0]
    assert "fmi3InstantiateCoSimulation returned NULL" in proc.stderr


def test_no_libpython_is_one_clear_fatal_message(host, extracted, tmp_path):
    missing = tmp_path / "no-such-libpython3.so"
    proc = _run_host(host, tmp_path, {"beam": extracted["FlexBeam"]}, mode="me",
                     env=_host_env(SLEWGEAR_LIBPYTHON=str(missing)))
    assert proc.returncode == 3, (proc.returncode, proc.stderr)  # a clean failure, no crash
    fatal = [line for line in proc.stderr.splitlines() if "[status 4]" in line]
    assert len(fatal) == 1, proc.stderr
    assert fatal[0].startswith("[beam][logStatusFatal]")
    assert "SLEWGEAR_LIBPYTHON" in fatal[0] and str(missing) in fatal[0]
    assert "fmi3InstantiateModelExchange returned NULL" in proc.stderr


def test_a_failed_import_is_logged_with_a_category(host, extracted, tmp_path):
    """pythonfmu3 logs it with an empty category; the loader names the status's."""
    fake = tmp_path / "site" / "numpy"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text('raise ImportError("a fake numpy for this test")\n')
    env = _host_env()
    env["PYTHONPATH"] = str(fake.parent)
    proc = _run_host(host, tmp_path, {"beam": extracted["FlexBeam"]}, env=env)
    assert proc.returncode == 3, (proc.returncode, proc.stderr)
    logged = [line for line in proc.stderr.splitlines() if line.startswith("[beam]")]
    assert logged and all("[]" not in line for line in logged), proc.stderr
    assert logged[0].startswith("[beam][logStatusFatal][status 4]")
    assert "a fake numpy for this test" in proc.stderr


def test_fmu_layout_loader_beside_pythonfmu3_binary(fmi3_paths):
    for model, path in fmi3_paths.items():
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            loader = zf.read(f"binaries/x86_64-linux/{model}.so")
            token = zf.read("resources/slewgear_token.txt").decode()
        assert {f"binaries/x86_64-linux/{model}.pythonfmu.so", "sources/slewgear_loader3.c",
                f"binaries/x86_64-windows/{model}.dll"} <= names
        assert b"Py_IsInitialized" in loader and len(loader) < 100_000
        assert token == read_model_description(str(path)).instantiationToken


def test_build_without_c_compiler_warns_and_keeps_pythonfmu3_binary(tmp_path, monkeypatch):
    import warnings

    from orchestrator.errors import NativeLoaderWarning
    from orchestrator.fmu.build3 import FMUS3, build_fmu3

    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    spec = next(s for s in FMUS3 if s.model == "Controller")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = build_fmu3(spec, tmp_path)
    messages = [str(w.message) for w in caught if issubclass(w.category, NativeLoaderWarning)]
    assert len(messages) == 1 and "LD_PRELOAD" in messages[0] and "no C compiler" in messages[0]
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
    assert "binaries/x86_64-linux/Controller.so" in names
    assert "binaries/x86_64-linux/Controller.pythonfmu.so" not in names
