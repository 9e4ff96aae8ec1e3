"""A pytest plugin that times Python's cyclic garbage collector in each test process (see README.md).

    PYTHONPATH=$PWD/experiments/gc_time python -m pytest -p gc_timer -n 0 tests/test_train.py
    QUADJAX_GC_THRESHOLDS=700,10,10 PYTHONPATH=... python -m pytest -p gc_timer ...   # Python's defaults

Each process appends one line to /tmp/gc_timer.txt at exit: seconds in the collector, the process's
CPU seconds, the collections and their seconds by generation, and its peak memory.
"""

from __future__ import annotations

import atexit
import gc
import os
import resource
import time

_clock = {"start": 0.0}
_counts, _seconds = [0, 0, 0], [0.0, 0.0, 0.0]
_cpu_at_start = time.process_time()


def _timer(phase: str, info: dict) -> None:
    if phase == "start":
        _clock["start"] = time.perf_counter()
    else:
        generation = info["generation"]
        _counts[generation] += 1
        _seconds[generation] += time.perf_counter() - _clock["start"]


def pytest_configure(config) -> None:
    """After tests/conftest.py (loaded first) has tuned the collector: QUADJAX_GC_THRESHOLDS
    puts other thresholds back (and unfreezes), to measure them."""
    if thresholds := os.environ.get("QUADJAX_GC_THRESHOLDS"):
        gc.unfreeze()
        gc.set_threshold(*(int(t) for t in thresholds.split(",")))


@atexit.register
def _report() -> None:
    with open("/tmp/gc_timer.txt", "a") as f:
        f.write(f"pid {os.getpid()} thresholds {gc.get_threshold()}: {sum(_seconds):.1f} s collecting of "
                f"{time.process_time() - _cpu_at_start:.1f} s CPU; collections {_counts}, "
                f"seconds {[round(s, 1) for s in _seconds]}; peak RSS "
                f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.2f} GB\n")


gc.callbacks.append(_timer)
