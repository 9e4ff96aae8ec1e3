"""How much of a checkpoint's cost the background writer takes off the training clock.

    python experiments/host_overhead/checkpoint_in_background.py

Three chunks of 100 vectorised steps (1,600 updates) of the default preset, with a checkpoint
after each written synchronously, then by `quadjax.runs.background.BackgroundWriter`, then
without checkpoints; prints the seconds of each (twice for the first two)."""

import time

import jax

from quadjax.agents.config import load_preset
from quadjax.agents.sac.trainer import make_trainer
from quadjax.runs.background import BackgroundWriter, host_snapshot
from quadjax.runs.checkpoint import save_checkpoint
from quadjax.utils import machine_description

PATH = "/tmp/quadjax-checkpoint-in-background.msgpack"

trainer = make_trainer(load_preset("paper_hover").replace(**{"run.chunk_steps": 100}))
state = trainer.init(trainer.initial_key())
state, metrics = trainer.chunk(state)  # compile
jax.block_until_ready(metrics)
print(machine_description())
for mode in ("synchronous", "background", "synchronous", "background", "none"):
    with BackgroundWriter() as writer:
        t0 = time.perf_counter()
        for i in range(3):
            state, metrics = trainer.chunk(state)
            jax.device_get(metrics)
            if mode == "synchronous":
                save_checkpoint(PATH, jax.device_get(state), i)
            elif mode == "background":
                writer.submit(save_checkpoint, PATH, host_snapshot(jax.device_get(state)), i)
    print(f"{mode}: {time.perf_counter() - t0:.1f} s for 3 chunks and their checkpoints")
