"""quadjax: a JAX quadrotor simulator and SAC trainer for flight after a rotor failure.

The subpackages, in the order they depend on each other (each imports only from those
before it; tests/test_layout.py checks it):

    sim      the vehicle model of docs/SPEC.md: params, dynamics, trajectories, wind, randomisation
    task     the training task: Brax env, observation, reward, wrappers, symmetry, Gymnasium
    policy   policy files: the NumPy runtime (public as quadjax.inference), export, networks
    rollout  closed-loop flights and their metrics (the SPEC section 5 evaluation)
    baseline the classical relaxed-hover LQR controller
    agents   learners: config, SAC, refinement through the simulator, distillation
    runs     training runs on disk: the host loop, checkpoints, loading, plots
    report   the evaluation suite, scenario report, figures, MuJoCo model and videos
    cli      the commands (`quadjax train|eval|...`, `python -m quadjax.train`)

The names below are loaded lazily, so `import quadjax` is cheap and
`from quadjax.inference import Policy` works on a machine without JAX.
"""

import importlib

__version__ = "0.1.0"

_LAZY = {
    "QuadParams": "quadjax.sim.params",
    "PRESETS": "quadjax.sim.params",
    "make_params": "quadjax.sim.params",
    "EnvConfig": "quadjax.task.env",
    "QuadrotorEnv": "quadjax.task.env",
    "Policy": "quadjax.policy.runtime",
    "PolicyFileError": "quadjax.policy.runtime",
    "export_policy": "quadjax.policy.export",
    "numpy_controller": "quadjax.rollout.engine",
    "run_maneuver": "quadjax.rollout.evaluation",
    "maneuver_metrics": "quadjax.rollout.evaluation",
    "Case": "quadjax.rollout.evaluation",
    "run_cases": "quadjax.rollout.evaluation",
    "hover_check": "quadjax.rollout.evaluation",
    "BaselineController": "quadjax.baseline",
    "TrainConfig": "quadjax.agents.config",
    "load_preset": "quadjax.agents.config",
    "make_trainer": "quadjax.agents.sac.trainer",
    "train": "quadjax.runs.training",
    "load_policy": "quadjax.runs.loading",
}
"""Top-level name -> the module that defines it."""
__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'quadjax' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])
