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
