"""The `quadjax` command: every command it lists has a module with `main`, bad input exits 2, and the
training commands the docs show are accepted as written."""

import dataclasses
import importlib
import re
import shlex
from pathlib import Path

import pytest

import quadjax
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
    capsys.readouterr()
    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"quadjax {quadjax.__version__}\n"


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


def test_the_vehicle_preset_is_one_flag_in_every_command(capsys):
    """`--vehicle.preset` (the training config's `vehicle.preset`) in the commands that fly a vehicle."""
    for command in ("train", "refine", "distill", "eval", "render", "scenarios"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        out = capsys.readouterr().out
        assert re.search(r"^[\W]*--vehicle\.preset\b", out, re.MULTILINE), command
        assert "--vehicle-preset" not in out, command


@pytest.mark.parametrize("command, shown, hidden", [
    ("refine", ("--run.seed", "--task.wind-range", "--vehicle.preset", "--refine.lr", "--eval.seeds",
                "--eval.stop-on-pass", "the paper_hover preset's values"),
     ("--sac.", "--run.total-steps", "--run.tensorboard", "--run.cpu-devices", "--eval.every", "--run.num-seeds",
      "--run.population-split")),
    ("distill", ("--distill.lr", "--task.wind-range", "--vehicle.preset", "--eval.seeds", "--eval.duration",
                 "the any_rotor_hover preset's values"),
     ("--sac.", "--refine.", "--run.", "--eval.every", "--eval.stop-on-pass", "--eval.pass-rmse")),
])
def test_refine_and_distill_offer_only_the_fields_they_read(command, shown, hidden, capsys):
    with pytest.raises(SystemExit) as stop:
        main([command, "--help"])
    raw = capsys.readouterr().out
    out = " ".join(raw.split())  # the help's words, unwrapped
    assert stop.value.code == 0
    assert all(flag in out for flag in shown), [flag for flag in shown if flag not in out]
    # No option line of a hidden flag (a field's help may still name one in its text).
    offered = [flag for flag in hidden if re.search(rf"^[\W]*(?<!`){re.escape(flag)}", raw, re.MULTILINE)]
    assert not offered, offered


def test_a_group_offered_in_part_sets_its_fields_and_keeps_the_others(capsys):
    """`parse_options(..., only=...)`: the offered fields of a group take their flags, its other
    fields keep the starting config's values, and a flag of a field not offered is refused."""
    from quadjax.agents.config import load_preset
    from quadjax.cli._tyro import parse_options

    start = load_preset("quick")
    only = {"run": ("seed",), "eval": ("seeds", "duration")}
    config, _ = parse_options(start, ["--run.seed", "7", "--eval.seeds", "8"], "prog", "", ("run", "eval"), only=only)
    assert (config.run.seed, config.eval.seeds) == (7, 8)
    assert dataclasses.replace(config.run, seed=start.run.seed) == start.run
    assert dataclasses.replace(config.eval, seeds=start.eval.seeds) == start.eval
    with pytest.raises(SystemExit) as stop:
        parse_options(start, ["--run.total-steps", "5"], "prog", "", ("run", "eval"), only=only)
    assert stop.value.code == 2 and "total-steps" in capsys.readouterr().err


# -- The training commands the docs show --------------------------------------------------------
ROOT = Path(__file__).resolve().parents[1]
DOCUMENTED = ["README.md", "docs/*.md", "policies/*.md", "quadjax/cli/train.py", "train/pipelines/*.toml"]
"""Where a user copies a `python -m quadjax.train` command from."""
PLACEHOLDERS = {"RUN_DIR/config.json": "experiments/tracking/tracking.config.json",
                "RUN_DIR": "policies/tracking.networks.msgpack", "NAME": "robust"}
"""A documented placeholder and a file of the repository that stands in for it (a saved config;
a checkpoint of networks; a pipeline preset)."""
TRAIN_COMMAND = re.compile(r"python -m quadjax\.train((?:[ \t]+[^\s`|#][^\s`|]*)*)")


def _documented_training_commands() -> list[tuple[str, list[str]]]:
    """(file, arguments) of every `python -m quadjax.train ...` in the docs, continuation lines
    joined, a trailing comment or the end of its code span ending it."""
    found = []
    for pattern in DOCUMENTED:
        for path in sorted(ROOT.glob(pattern)):
            text = re.sub(r"\\{1,2}\n\s*", " ", path.read_text())
            shell = dict(re.findall(r'^([A-Z][A-Z_]*)="([^"]*)"', text, re.MULTILINE))  # ONE="--run.num-seeds 1"
            for match in TRAIN_COMMAND.finditer(text):
                args = []
                for arg in shlex.split(match.group(1)):
                    if arg.startswith("$") and arg[1:] in shell:
                        args += shlex.split(shell[arg[1:]])
                    elif arg != "&":  # started in the background beside the next command
                        args.append(PLACEHOLDERS.get(arg, arg))
                found.append((str(path.relative_to(ROOT)), args))
    return found


def test_the_documented_training_commands_parse_and_validate(capsys):
    """Every training command the docs show, given `--dry-run`, is accepted (flags, values,
    presets and the rules across fields): what a user copies runs. `--help` and `--resume` of
    a run directory are left out (nothing to resolve; no run to resume)."""
    from quadjax.cli.train import main as train_main

    commands = _documented_training_commands()
    assert len(commands) >= 20, commands  # the README's and docs' commands were found
    failed = []
    for where, args in commands:
        if "--help" in args or "--resume" in args or "..." in args:  # "...": the docs' "and so on"
            continue
        try:
            status = train_main([*args, "--dry-run"])
        except SystemExit as stop:  # tyro's own errors (an unknown flag, a value it cannot read)
            status = stop.code
        err = capsys.readouterr().err
        if status != 0:
            failed.append(f"{where}: python -m quadjax.train {shlex.join(args)}\n    {err.strip()[-300:]}")
    assert not failed, "documented commands that fail:\n" + "\n".join(failed)
