"""The suite's own setup (tests/conftest.py): what it leaves behind on a user's machine."""

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def test_the_compilation_cache_the_suite_makes_is_removed_when_it_exits(tmp_path):
    """A process that loads conftest.py without a JAX_COMPILATION_CACHE_DIR of its own makes one in the
    temporary folder and removes it at exit: every run of the suite used to leave about 40 MB in /tmp."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["TMPDIR"] = str(tmp_path)
    code = ("import os, sys; sys.path.insert(0, sys.argv[1]); import conftest; "
            "print(os.environ['JAX_COMPILATION_CACHE_DIR'])")
    out = subprocess.run([sys.executable, "-c", code, str(TESTS)], env=env, capture_output=True, text=True,
                         timeout=120, check=True)
    made = Path(out.stdout.strip().splitlines()[-1])
    assert made.parent == tmp_path and made.name.startswith("quadjax-jax-cache-"), made
    assert not made.exists(), f"{made} was left behind"
    assert list(tmp_path.iterdir()) == []
