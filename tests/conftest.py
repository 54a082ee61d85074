"""Shared fixtures: the FMUs are built once per test session into a temporary directory."""

import pytest


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory):
    """``{model identifier: path}`` of freshly built FMUs (always validated by the tests)."""
    from orchestrator.build import build_all

    out = tmp_path_factory.mktemp("fmus")
    return {p.stem: p for p in build_all(out)}
