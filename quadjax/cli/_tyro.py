"""The one way the commands read their command line: a frozen dataclass `Args` parsed by `tyro`.

Each command declares its options as a dataclass with a docstring under every field (the
field's help); `parse` turns the command's module docstring into the help's description and
returns the parsed `Args`. `--help` shows each option's type and default; a value tyro
cannot parse exits with status 2 and the reason, as argparse does."""

from __future__ import annotations

import argparse
import re
from collections.abc import Sequence
from typing import TypeVar

import tyro

from quadjax.agents.config import TrainConfig

__all__ = ["description", "parse", "describe", "parse_config"]

T = TypeVar("T")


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


def parse(args_type: type[T], argv: Sequence[str] | None, prog: str, doc: str | None) -> T:
    """`tyro.cli(args_type, args=argv, prog=prog, description=...)` with `doc` as the description."""
    return tyro.cli(args_type, args=argv, prog=prog, description=description(doc or ""))


def describe(parser: argparse.ArgumentParser, summary: str) -> str:
    """tyro's description: `summary`, the pre-parsed options' help, and how the fields read."""
    options = parser.format_help().split("\n\n", 1)[-1].strip()
    return (f"{summary}\n\n{options}\n\nThe options below set the starting config's fields (their defaults "
            f"shown are its values): tuples as separate words, booleans as --x / --no-x.")


def parse_config(default: TrainConfig, rest: list[str], prog: str, description: str) -> TrainConfig:
    """`default` with the field overrides in `rest` (tyro: `--sac.num-envs 512`), validated.
    A flag tyro cannot read ends the command with status 2 (tyro's own message); a value
    that fails `validate` raises ValueError naming the field."""
    config = tyro.cli(TrainConfig, default=default, args=rest, prog=prog, description=description)
    return config.validate()
