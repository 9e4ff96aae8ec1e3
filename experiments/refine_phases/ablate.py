"""Refinement with and without random episode phases (`refine.random_phases`), from one SAC policy.

    python experiments/refine_phases/ablate.py --seeds 0 1 --iterations 400 --jobs 2

Each (variant, seed) refines `policies/paper_hover_sac.npz` (the SAC stage of the shipped hover
policy: 0 crashes, worst rmse 0.128 m in the hover check, so it fails at 0.1 m) on the
paper_hover preset with `python -m quadjax refine` for `--iterations` steps, evaluated every 50
iterations on the refinement's own 128 seeds (`--refine.eval-every 2`). The runs are selected
on those seeds and reported on others: the hover check (100 SPEC starts, 40 s) of the policy the
refinement kept (`refined_policy.npz`, its best evaluation) and of its last iterate. `--jobs 2`
runs two refinements at once (one core each on a 2-core machine: their wall times are then not
those of a run alone). A finished run (its out directory holds refined_policy.npz) is not run
again. Rows go to `ablations.csv` beside this file.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).parent
ROOT = HERE.parents[1]
START = ROOT / "policies" / "paper_hover_sac.npz"
VARIANTS = {"step0": "--refine.no-random-phases", "random_phases": "--refine.random-phases"}
"""Variant name -> the refine command's flag."""
FIELDS = ["variant", "seed", "iterations", "first_pass_iteration", "seconds_to_first_pass", "kept_iteration",
          "kept_eval_rmse_worst", "check_kept_crashes", "check_kept_rmse_worst", "check_last_crashes",
          "check_last_rmse_worst", "refine_seconds", "out"]


def refine(variant: str, seed: int, iterations: int, out: Path) -> None:
    """One refinement run (skipped when `out` already holds its result)."""
    if (out / "refined_policy.npz").exists():
        return
    cmd = [sys.executable, "-m", "quadjax", "refine", "--policy", str(START), "--iterations", str(iterations),
           "--run.seed", str(seed), VARIANTS[variant], "--refine.eval-every", "2", "--no-progress", "--out", str(out)]
    out.mkdir(parents=True, exist_ok=True)
    with (out / "command.log").open("w") as log:
        subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, check=True)


def summarize(variant: str, seed: int, iterations: int, out: Path) -> dict:
    """The run's first passing evaluation, the iterate it kept, and both hover checks."""
    from quadjax.inference import Policy
    from quadjax.rollout.evaluation import HOVER_CHECK_RMSE, hover_check

    with (out / "refine.csv").open() as f:
        evaluated = [r for r in csv.DictReader(f) if r["eval_rmse_worst"] != ""]
    passing = [r for r in evaluated
               if float(r["eval_crashes"]) == 0 and float(r["eval_rmse_worst"]) <= HOVER_CHECK_RMSE]
    kept = Policy.load(out / "refined_policy.npz")
    kept_iteration = int(kept.metadata["meta_refine_iterations"])
    kept_row = next(r for r in evaluated if int(r["iteration"]) == kept_iteration)
    row = {"variant": variant, "seed": seed, "iterations": iterations,
           "first_pass_iteration": passing[0]["iteration"] if passing else "never",
           "seconds_to_first_pass": passing[0]["wall_time_s"] if passing else "",
           "kept_iteration": kept_iteration,
           "kept_eval_rmse_worst": kept_row["eval_rmse_worst"],
           "refine_seconds": evaluated[-1]["wall_time_s"], "out": out.name}
    for name, path in (("kept", out / "refined_policy.npz"), ("last", out / "refine_last_policy.npz")):
        check = hover_check(Policy.load(path))
        row[f"check_{name}_crashes"], row[f"check_{name}_rmse_worst"] = check["crashes"], f"{check['rmse_worst']:.4f}"
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--iterations", type=int, default=400)
    parser.add_argument("--jobs", type=int, default=1, help="refinements run at once")
    parser.add_argument("--runs", type=Path, default=ROOT / "runs" / "refine_phases", help="where the runs go")
    args = parser.parse_args()
    todo = [(v, s, args.iterations, args.runs / f"{v}-seed{s}") for s in args.seeds for v in VARIANTS]
    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(lambda job: refine(*job), todo))
    rows = [summarize(*job) for job in todo]
    log = HERE / "ablations.csv"
    new = not log.exists()
    with log.open("a", newline="") as f:
        writer = csv.DictWriter(f, FIELDS)
        if new:
            writer.writeheader()
        writer.writerows(rows)
    for row in rows:
        print({k: row[k] for k in FIELDS if k != "out"})


if __name__ == "__main__":
    main()
