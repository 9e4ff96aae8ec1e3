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


def test_without_bytecode_the_suites_processes_share_theirs_in_a_folder_removed_at_exit(tmp_path):
    """Where PYTHONDONTWRITEBYTECODE is set and the packages came without bytecode (uv's install),
    conftest.py gives the processes the suite starts one bytecode folder (PYTHONPYCACHEPREFIX) in the
    temporary folder: a child process writes its bytecode there, and the folder goes at exit."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPYCACHEPREFIX"}
    env.update(TMPDIR=str(tmp_path), PYTHONDONTWRITEBYTECODE="1")
    code = ("import os, subprocess, sys; sys.path.insert(0, sys.argv[1]); import conftest; "
            "prefix = os.environ.get('PYTHONPYCACHEPREFIX'); "
            "mime = lambda: sum(1 for d, _, files in os.walk(prefix) for f in files "
            "                   if d.endswith(os.path.join('email', 'mime')) and f.startswith('text.')) "
            "               if prefix else 0; "
            "before = mime(); "
            "subprocess.run([sys.executable, '-c', 'import email.mime.text'], check=True); "
            "print(prefix, 'PYTHONDONTWRITEBYTECODE' in os.environ, conftest._installed_without_bytecode(), "
            "int(before == 0 and mime() == 1))")
    out = subprocess.run([sys.executable, "-c", code, str(TESTS)], env=env, capture_output=True, text=True,
                         timeout=120, check=True)
    prefix, still_set, without, written = out.stdout.split()[-4:]
    if without == "False":  # bytecode installed beside the sources (pip): conftest leaves Python's settings alone
        assert prefix == "None" and still_set == "True"
        return
    made = Path(prefix)
    assert made.parent == tmp_path and made.name.startswith("quadjax-pycache-"), made
    assert still_set == "False" and written == "1"  # the child wrote its bytecode of email.mime.text there
    assert not made.exists(), f"{made} was left behind"
