"""XLA flags that make quadjax's programs compile and run faster on the CPU.

XLA:CPU's default fusion copies the whole RK4 stage chain into every one of the
state's outputs; with multi-output fusion each value is computed once. Measured
on this project's 2-core CPU: the trainer's first chunk compiled in 13.5 s
instead of 31 s, and the env step runs about 2.8x faster (benchmarks/RESULTS.md).
No fast-math; results can differ from stock XLA in the last bit (float
rounding of fused operations), so runs are reproducible with the same setting.

XLA reads its flags once, when JAX first touches a device, so `import quadjax`
applies them (it calls `tune_cpu()`) unless JAX has already started; import
quadjax before your first JAX computation to get the same numbers as
`python -m quadjax.train`. Flags the user set are never overridden, and
`QUADJAX_XLA_TUNING=0` turns this off.
"""

from __future__ import annotations

import os
import sys

__all__ = ["CPU_FLAGS", "tune_cpu", "cpu_tuning_active"]

CPU_FLAGS = ("--xla_backend_extra_options=xla_cpu_use_multi_output_fusion",)


def _jax_started() -> bool:
    if "jax" not in sys.modules:  # not even imported: nothing can have started
        return False
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # a JAX without this private helper: assume not started
        return False


def tune_cpu() -> bool:
    """Append `CPU_FLAGS` to XLA_FLAGS if JAX has not started yet; True if applied now.

    Leaves XLA_FLAGS alone when it already sets backend extra options, when
    `QUADJAX_XLA_TUNING=0`, or when JAX's backends are already initialised (too
    late for flags to take effect)."""
    current = os.environ.get("XLA_FLAGS", "")
    if os.environ.get("QUADJAX_XLA_TUNING", "1") == "0" or "xla_backend_extra_options" in current:
        return False
    if _jax_started():
        return False
    os.environ["XLA_FLAGS"] = " ".join([current, *CPU_FLAGS]).strip()
    return True


def cpu_tuning_active() -> bool:
    """Whether XLA_FLAGS holds quadjax's CPU flags (set by `tune_cpu` or by hand)."""
    current = os.environ.get("XLA_FLAGS", "")
    return all(flag in current for flag in CPU_FLAGS)
