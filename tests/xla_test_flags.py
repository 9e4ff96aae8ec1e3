"""The XLA settings the tests run under (tests/conftest.py), also used by `python tests/pins.py`.

Compile time dominates this suite on a small CPU machine, so the tests compile for speed:

- `--xla_backend_optimization_level=0`: compiles 3 to 6 times faster (the env reset, full of PRNG
  draws, 8.5 s -> 1.4 s), programs run about 5 times slower;
- `--xla_cpu_use_fusion_emitters=false`: XLA's older LLVM emitters for fused loops, which compile
  the tiny trainer's init and chunk in 3.5 s and 10.3 s instead of 6.3 s and 17.2 s at that level.

Neither enables fast-math: the floating-point semantics are those of a user's run. What can differ
is the order of a fused reduction's additions, so a sum's last bit: the pinned figures
(tests/data/pins.json) are computed under these settings. `QUADJAX_TEST_XLA_OPT=1`, or XLA_FLAGS
that already choose an optimisation level, keep JAX's defaults.
"""

from __future__ import annotations

import os

FLAGS = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false")


def apply() -> None:
    """Add FLAGS to XLA_FLAGS (before JAX creates its CPU backend), unless told not to."""
    current = os.environ.get("XLA_FLAGS", "")
    if os.environ.get("QUADJAX_TEST_XLA_OPT", "0") == "1" or "xla_backend_optimization_level" in current:
        return
    os.environ["XLA_FLAGS"] = " ".join([current, *FLAGS]).strip()
