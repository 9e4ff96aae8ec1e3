"""The `quadjax` command: every command it lists has a module with `main`, and bad input exits 2."""

import importlib

import pytest

from quadjax.cli import COMMANDS, main


def test_every_listed_command_has_a_main_and_a_help(capsys):
    for name in COMMANDS:
        assert callable(importlib.import_module(f"quadjax.cli.{name}").main), name
        with pytest.raises(SystemExit) as stop:
            main([name, "--help"])
        assert stop.value.code == 0 and capsys.readouterr().out.startswith("usage:"), name


def test_no_command_or_an_unknown_one_is_an_error_that_lists_the_commands(capsys):
    assert main([]) == 2
    assert main(["trian"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'trian'" in err and all(name in err for name in COMMANDS)
    assert main(["--help"]) == 0


def test_field_help_is_one_paragraph_not_the_source_lines():
    """A wrapped field docstring reads as one paragraph in `--help` (tyro alone keeps the
    source's line breaks of indented continuation lines); list items stay on their own lines."""
    from tyro._docstrings import get_field_docstring

    from quadjax.agents.config import RunConfig
    from quadjax.cli._tyro import _attribute_docstrings

    text = get_field_docstring(RunConfig, "init_from", ())  # what tyro shows for --run.init-from
    assert "networks and entropy temperature start this run" in text and "\n" not in text

    class Listed:
        x: int = 0
        """First line of a help text
        that goes on.

        - an item
        - another item"""

    assert _attribute_docstrings(Listed)["x"] == "First line of a help text that goes on.\n\n- an item\n- another item"


@pytest.mark.parametrize("command, shown, hidden", [
    ("refine", ("--run.seed", "--task.wind-range", "--vehicle.preset", "--refine.lr", "--eval.envs"), ("--sac.",)),
    ("distill", ("--distill.lr", "--task.wind-range", "--vehicle.preset", "--eval.envs"),
     ("--sac.", "--refine.", "--run.")),
])
def test_refine_and_distill_offer_only_the_fields_they_read(command, shown, hidden, capsys):
    with pytest.raises(SystemExit) as stop:
        main([command, "--help"])
    out = capsys.readouterr().out
    assert stop.value.code == 0
    assert all(flag in out for flag in shown), [flag for flag in shown if flag not in out]
    assert not [flag for flag in hidden if flag in out]
