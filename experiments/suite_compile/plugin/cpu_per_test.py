"""A pytest plugin that records each test's CPU time, its own and its subprocesses', one JSON line
per test in CPU_PER_TEST_DIR (default /tmp/cpu_per_test), one file per pytest process (see ../README.md).

    PYTHONPATH=$PWD/experiments/suite_compile/plugin python -m pytest -q -p cpu_per_test -p no:cacheprovider
    python experiments/suite_compile/plugin/cpu_per_test.py [DIR]

Subprocesses count once they have been waited for (`resource.RUSAGE_CHILDREN`): the training,
distributed and peers tests' processes and the notebooks' kernels, in the test that started them.
"""

from __future__ import annotations

import collections
import json
import os
import resource
import sys
import time
from pathlib import Path

import pytest

OUT = Path(os.environ.get("CPU_PER_TEST_DIR", "/tmp/cpu_per_test"))


def _cpu() -> tuple[float, float]:
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Setup, call and teardown of one test, timed together."""
    own0, children0 = _cpu()
    t0 = time.perf_counter()
    yield
    own1, children1 = _cpu()
    OUT.mkdir(parents=True, exist_ok=True)
    with (OUT / f"{os.getpid()}.jsonl").open("a") as f:
        f.write(json.dumps({"test": item.nodeid, "own": own1 - own0, "children": children1 - children0,
                            "wall": time.perf_counter() - t0}) + "\n")


def main(out: Path) -> None:
    """Print the CPU seconds by test file, then the 30 tests that used the most."""
    rows = [json.loads(line) for path in out.glob("*.jsonl") for line in path.read_text().splitlines()]
    by_file: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0.0, 0.0, 0])
    for r in rows:
        acc = by_file[r["test"].split("::")[0]]
        acc[0] += r["own"]
        acc[1] += r["children"]
        acc[2] += r["wall"]
        acc[3] += 1
    print(f"{len(rows)} tests, {sum(r['own'] + r['children'] for r in rows):.1f} CPU s\n")
    print("  CPU s   own s  subprocesses s  wall s  tests  file")
    for name, (own, children, wall, n) in sorted(by_file.items(), key=lambda kv: -(kv[1][0] + kv[1][1])):
        print(f"{own + children:7.1f} {own:7.1f} {children:15.1f} {wall:7.1f} {n:6d}  {name}")
    print("\n  CPU s  wall s  test")
    for r in sorted(rows, key=lambda r: -(r["own"] + r["children"]))[:30]:
        print(f"{r['own'] + r['children']:7.1f} {r['wall']:7.1f}  {r['test']}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else OUT)
