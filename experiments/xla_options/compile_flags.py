"""Compile seconds of the tests' tiny trainer under XLA flag sets, each added to the tests'
`--xla_backend_optimization_level=0`, each in a fresh process without a compilation cache, with a
hash of what the programs computed (`init`, two chunks, one evaluation): an equal hash, the same bits.

    python experiments/xla_options/compile_flags.py "" "--xla_cpu_emitter_verification_level=0"
"""

import sys
from pathlib import Path

from trainer_rate import run_each  # this folder, first on sys.path when run as a script

TESTS = Path(__file__).resolve().parents[2] / "tests"
WORKER = r'''
import hashlib, json, sys, time
sys.path.insert(0, TESTS)
import jax, numpy as np
from test_train import tiny_config
from quadjax.agents.sac.trainer import make_trainer
tr = make_trainer(tiny_config())
key, times, digest = tr.initial_key(), {}, hashlib.sha256()
t = time.perf_counter(); init = tr.init.lower(key).compile(); times["init"] = time.perf_counter() - t
state, settings = init(key), tr.settings.on_mesh(tr.mesh)
t = time.perf_counter(); chunk = tr.jit_chunk.lower(state, settings).compile(); times["chunk"] = time.perf_counter() - t
for _ in range(2):
    state, metrics = chunk(state, settings)
    for leaf in jax.tree_util.tree_leaves(jax.device_get((state, metrics))):
        digest.update(np.asarray(leaf).tobytes())
t = time.perf_counter()
figures = jax.block_until_ready(tr.evaluate(tr.policy_params(state), jax.random.PRNGKey(3)))
times["evaluate (compile and run)"] = time.perf_counter() - t
for leaf in jax.tree_util.tree_leaves(jax.device_get(figures)):
    digest.update(np.asarray(leaf).tobytes())
print("RESULT " + json.dumps({**{k: round(v, 2) for k, v in times.items()}, "hash": digest.hexdigest()[:12]}))
'''


def main() -> None:
    run_each(f"TESTS = {str(TESTS)!r}\n" + WORKER, sys.argv[1:], base_flags="--xla_backend_optimization_level=0")


if __name__ == "__main__":
    main()
