"""Trainer compile time and update rate with and without XLA:CPU multi-output fusion.

    python benchmarks/xla_flags.py

The flag makes the bare env step much faster in env_throughput.py's tuned
setting; this asks whether it helps the trainer. Runs the default preset's
trainer (chunks of 100 vectorised steps) in two fresh processes, stock XLA and
with `--xla_backend_extra_options=xla_cpu_use_multi_output_fusion`, and times
`init`, the first chunk (compile included) and three more chunks. Writes the
`xla_flags` section of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

CHUNK_STEPS = 100
MOF = "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion"
WORKER = f"""
import json, time
t0 = time.perf_counter()
import jax
from quadjax.agents.config import load_preset
from quadjax.agents.sac.trainer import make_trainer
tr = make_trainer(load_preset("paper_hover").replace(**{{"run.chunk_steps": {CHUNK_STEPS}, "eval.every": 0}}))
t = time.perf_counter(); s = tr.init(jax.random.PRNGKey(0)); jax.block_until_ready(s); init = time.perf_counter() - t
t = time.perf_counter(); s, m = tr.chunk(s); jax.block_until_ready(m); first = time.perf_counter() - t
steady = []
for _ in range(3):
    t = time.perf_counter(); s, m = tr.chunk(s); jax.block_until_ready(m); steady.append(time.perf_counter() - t)
print("RESULT " + json.dumps(dict(init=init, first=first, steady=steady,
                                  updates=tr.config.run.chunk_steps * tr.config.sac.updates_per_step)))
"""


def run(flags: str) -> dict:
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # cold compiles
    out = subprocess.run([sys.executable, "-c", WORKER], env=env, capture_output=True, text=True, check=True)
    return json.loads(next(line[7:] for line in out.stdout.splitlines() if line.startswith("RESULT ")))


def main() -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    from _report import machine_description, write_section

    rows = []
    for label, flags in (("stock", ""), ("multi-output fusion", MOF)):
        r = run(flags)
        rates = ", ".join(f"{r['updates'] / s:.0f}" for s in r["steady"])
        rows.append(f"| {label} | {r['init']:.1f} | {r['first']:.1f} | {rates} |")
        print(rows[-1], flush=True)
    text = "\n".join([
        "## XLA CPU flags (`benchmarks/xla_flags.py`)", "",
        f"Machine: {machine_description()}",
        f"Trainer of the default preset, chunks of {CHUNK_STEPS} vectorised steps, each in a fresh process "
        "with no compilation cache.", "",
        "| XLA flags | init (s, with compile) | first chunk (s, with compile) | next three chunks (updates/s) |",
        "|---|---|---|---|", *rows])
    print(text)
    write_section("xla_flags", text)


if __name__ == "__main__":
    main()
