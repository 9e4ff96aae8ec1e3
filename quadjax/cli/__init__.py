"""The command-line tools: `quadjax COMMAND ...` (a console script) or `python -m quadjax COMMAND ...`.

Each command is a module here with `main(argv) -> int`; `python -m quadjax.train` and
`python -m quadjax.eval` are the same as `quadjax train` and `quadjax eval`. Nothing in
the library imports this package."""

from __future__ import annotations

import importlib
import sys

import quadjax

__all__ = ["COMMANDS", "main"]

COMMANDS = {
    "train": "train a policy with SAC (and refine it), or run a pipeline preset's stages: the main job",
    "eval": "evaluate a policy on the SPEC section 5 suite, with figures and videos",
    "refine": "refine a trained policy through the differentiable simulator",
    "distill": "distil a rotor-1 policy (or the baseline) into one any-rotor student through the symmetries",
    "scenarios": "the scenario report: every rotor, upsets, windy saddle, vehicle corners",
    "render": "render a flight offscreen with MuJoCo (GIF or MP4)",
    "mjcf": "regenerate the packaged MuJoCo model of the vehicle (quadjax/assets/quadrotor.xml)",
}
"""Command name -> one line of help; the code is in `quadjax.cli.<name>`."""


def _usage() -> str:
    width = max(map(len, COMMANDS))
    lines = [f"  {name:<{width}}  {text}" for name, text in COMMANDS.items()]
    return ("usage: quadjax COMMAND [ARGS...]   (or python -m quadjax COMMAND ...; quadjax --version)\n\n"
            "commands:\n" + "\n".join(lines) + "\n\n`quadjax COMMAND --help` lists a command's options.")


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit status (2: an unknown command)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        print(f"quadjax {quadjax.__version__}")
        return 0
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"error: unknown command {command!r}; choose from {', '.join(COMMANDS)}\n\n{_usage()}", file=sys.stderr)
        return 2
    return importlib.import_module(f"quadjax.cli.{command}").main(rest)
