"""A policy from what training leaves on disk: `load_policy(path)`.

`path` is an exported policy (`.npz`, loaded with `quadjax.policy.runtime.Policy.load`), a
training run directory (its policy to fly, `policy_to_fly`: the one the training command names
at its end; before a run has exported one, the actor of its `checkpoint.msgpack`), a pipeline
run directory (its result, `quadjax.runs.pipeline`) or a checkpoint file
(`.msgpack`, with the run's `config.json` beside it). A checkpoint's deterministic actor is
exported to a temporary `.npz` with `quadjax.policy.export.export_policy` and loaded back
through `quadjax.policy.runtime`, so it runs the same code path as a user's exported file.
Bad input raises `quadjax.rollout.evaluation.EvalError` (or `PolicyFileError`, both
ValueErrors) naming the problem.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from flax import serialization

from quadjax.agents.config import TrainConfig
from quadjax.policy.export import export_policy
from quadjax.policy.runtime import Policy, PolicyFileError
from quadjax.rollout.evaluation import EvalError
from quadjax.runs.pipeline import result_path
from quadjax.sim.params import make_params
from quadjax.task.env import observation_normalization

__all__ = ["POLICY_FILES", "load_policy", "policy_to_fly"]

POLICY_FILES = ("refined_policy.npz", "best_policy.npz", "policy.npz")
"""A training run's exported policies, the one to fly first: refined through the simulator, else
the best evaluated, else the latest."""


def policy_to_fly(run_dir: str | Path) -> Path | None:
    """The training run's policy to fly (the first of `POLICY_FILES` it holds); None before it
    has exported one."""
    return next((Path(run_dir) / n for n in POLICY_FILES if (Path(run_dir) / n).is_file()), None)


def _policy_from_checkpoint(ckpt: Path, config_path: Path) -> tuple[Policy, str]:
    """The deterministic actor of a training checkpoint, exported and loaded through
    `quadjax.policy.runtime` (the same code path a user's `.npz` takes)."""
    try:
        config = TrainConfig.load(config_path)
    except Exception as err:  # noqa: BLE001 - any unreadable config is the same user error
        raise EvalError(f"{config_path} is not a readable training config: {err}") from err
    try:
        saved = serialization.msgpack_restore(ckpt.read_bytes())["state"]["replicated"]
        # What the trainer exports: the moving average of the actor where the checkpoint has one.
        actor = saved["actor_average"] if "actor_average" in saved else saved["actor"]
    except Exception as err:  # noqa: BLE001 - msgpack raises many types for bad files
        raise EvalError(f"checkpoint {ckpt} is corrupt or holds no actor: {err}") from err
    params = make_params(config.vehicle.preset)
    mean, std = observation_normalization(config.sac.obs_error_scale, config.sac.obs_velocity_scale)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "policy.npz"
        try:
            export_policy(path, actor, mean, std, action_scale=config.task.action_scale,
                          w_max=float(params.w_max), u_hover=float(params.u_hover), preset=config.vehicle.preset,
                          metadata=config.policy_metadata())
        except (PolicyFileError, KeyError, ValueError) as err:
            raise EvalError(f"checkpoint {ckpt}: its actor cannot be exported as a policy: {err}") from err
        return Policy.load(path), f"{ckpt} (actor)"


def load_policy(path: str | Path) -> tuple[Policy, str]:
    """A policy from an exported `.npz`, a training or pipeline run directory or a checkpoint file,
    and where it came from (a path, or the checkpoint's with " (actor)").

    Raises EvalError (or PolicyFileError, a ValueError) naming the problem."""
    path = Path(path)
    if not path.exists():
        raise EvalError(f"policy not found: {path}")
    if path.is_dir() and (result := result_path(path)) is not None:
        if not result.is_file():
            raise EvalError(f"{path} is a pipeline run whose result {result} is not there yet (resume it with "
                            f"python -m quadjax.train --resume {path})")
        return Policy.load(result), str(result)
    if path.is_dir() and (exported := policy_to_fly(path)) is not None:
        return Policy.load(exported), str(exported)
    if path.is_dir():
        ckpt, config = path / "checkpoint.msgpack", path / "config.json"
        if ckpt.is_file() and config.is_file():
            return _policy_from_checkpoint(ckpt, config)
        raise EvalError(f"{path} is a directory but not a training run (needs an exported policy, "
                        f"{', '.join(POLICY_FILES)}, or checkpoint.msgpack and config.json)")
    if path.suffix == ".msgpack":
        config = path.parent / "config.json"
        if not config.is_file():
            raise EvalError(f"checkpoint {path} has no config.json beside it (needed to rebuild the policy)")
        return _policy_from_checkpoint(path, config)
    if path.suffix != ".npz":
        raise EvalError(f"{path}: expected an exported policy (.npz), a run directory or a checkpoint (.msgpack)")
    return Policy.load(path), str(path)
