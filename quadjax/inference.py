"""The public path of the NumPy policy runtime (SPEC section 6): `from quadjax.inference import Policy`.

The code lives in `quadjax.policy.runtime`; this module only re-exports it and, like it,
imports no JAX."""

from quadjax.policy.runtime import (  # noqa: F401
    ACTION_SIZE,
    FORMAT_VERSION,
    OBS_LAYOUT_VERSION,
    OBS_SIZE,
    Policy,
    PolicyFileError,
    __all__,
)
