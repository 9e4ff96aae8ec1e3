"""Seconds of a preset's first three training chunks on one device, and how many signatures JAX's
dispatch holds for the chunk (`_cache_size()`; see README.md).

    python experiments/one_device_chunk/measure.py [PRESET]
"""

import platform
import sys
import time

import jax

from quadjax.agents.config import load_preset
from quadjax.agents.sac.trainer import make_trainer


def main(preset: str = "paper_hover") -> None:
    config = load_preset(preset).with_overrides({"run.cpu_devices": 1})
    trainer = make_trainer(config, devices=jax.devices()[:1])
    t0 = time.perf_counter()
    state = jax.block_until_ready(trainer.init(trainer.initial_key()))
    print(f"{preset} on {jax.devices()[0].device_kind} ({platform.processor() or platform.machine()}): "
          f"init {time.perf_counter() - t0:.1f} s")
    for call in (1, 2, 3):
        t0 = time.perf_counter()
        state, metrics = trainer.chunk(state)
        jax.block_until_ready(metrics)
        print(f"chunk call {call}: {time.perf_counter() - t0:.1f} s, dispatch entries: "
              f"{trainer.jit_chunk._cache_size()}")


if __name__ == "__main__":
    main(*sys.argv[1:])
