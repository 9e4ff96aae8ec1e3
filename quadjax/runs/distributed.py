"""Multi-process data parallelism on JAX's own distributed runtime (`jax.distributed`).

The same training command runs in every process (on one host or several); together their
devices form the trainer's one mesh (`jax.devices()` is global), and `shard_map`'s `pmean`
averages the gradients across processes as it does across one process's devices. Process 0
writes the run directory; every process takes part in the collectives (gathering the state
for a checkpoint, agreeing on when SAC has passed). With one process every function here is
the plain single-process operation.

On CPU the processes reduce through gloo (`initialize` selects it), so two processes on one
machine form a two-device mesh. A gloo collective gives up when a peer is more than about 30 s
late (one process still compiling, say), so the training loop compiles its chunk ahead of time
and every collective here is preceded by a `barrier` of the coordination service, which waits
as long as `BARRIER_TIMEOUT_S`.
"""

from __future__ import annotations

import itertools
from typing import Any

import jax
import numpy as np
from jax._src import distributed as _jax_distributed  # the coordination service's client (barriers)
from jax._src import xla_bridge as _xla_bridge  # whether JAX has started its backends (no public API says)
from jax.experimental import multihost_utils

__all__ = ["initialize", "use_cpu_devices", "is_main", "process_count", "barrier", "host_copy", "to_devices", "agree",
           "BARRIER_TIMEOUT_S"]

BARRIER_TIMEOUT_S = 1800
"""How long a process waits at a barrier for the others (s): compile times differ between processes."""

_barriers = itertools.count()


def initialize(coordinator: str, num_processes: int, process_id: int) -> None:
    """Join the run's processes: `coordinator` is "HOST:PORT" of process 0, the same in every
    process. Call before any JAX computation."""
    if not (isinstance(num_processes, int) and num_processes >= 1):
        raise ValueError(f"--num-processes must be an integer >= 1, got {num_processes!r}")
    if not (isinstance(process_id, int) and 0 <= process_id < num_processes):
        raise ValueError(f"--process-id must be in [0, {num_processes}), got {process_id!r}")
    host, _, port = coordinator.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--coordinator must be HOST:PORT (process 0's address), got {coordinator!r}")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes=num_processes, process_id=process_id)


def use_cpu_devices(count: int) -> None:
    """Split this process's CPU into `count` XLA devices (`jax_num_cpu_devices`: the trainer
    then shards its envs and batch across them). JAX reads it when it starts its backends, so
    call this first; 1 leaves JAX's own choice (XLA_FLAGS's
    `--xla_force_host_platform_device_count`, say) alone. ValueError once JAX has started."""
    if count == 1:
        return
    if _xla_bridge.backends_are_initialized():
        if len(jax.devices("cpu")) == count:
            return
        raise ValueError(f"run.cpu_devices = {count}: JAX has already started with {len(jax.devices('cpu'))} CPU "
                         f"device(s) in this process; set it before any JAX computation "
                         f"(jax.config.update('jax_num_cpu_devices', {count})), or run python -m quadjax.train")
    jax.config.update("jax_num_cpu_devices", count)


def process_count() -> int:
    """Processes in the run (1 without `initialize`)."""
    return jax.process_count()


def is_main() -> bool:
    """Whether this process writes the run directory (process 0)."""
    return jax.process_index() == 0


def barrier(name: str) -> None:
    """Wait until every process has reached this point (the coordination service, not gloo: no
    30 s limit). Every process must call the same barriers in the same order."""
    if process_count() > 1:
        _jax_distributed.global_state.client.wait_at_barrier(f"quadjax-{next(_barriers)}-{name}",
                                                              BARRIER_TIMEOUT_S * 1000)


def host_copy(tree: Any) -> Any:
    """The whole value of every array in `tree` as NumPy, on every process: arrays sharded across
    processes are gathered (a collective: every process must call it)."""
    if process_count() == 1:
        return jax.device_get(tree)
    barrier("host_copy")
    return jax.tree.map(lambda x: np.asarray(multihost_utils.process_allgather(x, tiled=True)), tree)


def to_devices(host: Any, like: Any) -> Any:
    """`host` (NumPy arrays holding whole values, the same in every process) placed with the
    shardings of `like`'s arrays (or `jax.ShapeDtypeStruct`s, as `jax.eval_shape` gives them);
    each process keeps its own shards."""
    if process_count() == 1:
        return jax.device_put(host, jax.tree.map(lambda x: x.sharding, like))
    return jax.tree.map(lambda h, x: jax.make_array_from_callback(np.shape(h), x.sharding,
                                                                  lambda index: np.asarray(h)[index]), host, like)


def agree(flag: bool) -> bool:
    """Process 0's `flag`, on every process (so all of them leave a loop together)."""
    if process_count() == 1:
        return flag
    barrier("agree")
    return bool(multihost_utils.broadcast_one_to_all(np.asarray(flag)))
