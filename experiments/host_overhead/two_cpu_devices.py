"""Updates per second of the default preset's chunk on one XLA CPU device and on two.

    python experiments/host_overhead/two_cpu_devices.py        # runs itself once per device count

Each count in a fresh process (`jax_num_cpu_devices`, what `run.cpu_devices` sets): one chunk of
100 vectorised steps to compile, then three timed."""

import subprocess
import sys
import time

if len(sys.argv) == 1:
    for count in (1, 2):
        subprocess.run([sys.executable, __file__, str(count)], check=True)
    sys.exit()

import jax  # noqa: E402

jax.config.update("jax_num_cpu_devices", int(sys.argv[1]))
from quadjax.agents.config import load_preset  # noqa: E402
from quadjax.agents.sac.trainer import make_trainer  # noqa: E402
from quadjax.utils import machine_description  # noqa: E402

trainer = make_trainer(load_preset("paper_hover").replace(**{"run.chunk_steps": 100, "run.num_seeds": 1}))
state = trainer.init(trainer.initial_key())
state, metrics = trainer.chunk(state)
jax.block_until_ready(metrics)
t0 = time.perf_counter()
for _ in range(3):
    state, metrics = trainer.chunk(state)
    jax.device_get(metrics)
print(machine_description(), f"| {jax.device_count()} device(s): {3 * 1600 / (time.perf_counter() - t0):.0f} updates/s")
