"""The orchestrate entry point."""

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
