"""The one way the commands read their command line: a frozen dataclass `Args` parsed by `tyro`.

Each command declares its options as a dataclass with a docstring under every field (the
field's help); `parse` turns the command's module docstring into the help's description and
returns the parsed `Args`. `--help` shows each option's type and default; a value tyro
cannot parse exits with status 2 and the reason, as argparse does."""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import typing
import warnings
from collections.abc import Mapping, Sequence
from typing import Annotated, Any, TypeVar

import tyro
import tyro._docstrings

from quadjax.agents.config import RENAMED_FIELDS, TrainConfig

__all__ = ["description", "parse", "describe", "parse_config", "parse_options", "refuse_renamed", "VehiclePreset"]

T = TypeVar("T")

VehiclePreset = Annotated[str, tyro.conf.arg(name="vehicle.preset")]
"""A command's vehicle preset (quadjax.sim.params.PRESETS), read as `--vehicle.preset`: the flag of
the training config's `vehicle.preset`, so that one name means it in every command."""


_TYRO_PARSE = getattr(tyro._docstrings, "parse_docstring_from_object", None)


def _attribute_docstrings(obj: object, _parse=_TYRO_PARSE) -> dict[str, str]:
    """tyro's field help with each docstring's lines joined into paragraphs first (blank lines
    and list items kept). tyro 1.0 joins a field docstring's lines only where a line starts
    with a letter, and docstring_parser hands it the continuation lines still indented:
    without this every wrapped field help keeps its source line breaks in `--help`."""
    return {name: re.sub(r"(?<!\n)\n(?!\n|[-*] |\d+\. )", " ", inspect.cleandoc(text))
            for name, text in _parse(obj).items()}


if _TYRO_PARSE is not None:  # a tyro without it reads docstrings its own way (tests/test_cli.py checks the help)
    tyro._docstrings.parse_docstring_from_object = _attribute_docstrings


def description(doc: str) -> str:
    """`doc` with each prose paragraph on one line (tyro wraps it to the terminal), indented
    lines (examples, lists) kept as they are."""
    out: list[str] = []
    for block in re.split(r"\n\s*\n", doc.strip("\n")):
        lines = block.split("\n")
        if any(line.startswith(" ") for line in lines):
            out.append(block)
        else:
            out.append(" ".join(line.strip() for line in lines))
    return "\n\n".join(out)


def _cli(args_type: type[T], **kwargs: Any) -> T:
    """`tyro.cli` without its warning that a default's type is not the field's: a config file's
    `num_envs = "many"` reaches tyro as a default, and `validate` names the field and the rule
    after parsing (an override on the command line may replace the value first)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"The field .* is annotated with type", category=UserWarning)
        return tyro.cli(args_type, **kwargs)


def parse(args_type: type[T], argv: Sequence[str] | None, prog: str, doc: str | None) -> T:
    """`tyro.cli(args_type, args=argv, prog=prog, description=...)` with `doc` as the description."""
    return _cli(args_type, args=argv, prog=prog, description=description(doc or ""))


def describe(parser: argparse.ArgumentParser, summary: str, start: str) -> str:
    """tyro's description: `summary`, the pre-parsed options' help, and how the fields read;
    `start` names the config whose values the defaults show ("the paper_hover preset")."""
    options = parser.format_help().split("\n\n", 1)[-1].strip()
    return (f"{summary}\n\n{options}\n\nThe options below set the starting config's fields; the defaults "
            f"shown are {start}'s values. Tuples as separate words, booleans as --x / --no-x.")


def refuse_renamed(rest: Sequence[str]) -> None:
    """Raise ValueError for a flag by a renamed field's old name (`--eval.envs`), naming its new
    one (`RENAMED_FIELDS`): tyro would only say it does not know the flag."""
    for arg in rest:
        flag = arg.split("=", 1)[0]
        old = flag[2:].replace("-", "_") if flag.startswith("--") else ""
        if old in RENAMED_FIELDS:
            raise ValueError(f"{flag} is now --{RENAMED_FIELDS[old].replace('_', '-')}")


def parse_config(default: TrainConfig, rest: list[str], prog: str, description: str,
                 groups: Sequence[str] | None = None, num_processes: int = 1,
                 only: Mapping[str, Sequence[str]] | None = None) -> TrainConfig:
    """`default` with the field overrides in `rest` (tyro: `--sac.num-envs 512`), validated
    for a run over `num_processes` processes (the training command's `--num-processes`).
    `groups` limits the options (and `--help`) to those concerns of the config ("task",
    "refine"), for a command that uses only them, and `only` to some fields of a group
    (`parse_options`); None offers every field. A flag tyro
    cannot read ends the command with status 2 (tyro's own message); a value that fails
    `validate` raises ValueError naming the field, and a renamed field's old flag one naming
    its new flag."""
    if groups is None:
        refuse_renamed(rest)  # (parse_options makes the check itself)
        config = _cli(TrainConfig, default=default, args=rest, prog=prog, description=description)
        return config.validate(num_processes=num_processes)
    return parse_options(default, rest, prog, description, groups, only=only)[0]


def _fields_of(value: Any, names: Sequence[str]) -> Any:
    """`value` (a config group) as a dataclass of its fields `names` alone, with their types,
    help and values: what a command offers of a group it reads only in part."""
    cls = type(value)
    hints, helps = typing.get_type_hints(cls), _attribute_docstrings(cls) if _TYRO_PARSE else {}
    unknown = [name for name in names if name not in hints]
    if unknown:
        raise ValueError(f"{cls.__name__} has no fields {unknown}")
    part = dataclasses.make_dataclass(
        cls.__name__, [(name, Annotated[hints[name], tyro.conf.arg(help=helps.get(name))],
                        dataclasses.field(default=getattr(value, name))) for name in names], frozen=True)
    part.__doc__ = f"{inspect.cleandoc(cls.__doc__ or '')} This command reads only the fields below.".strip()
    return part(**{name: getattr(value, name) for name in names})


def parse_options(default: TrainConfig, rest: list[str], prog: str, description: str, groups: Sequence[str],
                  extra: Mapping[str, Any] | None = None,
                  only: Mapping[str, Sequence[str]] | None = None) -> tuple[TrainConfig, dict[str, Any]]:
    """(`default` with `rest`'s overrides of the config groups in `groups`, validated; the
    parsed `extra` options). `extra` maps an option group's name to its default dataclass
    (`{"distill": DistillConfig()}`, read as `--distill.FIELD`); the groups not named keep
    `default`'s values and are not offered. `only` maps a group to the fields of it offered
    (`{"eval": ("seeds", "duration")}`), for a command that reads no others; every field where
    a group is not in it. A renamed field's old flag raises ValueError (`refuse_renamed`)."""
    refuse_renamed(rest)
    extra, only = dict(extra or {}), dict(only or {})
    values = {**extra, **{group: getattr(default, group) for group in groups}}
    values.update({group: _fields_of(values[group], names) for group, names in only.items()})
    options = dataclasses.make_dataclass(
        "Options", [(name, type(value), dataclasses.field(default=value)) for name, value in values.items()],
        frozen=True)
    parsed = _cli(options, default=options(**values), args=rest, prog=prog, description=description)
    chosen = {group: getattr(parsed, group) for group in groups}
    chosen.update({group: dataclasses.replace(getattr(default, group), **{name: getattr(chosen[group], name)
                                                                          for name in names})
                   for group, names in only.items()})
    config = default.replace(**chosen).validate()
    return config, {name: getattr(parsed, name) for name in extra}
