"""quadjax: a JAX quadrotor simulator and SAC trainer for flight after a rotor failure.

Modules: `params` (vehicle parameters and presets), `dynamics` (pure rigid-body
and motor model), `trajectories` (goal paths and wind), `env` (the Brax
environment), `wrappers` (batching and fresh auto-resets), `rollout`
(recorded batch runs), `config`/`trainer`/`sac`/`train` (SAC and its CLI,
`python -m quadjax.train`), `export`/`inference` (NumPy policies),
`evaluation`/`eval`/`report` (the SPEC section 5 suite, `python -m quadjax.eval`),
`baseline` (the classical relaxed-hover controller), `mjcf`/`render` (the MuJoCo
model of the vehicle and offscreen videos, `python -m quadjax.render`),
`gymnasium_env` (Gymnasium interface). The model is specified in docs/SPEC.md; start with `help(quadjax.env)`.

The top-level names are loaded lazily, so `from quadjax.inference import
Policy` works on a machine without JAX.
"""

__version__ = "0.1.0"

_LAZY = {
    "EnvConfig": "quadjax.env",
    "QuadrotorEnv": "quadjax.env",
    "QuadParams": "quadjax.params",
    "PRESETS": "quadjax.params",
    "make_params": "quadjax.params",
}
__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'quadjax' has no attribute {name!r}")
