"""Regenerate the packaged MuJoCo model of the vehicle: `python -m quadjax mjcf`.

    python -m quadjax mjcf          # also: python -m quadjax.cli.mjcf

Writes `model_xml()` of the `paper` preset (`quadjax.report.mjcf`) to the packaged
`quadjax/assets/quadrotor.xml` (`ASSET_PATH`) and prints its path.
"""

from __future__ import annotations

import dataclasses
import sys

from quadjax.cli._tyro import parse
from quadjax.report.mjcf import write_asset

__all__ = ["Args", "main"]

PROG = "python -m quadjax mjcf"


@dataclasses.dataclass(frozen=True)
class Args:
    """The options of `python -m quadjax mjcf` (none)."""


def main(argv: list[str] | None = None) -> int:
    """Run `python -m quadjax mjcf`; returns the exit status."""
    parse(Args, argv, PROG, __doc__)
    print(f"wrote {write_asset()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
