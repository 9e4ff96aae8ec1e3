"""The `quadjax` command: every command it lists has a module with `main`, bad input exits 2, and the
commands the docs show are accepted as written (the training commands with `--dry-run`, the other
tools' options as each tool reads them)."""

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


# -- The commands the docs show --------------------------------------------------------------
ROOT = Path(__file__).resolve().parents[1]
DOCUMENTED = ["README.md", "docs/*.md", "policies/*.md", "quadjax/cli/*.py", "train/pipelines/*.toml",
              "experiments/*/README.md"]
"""Where a user copies a command from."""
PLACEHOLDERS = {"RUN_DIR/config.json": "experiments/tracking/tracking.config.json",
                "RUN_DIR": "policies/tracking.networks.msgpack", "NAME": "robust", "FILE": "policies/paper_hover.npz",
                "FILE_OR_RUN": "policies/paper_hover.npz", "N": "1"}
"""A documented placeholder and a file of the repository (or a value) that stands in for it (a saved
config; a checkpoint of networks; a pipeline preset; a policy; a seed)."""
_ARGS = r"((?:[ \t]+[^\s`|#\"'][^\s`|\"']*)*)"
TRAIN_COMMAND = re.compile(r"python -m quadjax\.train" + _ARGS)
TOOL_COMMAND = re.compile(r"python -m quadjax[. ](eval|scenarios|render|refine|distill|mjcf)\b" + _ARGS)
"""`python -m quadjax.eval ...` or `python -m quadjax eval ...` (and the other tools): tool, arguments."""
STAND_INS = {"eval": {"--policy": "policies/paper_hover.npz"}, "scenarios": {"--policy": "policies/robust.npz"},
             "render": {"--policy": "baseline", "--out": "flight.gif"}}
"""The required options of a tool and a value for each, for a mention that leaves them out (the
docs' `python -m quadjax.eval --seed N` names a flag, not a whole command)."""


def _documented_commands(pattern: re.Pattern) -> list[tuple[str, str, list[str]]]:
    """(file, tool, arguments) of every command matching `pattern` in the docs (a `TOOL_COMMAND`
    names its tool in its first group; a `TRAIN_COMMAND` is "train"), continuation lines joined,
    a trailing comment or the end of its code span or string ending it."""
    found = []
    for glob in DOCUMENTED:
        for path in sorted(ROOT.glob(glob)):
            text = re.sub(r"\\{1,2}\n\s*", " ", path.read_text())
            shell = dict(re.findall(r'^([A-Z][A-Z_]*)="([^"]*)"', text, re.MULTILINE))  # ONE="--run.num-seeds 1"
            for match in pattern.finditer(text):
                tool, words = ("train", match.group(1)) if pattern.groups == 1 else match.groups()
                args = []
                for arg in shlex.split(words):
                    if arg.startswith("$") and arg[1:] in shell:
                        args += shlex.split(shell[arg[1:]])
                    elif arg != "&":  # started in the background beside the next command
                        args.append(PLACEHOLDERS.get(arg, arg))
                found.append((str(path.relative_to(ROOT)), tool, args))
    return found


def _documented_training_commands() -> list[tuple[str, list[str]]]:
    """(file, arguments) of every `python -m quadjax.train ...` in the docs."""
    return [(where, args) for where, _, args in _documented_commands(TRAIN_COMMAND)]


def _read_options(tool: str, args: list[str]) -> None:
    """Read a documented command's options as `tool` reads them, without running it: its own
    options, then the config fields it offers (on the preset the command names, else its
    default; refine's start from a run or file is stood in for by that preset)."""
    from quadjax.agents.config import DEFAULT_PRESET, load_preset
    from quadjax.agents.distill import DistillConfig
    from quadjax.cli import distill, refine
    from quadjax.cli._tyro import parse, parse_options

    if tool in ("refine", "distill"):
        module = refine if tool == "refine" else distill
        known, rest = module.build_parser().parse_known_args(args)
        start = load_preset(known.preset or (DEFAULT_PRESET if tool == "refine" else "any_rotor_hover"))
        extra = {"distill": DistillConfig()} if tool == "distill" else None
        parse_options(start, rest, module.PROG, "", module.GROUPS, extra, only=module.FIELDS)
    else:
        module = importlib.import_module(f"quadjax.cli.{tool}")
        given = {arg.split("=")[0] for arg in args}
        stand_ins = [word for flag, value in STAND_INS.get(tool, {}).items() if flag not in given
                     for word in (flag, value)]
        parse(module.Args, [*args, *stand_ins], module.PROG, module.__doc__)


def test_the_documented_commands_of_the_other_tools_read_their_options(capsys):
    """Every eval, scenarios, render, refine and distill command the docs show is read
    without an error (its flags, their values, its preset and the config's rules): a renamed
    or mistyped flag in the docs fails here. Left out: `--help` (it prints and exits), a bare name
    (no options: a mention, not a command) and a template of the code (`{run_dir}`)."""
    commands = [c for c in _documented_commands(TOOL_COMMAND)
                if c[2] and "--help" not in c[2] and "..." not in c[2] and not any("{" in a for a in c[2])]
    assert {tool for _, tool, _ in commands} == {"eval", "scenarios", "render", "refine", "distill"}  # mjcf: no options
    assert len(commands) >= 30, commands
    failed = []
    for where, tool, args in commands:
        try:
            _read_options(tool, args)
        except SystemExit as stop:  # tyro's own errors (an unknown flag, a value it cannot read)
            failed.append(f"{where}: {tool} {shlex.join(args)}: exit {stop.code}\n    "
                          f"{' '.join(capsys.readouterr().err.split())[-300:]}")
        except ValueError as err:
            failed.append(f"{where}: {tool} {shlex.join(args)}: {err}")
    assert not failed, "documented commands that fail:\n" + "\n".join(failed)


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
