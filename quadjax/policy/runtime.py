"""Run an exported quadjax policy with NumPy only (no JAX needed).

    from quadjax.inference import Policy
    pi = Policy.load("policies/paper_hover.npz")
    action = pi(obs)          # obs: (22,) or (N, 22) raw SPEC observation

The action is the deterministic tanh(mean) in [-1, 1]^4 (float32); the
simulator applies u <- clip(u + 0.15 a, 0, 1) (SPEC section 4). The file is a
plain `.npz` read with `allow_pickle=False` (SPEC section 6): nothing is ever
unpickled. Any missing, malformed or mismatched entry raises `PolicyFileError`
naming the problem.

This module must not import JAX (a test imports it where JAX cannot load).
"""

from __future__ import annotations

import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Policy", "PolicyFileError", "FORMAT_VERSION", "OBS_LAYOUT_VERSION", "OBS_SIZE", "ACTION_SIZE"]

FORMAT_VERSION = 1
"""Version of the .npz layout written by quadjax.policy.export."""
OBS_LAYOUT_VERSION = 1
"""SPEC section 4 observation: e(3), R row-major(9), v(3), omega(3), u(4)."""
OBS_SIZE = 22
ACTION_SIZE = 4


class PolicyFileError(ValueError):
    """The policy file is missing, malformed, truncated or does not match."""


@dataclass(frozen=True)
class Policy:
    """A ReLU MLP actor: hidden layers, then the mean head; action = tanh(mean).

    `weights[i]` has shape (in, out) and `biases[i]` shape (out,); the last pair
    is the mean head. Observations are normalised as (obs - obs_mean) / obs_std.

    `Policy.load(path)` reads and checks a SPEC section 6 file (PolicyFileError naming the
    problem); `pi(obs)` gives the actions of observations (22,) or (N, 22); `metadata` holds
    the file's `meta_*` entries under their file names (`meta_seed`, `meta_eval_return`).
    """

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    obs_mean: np.ndarray
    obs_std: np.ndarray
    action_scale: float
    w_max: float
    u_hover: float
    preset: str
    metadata: dict

    def __repr__(self) -> str:
        """One line (the dataclass's would print every weight): preset, layer widths, metadata keys."""
        widths = "-".join(str(n) for n in (OBS_SIZE, *(w.shape[1] for w in self.weights)))
        return (f"Policy(preset={self.preset!r}, layers={widths}, action_scale={self.action_scale:g}, "
                f"w_max={self.w_max:g}, u_hover={self.u_hover:g}, metadata={sorted(self.metadata)})")

    @classmethod
    def load(cls, path: str | Path) -> Policy:
        """Read and validate a SPEC section 6 .npz policy."""
        path = Path(path)
        if path.is_dir():
            raise PolicyFileError(f"{path} is a directory; Policy.load reads one .npz file (a training run's is "
                                  "RUN/policy.npz; quadjax.runs.loading.load_policy picks the policy to fly from a "
                                  "run directory)")
        if not path.is_file():
            raise PolicyFileError(f"policy file not found: {path}")
        if not zipfile.is_zipfile(path):  # np.load would guess at other formats (and suggest unpickling)
            raise PolicyFileError(f"{path} is not a readable .npz policy file (corrupt or truncated?): "
                                  "not a zip archive (a .npz is one; a .npy or pickle is not)")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
            if isinstance(err, ValueError) and "Object arrays" in str(err):
                raise PolicyFileError(f"{path} holds an object (pickled) array: a policy file holds numeric and "
                                      "string arrays only (SPEC section 6), and is never unpickled") from err
            raise PolicyFileError(f"{path} is not a readable .npz policy file (corrupt or truncated?): {err}") from err
        return cls.from_arrays(arrays, source=str(path))

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], source: str = "<arrays>") -> Policy:
        """Validate the arrays of an exported policy and build a Policy."""
        def need(key: str) -> np.ndarray:
            if key not in arrays:
                raise PolicyFileError(f"{source}: missing entry {key!r} (found {sorted(arrays)})")
            return arrays[key]

        def numbers(key: str) -> np.ndarray:
            value = np.asarray(need(key))
            if value.dtype.kind not in "biuf":
                raise PolicyFileError(f"{source}: {key!r} must hold numbers, has dtype {value.dtype}")
            return value

        def scalar(key: str, kind=float):
            value = numbers(key)
            if value.shape != ():
                raise PolicyFileError(f"{source}: {key!r} must be a scalar, has shape {value.shape}")
            if kind is int and not (np.isfinite(value) and float(value).is_integer()):
                raise PolicyFileError(f"{source}: {key!r} must be an integer, got {value.item()!r}")
            return kind(value)

        def positive(key: str, below: float = np.inf) -> float:
            value = scalar(key)
            if not 0.0 < value < below:
                bound = f" and below {below:g}" if np.isfinite(below) else " and finite"
                raise PolicyFileError(f"{source}: {key!r} must be positive{bound}, got {value!r}")
            return value

        version = scalar("format_version", int)
        if version != FORMAT_VERSION:
            raise PolicyFileError(
                f"{source}: format_version {version} is not supported (this reader: {FORMAT_VERSION})"
            )
        layout = scalar("obs_layout_version", int)
        if layout != OBS_LAYOUT_VERSION:
            raise PolicyFileError(f"{source}: obs_layout_version {layout} does not match this reader's "
                                  f"{OBS_LAYOUT_VERSION} (SPEC section 4 layout)")
        num_layers = scalar("num_layers", int)
        if num_layers < 1:
            raise PolicyFileError(f"{source}: num_layers must be >= 1, got {num_layers}")
        weights, biases = [], []
        width = OBS_SIZE
        for i in range(num_layers):
            w = numbers(f"layer{i}_weight").astype(np.float32)
            b = numbers(f"layer{i}_bias").astype(np.float32)
            if w.ndim != 2 or w.shape[0] != width or b.shape != (w.shape[1],):
                raise PolicyFileError(f"{source}: layer {i} has weight {w.shape} and bias {b.shape}; "
                                      f"expected ({width}, k) and (k,)")
            weights.append(w)
            biases.append(b)
            width = w.shape[1]
        if width != ACTION_SIZE:
            raise PolicyFileError(f"{source}: the last layer outputs {width} values, expected {ACTION_SIZE} actions")
        expected = {f"layer{i}_{part}" for i in range(num_layers) for part in ("weight", "bias")}
        extra = sorted(k for k in arrays if re.fullmatch(r"layer\d+_(weight|bias)", k) and k not in expected)
        if extra:
            raise PolicyFileError(f"{source}: num_layers is {num_layers} but the file also holds {extra}")
        obs_mean = numbers("obs_mean").astype(np.float32)
        obs_std = numbers("obs_std").astype(np.float32)
        for key, arr in (("obs_mean", obs_mean), ("obs_std", obs_std)):
            if arr.shape != (OBS_SIZE,):
                raise PolicyFileError(f"{source}: {key} has shape {arr.shape}, expected ({OBS_SIZE},)")
        if not np.all(np.isfinite(obs_mean)):
            raise PolicyFileError(f"{source}: obs_mean holds non-finite values")
        if not np.all((obs_std > 0) & np.isfinite(obs_std)):
            raise PolicyFileError(f"{source}: obs_std must be positive and finite")
        for i, (w, b) in enumerate(zip(weights, biases)):
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise PolicyFileError(f"{source}: layer {i} holds non-finite values")
        preset = need("preset")
        if preset.dtype.kind != "U" or preset.shape != ():
            raise PolicyFileError(f"{source}: preset must be a string scalar, got dtype {preset.dtype}")
        metadata = {k: v.item() if v.shape == () else v for k, v in arrays.items() if k.startswith("meta_")}
        return cls(tuple(weights), tuple(biases), obs_mean, obs_std, positive("action_scale"), positive("w_max"),
                   positive("u_hover", below=1.0), str(preset), metadata)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action tanh(mean) for obs of shape (22,) or (N, 22).

        A non-finite observation gives non-finite actions (nothing is raised mid-flight): the
        caller checks its state estimate."""
        obs = np.asarray(obs)
        if obs.dtype.kind not in "biuf":
            raise TypeError(f"observation must hold real numbers, got dtype {obs.dtype}")
        obs = obs.astype(np.float32, copy=False)
        if obs.shape[-1:] != (OBS_SIZE,) or obs.ndim not in (1, 2):
            raise ValueError(f"observation must have shape (22,) or (N, 22), got {obs.shape}")
        # Each observation is one (1, 22) row through every layer, batch or not: a stacked matmul
        # runs the same BLAS call per row, so pi(obs)[i] == pi(obs[i]) bit for bit (a (N, 22)
        # product takes another kernel than a single row and differs in the last bits).
        x = ((obs - self.obs_mean) / self.obs_std)[..., None, :]
        for w, b in zip(self.weights[:-1], self.biases[:-1]):
            x = np.maximum(x @ w + b, 0.0)
        return np.tanh(x @ self.weights[-1] + self.biases[-1])[..., 0, :].astype(np.float32)
