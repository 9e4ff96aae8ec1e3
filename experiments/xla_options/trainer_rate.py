"""The default trainer's update rate under XLA flag sets, each in a fresh process (see README.md).

    python experiments/xla_options/trainer_rate.py "" "--xla_cpu_use_thunk_runtime=false"

One seed on one device, chunks of 100 steps, no evaluations, no compilation cache: prints, per flag
set, the `init` and first chunk's seconds (compile included), four more chunks' updates/s and the
last chunk's critic loss (equal losses: the flags did not change what was computed).
"""

import os
import subprocess
import sys

WORKER = r'''
import json, time
import jax
from quadjax.agents.config import load_preset
from quadjax.agents.sac.trainer import make_trainer
tr = make_trainer(load_preset("paper_hover").with_overrides(
    {"run.chunk_steps": 100, "eval.every": 0, "run.num_seeds": 1, "run.cpu_devices": 1}))
updates = tr.config.run.chunk_steps * tr.config.sac.updates_per_step
t = time.perf_counter(); s = tr.init(jax.random.PRNGKey(0)); jax.block_until_ready(s); init = time.perf_counter() - t
t = time.perf_counter(); s, m = tr.chunk(s); jax.block_until_ready(m); first = time.perf_counter() - t
rates = []
for _ in range(4):
    t = time.perf_counter(); s, m = tr.chunk(s); jax.block_until_ready(m)
    rates.append(updates / (time.perf_counter() - t))
print("RESULT " + json.dumps(dict(init=init, first=first, rates=rates, q_loss=float(m["q_loss"]))))
'''


def run_each(worker: str, flag_sets: list[str], base_flags: str = "") -> None:
    """Run `worker` (Python code that prints a `RESULT ...` line) once per flag set, each in a fresh
    process with XLA_FLAGS = base_flags + the set and no compilation cache; print each result."""
    for flags in flag_sets or [""]:
        env = {**os.environ, "XLA_FLAGS": f"{base_flags} {flags}".strip(), "JAX_PLATFORMS": "cpu"}
        env.pop("JAX_COMPILATION_CACHE_DIR", None)  # cold compiles
        out = subprocess.run([sys.executable, "-c", worker], env=env, capture_output=True, text=True)
        result = [line for line in out.stdout.splitlines() if line.startswith("RESULT ")]
        print(repr(flags), result[0][7:] if result else out.stderr[-1500:], flush=True)


def main() -> None:
    run_each(WORKER, sys.argv[1:])


if __name__ == "__main__":
    main()
