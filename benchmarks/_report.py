"""Shared helpers for benchmark scripts: machine description and RESULTS.md sections."""

from __future__ import annotations

import re
from pathlib import Path

from quadjax.utils import machine_description  # noqa: F401  (re-exported for the scripts)

RESULTS = Path(__file__).with_name("RESULTS.md")


def write_section(name: str, body: str) -> None:
    """Replace (or append) the section `name` of RESULTS.md, delimited by markers."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    header = ("# Benchmark results\n\nWritten by the scripts in `benchmarks/`; each section names the script, "
              "the command and the machine.\n")
    text = RESULTS.read_text() if RESULTS.exists() else header
    block = f"{start}\n{body.strip()}\n{end}"
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block + "\n"
    RESULTS.write_text(text)


def crashes_and_worst(metrics: dict, seeds: int) -> str:
    """"crashes/seeds | worst rmse" table cells of one evaluated case (`run_cases` metrics; the
    rmse over the seeds that did not crash, "-" if all did)."""
    worst = "-" if metrics["crashes"] == seeds else f"{metrics['rmse_worst_flown']:.3f}"
    return f"{metrics['crashes']}/{seeds} | {worst}"
