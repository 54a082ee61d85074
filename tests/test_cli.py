"""The orchestrate entry point."""

import pytest

from orchestrator.cli import main


def test_help_lists_commands(capsys):
    assert main(["--help"]) == 0
    assert "cases" in capsys.readouterr().out


def test_unknown_command_is_usage_error(capsys):
    assert main(["frobnicate"]) == 2
    assert "invalid choice" in capsys.readouterr().err


def test_cases_help(capsys):
    assert main(["cases", "--help"]) == 0
    assert "--structure" in capsys.readouterr().out


def test_cases_bad_option(capsys):
    assert main(["cases", "--drive", "steam"]) == 2


def test_cases_help_names_the_orchestrate_subcommand(capsys):
    """Issue 12 item 22: not ``usage: python -m slewgear.reference``."""
    assert main(["cases", "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: orchestrate cases") and "python -m" not in out


@pytest.mark.parametrize("typo, meant", [("rn", "run"), ("optimise", "optimize"),
                                         ("gera", "gear"), ("refrence", "reference")])
def test_a_mistyped_command_gets_did_you_mean(capsys, typo, meant):
    assert main([typo, "scenarios/x.json"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert f"invalid choice: {typo!r}" in err and f"did you mean {meant!r}" in err


def test_an_unrelated_word_lists_the_commands(capsys):
    assert main(["xyzzy"]) == 2
    err = capsys.readouterr().err
    assert "did you mean" not in err and "expected one of run, reference" in err


def test_version_names_the_tools(capsys):
    """Issue 17: --version prints slewgear's version and those of fmpy, pythonfmu, numpy."""
    assert main(["--version"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("slewgear ") and all(n in out for n in ("fmpy", "pythonfmu", "numpy"))


def test_scenarios_lists_the_shipped_ones(capsys):
    from orchestrator.shipped import shipped_scenarios

    assert main(["scenarios"]) == 0
    listed = [line.split()[0] for line in capsys.readouterr().out.splitlines()]
    assert listed == sorted(shipped_scenarios()) and "single_beam_optimal" in listed


def test_a_shipped_scenario_is_found_by_name_from_any_directory(tmp_path, monkeypatch,
                                                                built_fmus):
    from orchestrator.scenario import load_scenario
    from orchestrator.shipped import shipped_scenarios

    monkeypatch.chdir(tmp_path)  # no such file here: the name means the shipped scenario
    sc = load_scenario("single_beam_general", resolve_fmu=built_fmus.__getitem__)
    assert sc.source == shipped_scenarios()["single_beam_general"].resolve()
    (tmp_path / "single_beam_general.json").write_text("{}")  # a local file wins
    with pytest.raises(Exception, match="single_beam_general.json"):
        load_scenario("single_beam_general.json", resolve_fmu=built_fmus.__getitem__)
