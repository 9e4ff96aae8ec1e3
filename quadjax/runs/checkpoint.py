"""Atomic training checkpoints with flax.serialization (msgpack, no pickle).

A checkpoint is one file holding the whole `TrainState` (networks, optimiser
states, replay buffer, environments, keys) and the index of the next chunk,
so a resumed run continues exactly where the saved one stopped. Files are
written to a temporary name, fsynced and renamed: a run killed mid-write
leaves the previous checkpoint intact.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from quadjax.runs.distributed import to_devices
from quadjax.utils import atomic_write_bytes

__all__ = ["save_checkpoint", "load_checkpoint", "save_networks", "warm_start", "warm_start_file", "CheckpointError",
           "WARM_START_FIELDS"]

WARM_START_FIELDS = ("actor", "actor_average", "critic", "target_critic", "log_alpha")
"""The parts of a checkpoint a warm start copies (networks and temperature, not
optimiser states, replay buffer or environments)."""


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupt or does not match the run's config."""


def save_checkpoint(path: str | Path, state: Any, next_chunk: int) -> Path:
    """Write `state` and `next_chunk` to `path` atomically."""
    payload = {"state": serialization.to_state_dict(jax.device_get(state)), "next_chunk": np.asarray(next_chunk)}
    atomic_write_bytes(path, serialization.msgpack_serialize(payload))
    return Path(path)


def load_checkpoint(path: str | Path, template: Any) -> tuple[Any, int]:
    """Restore a state shaped like `template` (a state, or its `jax.eval_shape`); returns
    (state, next_chunk)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        payload = serialization.msgpack_restore(path.read_bytes())
        # The template's shapes only (its arrays may be sharded across processes).
        host_template = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), template)
        state = serialization.from_state_dict(host_template, payload["state"])
    except Exception as err:  # noqa: BLE001 - msgpack/flax raise many types for bad files
        raise CheckpointError(f"checkpoint {path} is corrupt or does not match this config (or was written by an "
                              f"older quadjax, whose replay buffer had no discount field): {err}") from err
    for got, want in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(host_template)):
        if np.shape(got) != want.shape:
            raise CheckpointError(f"checkpoint {path} holds an array of shape {np.shape(got)} where this config "
                                  f"needs {want.shape} (different config or device count?)")
    return state, int(payload["next_chunk"])


def save_networks(path: str | Path, state: Any) -> Path:
    """Write only the learner's networks and temperature (no replay buffer or
    environments: a few hundred KB) atomically, as a warm start for `run.init_from`."""
    replicated = jax.device_get(state.replicated)
    nets = {name: serialization.to_state_dict(getattr(replicated, name)) for name in WARM_START_FIELDS}
    atomic_write_bytes(path, serialization.msgpack_serialize({"state": {"replicated": nets}}))
    return Path(path)


def warm_start_file(source: str | Path) -> Path:
    """The file `run.init_from = source` reads: `source` itself, or where it is a run directory its
    best_networks.msgpack (the networks of its best evaluation: one learner, also from a
    population) or, in a run with none, its checkpoint.msgpack; a relative path is looked up in
    the working directory, then in the repository (presets name files shipped in policies/).
    CheckpointError where there is none."""
    path = Path(source)
    if not path.exists() and not path.is_absolute():
        in_repo = Path(__file__).resolve().parents[2] / path  # this file is quadjax/runs/checkpoint.py
        path = in_repo if in_repo.exists() else path
    if path.is_dir():
        best, last = path / "best_networks.msgpack", path / "checkpoint.msgpack"
        if not (best.is_file() or last.is_file()):
            raise CheckpointError(f"run.init_from: {path} holds neither best_networks.msgpack nor checkpoint.msgpack "
                                  "(a training run directory does; a pipeline run's are its stages' folders)")
        path = best if best.is_file() else last
    if not path.is_file():
        raise CheckpointError(f"run.init_from: no checkpoint at {path}")
    return path


def warm_start(state: Any, source: str | Path) -> Any:
    """`state` with its networks and temperature taken from the checkpoint at
    `source`: a checkpoint file, a networks file written by `save_networks`, or a
    run directory (its best evaluation's networks, else its checkpoint:
    `warm_start_file`; relative paths are looked up in the working directory,
    then in the repository, where policies/ is).

    Optimiser states, the replay buffer, environments and counters stay fresh,
    so a run on a new task (for example tracking after hover) starts from a
    policy that already flies. The networks' shapes must match."""
    path = warm_start_file(source)
    try:
        saved = serialization.msgpack_restore(path.read_bytes())["state"]["replicated"]
    except Exception as err:  # noqa: BLE001 - msgpack raises many types for bad files
        raise CheckpointError(f"run.init_from: checkpoint {path} is corrupt: {err}") from err
    replicated = state.replicated
    host = jax.device_get(replicated)
    changes = {}
    for name in WARM_START_FIELDS:
        if name not in saved:
            raise CheckpointError(f"run.init_from: checkpoint {path} has no {name!r}")
        try:
            value = serialization.from_state_dict(getattr(host, name), saved[name])
        except Exception as err:  # noqa: BLE001
            raise CheckpointError(f"run.init_from: {name} in {path} does not match this config's networks: "
                                  f"{err}") from err
        for got, want in zip(jax.tree_util.tree_leaves(value), jax.tree_util.tree_leaves(getattr(host, name))):
            if np.shape(got) != np.shape(want):
                population = np.ndim(got) == np.ndim(want) + 1 and np.shape(got)[1:] == np.shape(want)
                why = (f"a population of {np.shape(got)[0]} learners: warm-start from one, the run's "
                       "best_networks.msgpack (written at its evaluations)" if population else
                       "different network widths?")
                raise CheckpointError(f"run.init_from: {name} in {path} has an array of shape {np.shape(got)} where "
                                      f"this config needs {np.shape(want)} ({why})")
        changes[name] = to_devices(value, getattr(replicated, name))
    return state.replace(replicated=replicated.replace(**changes))
