"""Regenerate the packaged MuJoCo model of the vehicle: `python -m quadjax mjcf`.

    python -m quadjax mjcf          # also: python -m quadjax.cli.mjcf

Writes `model_xml()` of the `paper` preset (`quadjax.report.mjcf`) to the packaged
`quadjax/assets/quadrotor.xml` (`ASSET_PATH`) and prints its path.
"""

from __future__ import annotations

import argparse
import sys

from quadjax.report.mjcf import write_asset

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The `python -m quadjax mjcf` command line (no options)."""
    return argparse.ArgumentParser(prog="python -m quadjax mjcf", description=__doc__.split("\n\n")[0],
                                   formatter_class=argparse.RawDescriptionHelpFormatter,
                                   epilog=__doc__.split("\n\n", 1)[1])


def main(argv: list[str] | None = None) -> int:
    """Run `python -m quadjax mjcf`; returns the exit status."""
    build_parser().parse_args(argv)
    print(f"wrote {write_asset()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
