"""Lowering and compile seconds of the test suite's tiny trainer (`init`, `chunk`) at the tests'
XLA optimisation level 0, in this process, with no compilation cache (see README.md).

    python experiments/xla_options/lowering_time.py
    JAX_INCLUDE_FULL_TRACEBACKS_IN_LOCATIONS=false JAX_TRACEBACK_IN_LOCATIONS_LIMIT=0 \\
        python experiments/xla_options/lowering_time.py
"""

import os
import sys
import time
from pathlib import Path

os.environ["XLA_FLAGS"] = "--xla_backend_optimization_level=0"
os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))

from test_train import tiny_config  # noqa: E402

from quadjax.agents.sac.trainer import make_trainer  # noqa: E402


def main() -> None:
    trainer = make_trainer(tiny_config())
    key = trainer.initial_key()
    t0 = time.perf_counter()
    lowered = trainer.init.lower(key)
    t1 = time.perf_counter()
    state = lowered.compile()(key)
    t2 = time.perf_counter()
    chunk = trainer.jit_chunk.lower(state, trainer.settings.on_mesh(trainer.mesh))
    t3 = time.perf_counter()
    chunk.compile()
    t4 = time.perf_counter()
    print(f"init: lower {t1 - t0:.2f} s, compile {t2 - t1:.2f} s; "
          f"chunk: lower {t3 - t2:.2f} s, compile {t4 - t3:.2f} s")


if __name__ == "__main__":
    main()
