"""Shared fixtures: golden cases, a float64 context, and an x64 leak guard.

Compile time dominates this suite on a small CPU machine. Unless the environment sets
`QUADJAX_TEST_XLA_OPT=1` (or XLA_FLAGS already chooses a backend optimisation level),
the tests run XLA's CPU backend at optimisation level 0: compiles get 3 to 6 times
faster (the env reset, full of PRNG draws, 8.5 s -> 1.4 s), runtimes about 5 times
slower, and the floating-point semantics are the same (no fast-math either way).
This must be set before JAX creates its CPU backend, hence at import time here.
"""

from __future__ import annotations

import atexit
import importlib.util
import os
import shutil
import sys
import tempfile

if os.environ.get("QUADJAX_TEST_XLA_OPT", "0") != "1" and "xla_backend_optimization_level" not in os.environ.get(
        "XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()


def _run_folder(prefix: str) -> str:
    """A new temporary folder, removed when the process that made it (pytest's controller) exits."""
    path = tempfile.mkdtemp(prefix=prefix)
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    return path


# A persistent compilation cache shared by this test session, its xdist workers (pytest
# loads this file in the controller before it starts them, and they inherit the
# environment) and the subprocesses the tests start: the trainer tests compile the same
# programs in several processes (a run, the same run killed and resumed), which then
# compile once. The folder goes when the run ends (about 40 MB a whole run); a
# JAX_COMPILATION_CACHE_DIR set beforehand is used as it is and kept (a developer's cache across runs).
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _run_folder("quadjax-jax-cache-")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")


def _installed_without_bytecode() -> bool:
    """Whether the installed packages came without bytecode (uv compiles none unless asked; pip does),
    judged by JAX's `__init__` (found, not imported): no bytecode in the `__pycache__` beside it."""
    folder, name = os.path.split(importlib.util.find_spec("jax").origin)
    pyc = f"{os.path.splitext(name)[0]}.{sys.implementation.cache_tag}.pyc"
    return not os.path.exists(os.path.join(folder, "__pycache__", pyc))


# Python's bytecode, shared the same way. Where PYTHONDONTWRITEBYTECODE is set (this project's
# machines set it) and the packages were installed without bytecode, every one of the suite's twenty
# or so Python processes (the workers, the training and peers subprocesses, the notebooks' kernels)
# compiled the same sources again: 3 to 7 CPU seconds each. Then the suite's processes keep their
# bytecode in a folder of the run's (PYTHONPYCACHEPREFIX), which goes when the run ends: nothing is
# written beside the sources. A PYTHONPYCACHEPREFIX set beforehand is left alone.
if (os.environ.get("PYTHONDONTWRITEBYTECODE") and "PYTHONPYCACHEPREFIX" not in os.environ
        and _installed_without_bytecode()):
    os.environ["PYTHONPYCACHEPREFIX"] = _run_folder("quadjax-pycache-")
    del os.environ["PYTHONDONTWRITEBYTECODE"]
    # This process too, from here on (its imports below, JAX's among them, are then ready for the workers).
    sys.pycache_prefix, sys.dont_write_bytecode = os.environ["PYTHONPYCACHEPREFIX"], False

import gc  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402
from helpers import GOLDEN_CASES, load_golden  # noqa: E402

# Python's cyclic garbage collector, tuned for this suite's long-lived processes (the xdist
# workers): at the default thresholds (700, 10, 10) a full collection rescans the whole heap,
# JAX's caches of traced programs included, each time it has grown by a quarter, and tracing
# allocates fast. What was imported so far lives as long as the process (frozen: never rescanned),
# and collections run less often. Measured with experiments/gc_time over the whole suite (two
# workers, 2-core AVX2 EPYC): 34.9 s of the workers' 725 s CPU in the collector at the defaults,
# 9.5 s of 692 s with these; peak memory 2.8 and 3.1 GB, then 3.0 and 3.1 GB.
gc.freeze()
gc.set_threshold(10_000, 20, 100)


@pytest.fixture(scope="session")
def golden() -> dict[str, dict]:
    """All six golden cases of tests/data/golden, by name."""
    return {name: load_golden(name) for name in GOLDEN_CASES}


@pytest.fixture
def x64():
    """Run the test body with 64-bit JAX types; restored afterwards (thread-local config)."""
    with jax.enable_x64(True):
        assert jnp.zeros(()).dtype == jnp.float64
        yield


@pytest.fixture(autouse=True)
def _no_x64_leak():
    """Every test must start and end in JAX's default 32-bit mode."""
    assert jnp.zeros(()).dtype == jnp.float32, "x64 leaked into this test from an earlier one"
    yield
    assert jnp.zeros(()).dtype == jnp.float32, "this test left x64 enabled"


# Files measured slowest (pytest --durations), started first: with xdist's file-by-file
# scheduling a slow file left to the end runs alone on one worker while the others idle.
SLOW_FILES_FIRST = ("test_refine.py", "test_train.py", "test_distributed.py", "test_peers.py", "test_pins.py",
                    "test_notebooks.py", "test_robust.py", "test_gym.py", "test_brax_interop.py", "test_eval.py")


def pytest_collection_modifyitems(items: list) -> None:
    rank = {name: i for i, name in enumerate(SLOW_FILES_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: order inside a file is kept
