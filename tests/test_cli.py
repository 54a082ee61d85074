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
