"""Ablations of the SAC recipe: time from a cold start to the first passing evaluation, per seed.

    python experiments/sac_recipe/ablate.py --variants base ln_n3 --seeds 0 1 --max-steps 20000
    python experiments/sac_recipe/ablate.py --list

Each (variant, seed) is one `python -m quadjax.train` process on the paper_hover preset with
`--eval.stop-on-pass` and no refinement: SAC alone, evaluated every `--eval-every` chunks on 128
SPEC hover starts (40 s, no crash and worst-seed rmse <= 0.1 m passes). The clock is the
process's wall time: imports, compilation and the evaluations included. A run that has not
passed by `--max-steps` vectorised steps is "never". Rows are appended to `ablations.csv`
beside this file (variant, seed, passed, seconds, SAC updates, the passing evaluation's figures,
and the machine's load while it ran).
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
LOG = HERE / "ablations.csv"

BEFORE = {"sac.critic_layer_norm": False, "sac.n_step": 1, "sac.init_alpha": 0.1, "sac.updates_per_step": 16}
"""The paper_hover SAC recipe before these ablations: one-step returns, plain critics, alpha from 0.1,
16 updates per vectorised step."""

VARIANTS: dict[str, dict[str, object]] = {
    "base": BEFORE,
    "ln": {**BEFORE, "sac.critic_layer_norm": True},
    "n3": {**BEFORE, "sac.n_step": 3},
    "ln_n3": {**BEFORE, "sac.critic_layer_norm": True, "sac.n_step": 3},
    # LayerNorm critics, 3-step returns, alpha from 0.005, 16 updates per step (the default before u8)
    "ln_n3_alpha": {"sac.updates_per_step": 16},
    "ln_n3_delay": {**BEFORE, "sac.critic_layer_norm": True, "sac.n_step": 3, "sac.actor_update_every": 2},
    "ln_n3_u8": {**BEFORE, "sac.critic_layer_norm": True, "sac.n_step": 3, "sac.updates_per_step": 8},
    # On ln_n3_alpha:
    "u8": {"sac.updates_per_step": 8},  # = the default recipe since
    "b512": {"sac.batch_size": 512, "sac.updates_per_step": 16},
    "u4": {"sac.updates_per_step": 4},  # one update per 64 env transitions (with --max-steps 80000, --eval-every 4)
}
"""Ingredient sets by name: dotted TrainConfig overrides on the paper_hover preset, each spelled
out against today's preset, so a name means what it meant when its rows were logged. The step
budget (`--max-steps`) is the caller's: u8 needs twice ln_n3_alpha's for the same updates."""

FIELDS = ["variant", "seed", "passed", "seconds", "env_steps", "updates", "eval_crashes", "eval_rmse_worst",
          "eval_rmse_mean", "best_crashes", "best_rmse_worst", "max_steps", "load_1min", "run_dir"]


def flags(overrides: dict[str, object]) -> list[str]:
    """Dotted overrides as the training command's flags."""
    out = []
    for key, value in overrides.items():
        group, name = key.split(".")
        dashed = name.replace("_", "-")
        if isinstance(value, bool):
            out.append(f"--{group}.{dashed}" if value else f"--{group}.no-{dashed}")
        else:
            out += [f"--{group}.{dashed}", str(value)]
    return out


def run_one(variant: str, seed: int, max_steps: int, eval_every: int, root: Path) -> dict:
    """Train one seed of one variant until it passes or reaches max_steps; its log row."""
    run_dir = root / f"{variant}-seed{seed}"
    cmd = [sys.executable, "-m", "quadjax.train", "--no-progress", "--run-dir", str(run_dir), "--eval.stop-on-pass",
           "--refine.iterations", "0", "--run.total-steps", str(max_steps), "--eval.every", str(eval_every),
           "--run.seed", str(seed), "--run.no-policy-snapshots",
           # one seed on one device, as the recorded rows were run (the preset has since trained two)
           "--run.num-seeds", "1", "--run.cpu-devices", "1", *flags(VARIANTS[variant])]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    seconds = time.perf_counter() - t0
    with (run_dir / "metrics.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r.get("eval_crashes")]
    last = rows[-1]
    passed = float(last["eval_crashes"]) == 0 and float(last["eval_rmse_worst"]) <= 0.1
    best = min(rows, key=lambda r: (float(r["eval_crashes"]), float(r["eval_rmse_worst"])))
    return {"variant": variant, "seed": seed, "passed": passed, "seconds": round(seconds, 1),
            "env_steps": last["env_steps"], "updates": last["updates"], "eval_crashes": last["eval_crashes"],
            "eval_rmse_worst": last["eval_rmse_worst"], "eval_rmse_mean": last["eval_rmse_mean"],
            "best_crashes": best["eval_crashes"], "best_rmse_worst": best["eval_rmse_worst"],
            "max_steps": max_steps, "load_1min": round(os.getloadavg()[0], 2), "run_dir": str(run_dir)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", nargs="+", default=["base", "ln_n3"], choices=sorted(VARIANTS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--max-steps", type=int, default=20_000, help="vectorised env steps before giving up")
    parser.add_argument("--eval-every", type=int, default=2, help="chunks (250 steps) between evaluations")
    parser.add_argument("--root", default="/tmp/quadjax-ablations", help="where the runs are written")
    parser.add_argument("--list", action="store_true", help="print the variants and exit")
    args = parser.parse_args()
    if args.list:
        for name, overrides in VARIANTS.items():
            print(f"{name:14s} {' '.join(flags(overrides)) or '(the preset as it is)'}")
        return
    new = not LOG.exists()
    for seed in args.seeds:
        for variant in args.variants:
            row = run_one(variant, seed, args.max_steps, args.eval_every, Path(args.root))
            print(row, flush=True)
            with LOG.open("a", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=FIELDS)
                if new:
                    writer.writeheader()
                    new = False
                writer.writerow(row)


if __name__ == "__main__":
    main()
