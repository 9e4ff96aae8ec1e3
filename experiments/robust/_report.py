"""The benchmarks' report helpers, pointed at this folder's RESULTS.md.

The investigations here record their tables as the benchmarks do (one marked section per
run configuration, replaced when it is run again), but in `experiments/robust/RESULTS.md`,
so that `benchmarks/RESULTS.md` holds only the benchmarks' current figures."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import benchmarks._report as _bench  # noqa: E402  (a namespace package: benchmarks/ has no __init__.py)
from benchmarks._report import crashes_and_worst, machine_description  # noqa: E402, F401  (re-exported)

RESULTS = Path(__file__).with_name("RESULTS.md")


def write_section(name: str, body: str) -> None:
    """Replace (or append) the section `name` of experiments/robust/RESULTS.md."""
    saved, _bench.RESULTS = _bench.RESULTS, RESULTS
    try:
        _bench.write_section(name, body)
    finally:
        _bench.RESULTS = saved
