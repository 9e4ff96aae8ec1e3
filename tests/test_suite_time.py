"""benchmarks/suite_time.py's reading of pytest's output and its report (the benchmark itself runs
the whole suite on a fresh clone: not a test)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "suite_time.py"


@pytest.fixture(scope="module")
def suite_time():
    spec = importlib.util.spec_from_file_location("suite_time", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_reads_the_last_pytest_summary_line(suite_time):
    quiet = "....s.. [100%]\n-- Docs: https://docs.pytest.org\n368 passed, 2 skipped in 621.31s (0:10:21)\n\nreal 10m"
    assert suite_time.pytest_summary(quiet) == ({"passed": 368, "skipped": 2}, 621.31)
    failed = ("===== 1 failed, 367 passed, 2 skipped, 3 warnings in 596.20s (0:09:56) =====\n")
    assert suite_time.pytest_summary("3 passed in 1.00s\n" + failed) == (
        {"failed": 1, "passed": 367, "skipped": 2, "warnings": 3}, 596.2)
    with pytest.raises(ValueError, match="no pytest summary line"):
        suite_time.pytest_summary("Collecting jax\nERROR: No matching distribution found for jax<0.10\n")


def test_the_report_judges_each_run_by_the_whole_command(suite_time):
    run = dict(date="2026-12-25 06:00", commit="abc1234", returncode=0, wall_s=590.4, pytest_s=510.0,
               install_s=80.4, cpu_s=1100.0, counts={"passed": 368, "skipped": 2}, probe_before_s=13.1,
               probe_after_s=19.9)
    slow = {**run, "wall_s": 700.0, "pytest_s": 620.0}
    broken = {**run, "returncode": 1, "counts": {"failed": 1, "passed": 367}}
    text = suite_time.report([run, slow, broken], "a test machine")
    rows = [line for line in text.splitlines() if line.startswith("| 2026")]
    assert rows[0].endswith("| 368 passed, 2 skipped | 13.1, 19.9 | yes |")
    assert "| 80 | 510.0 | 590 | 1100 |" in rows[0]
    assert rows[1].endswith("| no |") and rows[2].endswith("| no (exit 1) |")
    assert "Machine: a test machine" in text and "median 590 s, worst 700 s" in text
    assert "median" not in suite_time.report([run], "a test machine")
