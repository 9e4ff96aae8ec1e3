"""Time many small eager programs (a few jnp ops at 150 shapes, about 900 programs) in one process.

Run it twice with the same persistent cache to see what the cache's minimum compile time does to
programs this small (see README.md): the first run compiles and, at a minimum of 0, writes every one;
the second loads them.

    export JAX_PLATFORMS=cpu XLA_FLAGS=--xla_backend_optimization_level=0 JAX_COMPILATION_CACHE_DIR=/tmp/small
    JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0 python experiments/suite_compile/small_programs.py cold
    JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0 python experiments/suite_compile/small_programs.py warm
"""

import sys
import time

import jax.numpy as jnp


def main(label: str, shapes: int = 150) -> None:
    t0 = time.perf_counter()
    for n in range(1, shapes + 1):
        x = jnp.ones((n,), jnp.float32)
        y = (x * 2.0 + 1.0).astype(jnp.int32)  # each op at each shape is a program of its own
        jnp.broadcast_to(y[:, None], (n, 3)).block_until_ready()
    print(f"{label}: {time.perf_counter() - t0:.2f} s")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "run")
