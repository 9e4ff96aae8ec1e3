"""A training run's slow file writes (checkpoint, latest policy, training curves) moved off the
critical path: one background thread writes them while the next jitted chunk runs, on the
core the chunk leaves idle.

The training loop itself stays sequential and deterministic: what is written, and when a run
stops, is exactly what the synchronous loop did; only the wall time changes."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import jax

__all__ = ["BackgroundWriter", "host_snapshot"]


class BackgroundWriter:
    """Runs one write job at a time in a worker thread.

    `submit` first waits for the job before it (re-raising its error), so at most one job is
    pending and a failed write is never silently skipped; `close()` waits for the last one.
    Each job writes its files atomically (`quadjax.utils.atomic_write_bytes`), so a process
    killed mid-job keeps the previous files whole."""

    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="quadjax-writer")
        self._pending: Future | None = None

    def wait(self) -> None:
        """Block until the pending job (if any) is done; raises its error."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def submit(self, job: Callable[..., Any], *args: Any) -> None:
        """Wait for the previous job, then start `job(*args)` in the worker thread."""
        self.wait()
        self._pending = self._pool.submit(job, *args)

    def close(self) -> None:
        """Wait for the pending job, then stop the thread (idempotent)."""
        try:
            self.wait()
        finally:
            self._pool.shutdown(wait=True)

    def __enter__(self) -> BackgroundWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def host_snapshot(tree: Any) -> Any:
    """NumPy copies of every array in `tree` (already on the host), owned by the copy: the device
    buffers they came from are donated to the next chunk, which overwrites them in place."""
    return jax.tree.map(lambda x: x.copy(), tree)

