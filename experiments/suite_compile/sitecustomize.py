"""Log every JAX compile of every process to one file per process (see README.md).

Put this folder on PYTHONPATH: Python imports `sitecustomize` at start-up, in pytest's workers and
in the subprocesses the tests start. Each line: wall time, pid, the running test
(PYTEST_CURRENT_TEST, inherited by subprocesses) and JAX's log message."""

import logging
import os
import time

LOG_DIR = os.environ.get("SUITE_COMPILE_LOGS", "/tmp/suite_compile_logs")
os.makedirs(LOG_DIR, exist_ok=True)


class _Line(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        test = os.environ.get("PYTEST_CURRENT_TEST", "-")
        return f"{time.time():.1f}\t{os.getpid()}\t{test}\t{record.getMessage()}"


_handler = logging.FileHandler(os.path.join(LOG_DIR, f"{os.getpid()}.log"))
_handler.setFormatter(_Line())
for _name in ("jax._src.dispatch", "jax._src.interpreters.pxla", "jax._src.compiler", "jax._src.compilation_cache"):
    _logger = logging.getLogger(_name)
    _logger.addHandler(_handler)
    _logger.setLevel(logging.DEBUG)
os.environ.setdefault("JAX_LOG_COMPILES", "1")
