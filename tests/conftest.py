"""Shared fixtures: the FMUs are built once per test session into a temporary directory."""

import pytest


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory):
    """``{model identifier: path}`` of freshly built FMUs (always validated by the tests)."""
    from orchestrator.build import build_all

    out = tmp_path_factory.mktemp("fmus")
    return {p.stem: p for p in build_all(out)}


@pytest.fixture(scope="session")
def thirdparty_fmus(tmp_path_factory):
    """FMUs written in plain pythonfmu style by the tests (not slewgear): FaultyLag, SineSource."""
    import subprocess
    import sys
    from pathlib import Path

    src = Path(__file__).with_name("thirdparty")
    out = tmp_path_factory.mktemp("thirdparty")
    paths = {}
    for script in ("faulty_lag.py", "sine_source.py"):
        code = ("import sys; from pythonfmu import FmuBuilder; "
                "FmuBuilder.build_FMU(sys.argv[1], dest=sys.argv[2], canGetAndSetFMUstate=False)")
        subprocess.run([sys.executable, "-c", code, str(src / script), str(out)], check=True,
                       cwd=out, capture_output=True)
    for fmu in out.glob("*.fmu"):
        paths[fmu.stem] = fmu
    return paths
