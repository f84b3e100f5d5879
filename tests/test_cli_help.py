"""``hmpc --help`` names every command with its help line; each command's help has an example."""

from __future__ import annotations

import pytest

from hmpc.cli import COMMANDS, main


def _help(capsys, argv: list[str]) -> str:
    """``hmpc argv`` where argv asks for help: exit status 0, the text with spaces collapsed
    (argparse wraps long help lines at the terminal's width)."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 0
    return " ".join(capsys.readouterr().out.split())


def test_every_command_is_registered_once():
    names = [c.name for c in COMMANDS]
    assert len(names) == len(set(names))
    assert set(names) >= {
        "collect",
        "train",
        "demo",
        "select",
        "table1",
        "evaluate",
        "decisions",
        "check-scenarios",
        "render",
        "sysid",
        "sysid-record",
        "sysid-convert",
        "sweep",
    }
    helps = [c.help for c in COMMANDS]
    assert all(helps) and len(helps) == len(set(helps)), "each command its own help line"


def test_top_level_help_lists_each_command_with_its_help_line(capsys):
    text = _help(capsys, ["--help"])
    for command in COMMANDS:
        assert f"{command.name} {' '.join(command.help.split())}" in text, command.name


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: c.name)
def test_command_help_shows_an_example(capsys, command):
    assert command.example.startswith(f"hmpc {command.name} ")
    text = _help(capsys, [command.name, "--help"])
    assert f"example: {command.example}" in text
