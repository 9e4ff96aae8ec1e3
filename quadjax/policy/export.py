"""Write a trained actor as the SPEC section 6 `.npz` (read by quadjax.policy.runtime)."""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from quadjax.policy.runtime import FORMAT_VERSION, OBS_LAYOUT_VERSION, Policy
from quadjax.utils import atomic_write_bytes

__all__ = ["actor_arrays", "export_policy"]


def actor_arrays(actor_params: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """(kernel, bias) of the actor's hidden layers in order, then its mean head.

    The log-std head is dropped: the exported policy is deterministic."""
    p = actor_params.get("params") if isinstance(actor_params, Mapping) else None
    if not isinstance(p, Mapping) or "mean" not in p:
        raise ValueError("actor_params must be the actor's Flax parameters, {'params': {'Dense_0': ..., 'mean': ...}}, "
                         f"got {type(actor_params).__name__}" + (f" with keys {sorted(p)}" if isinstance(p, Mapping)
                                                                 else ""))
    p = jax.device_get(p)
    hidden = sorted((k for k in p if k.startswith("Dense_")), key=lambda k: int(k.split("_")[1]))
    layers = [(np.asarray(p[k]["kernel"]), np.asarray(p[k]["bias"])) for k in hidden]
    layers.append((np.asarray(p["mean"]["kernel"]), np.asarray(p["mean"]["bias"])))
    return layers


def export_policy(path: str | Path, actor_params: Any, obs_mean: Any, obs_std: Any, *, action_scale: float,
                  w_max: float, u_hover: float, preset: str, metadata: dict | None = None) -> Path:
    """Write the policy atomically (temp file, then rename) and check it loads.

    `actor_params`: the actor's Flax parameters, `{"params": {"Dense_0": ..., "mean": ...}}` as
    `quadjax.policy.networks.Actor` holds them (each layer's `kernel` (in, out) and `bias`).
    `obs_mean`, `obs_std`: the observation normalisation, (22,) each. `action_scale`, `w_max`,
    `u_hover`, `preset`: the SPEC section 6 fields the reader checks against its simulator.
    `metadata` values (numbers, strings or arrays of them) are stored as `meta_<key>` entries
    (`Policy.metadata` keeps those names). Raises ValueError before anything is written (a
    PolicyFileError where the arrays would not make a file the reader accepts)."""
    path = Path(path)
    layers = actor_arrays(actor_params)
    arrays: dict[str, np.ndarray] = {
        "format_version": np.asarray(FORMAT_VERSION, np.int64),
        "obs_layout_version": np.asarray(OBS_LAYOUT_VERSION, np.int64),
        "num_layers": np.asarray(len(layers), np.int64),
        "obs_mean": np.asarray(obs_mean, np.float32),
        "obs_std": np.asarray(obs_std, np.float32),
        "action_scale": np.asarray(action_scale, np.float64),
        "w_max": np.asarray(w_max, np.float64),
        "u_hover": np.asarray(u_hover, np.float64),
        "preset": np.asarray(str(preset)),
    }
    for i, (w, b) in enumerate(layers):
        arrays[f"layer{i}_weight"] = w.astype(np.float32)
        arrays[f"layer{i}_bias"] = b.astype(np.float32)
    for key, value in (metadata or {}).items():
        arrays[f"meta_{key}"] = np.asarray(value)
        if arrays[f"meta_{key}"].dtype.kind not in "biufU":  # an object array would need unpickling to read
            raise ValueError(f"metadata {key!r} must be a number, a string or an array of them, got {value!r}")
    Policy.from_arrays(arrays, source=f"{path} (not written)")  # never write a file the reader would reject
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write_bytes(path, buffer.getvalue())
    return path
