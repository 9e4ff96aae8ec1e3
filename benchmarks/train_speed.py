"""Time from a cold start to a passing hover policy, per seed, for the training command.

    python benchmarks/train_speed.py --seeds 10 12 14 16 18      # the default pipeline (two seeds a run)
    python benchmarks/train_speed.py --seeds 0 2 --preset quick --no-write   # quick trains two seeds a run too
    python benchmarks/train_speed.py --seeds 2 -- --sac.n-step 1  # any training flag after --

Each seed is one `python -m quadjax.train` process (imports and compilation on the clock) on
the preset with `--eval.stop-on-pass`: SAC stops at its first passing evaluation (128 SPEC hover
starts, 40 s, no crash and worst-seed rmse <= 0.1 m), or at the preset's step budget, when the
refinement through the simulator takes over and stops at its first passing evaluation. The
command ends with its own SPEC hover check of the policy to fly (100 seeds, through
`quadjax.inference`, other starts than the training evaluations'; `hover_check.json`), which
decides whether the seed passed (at the preset's `eval.pass_rmse`: 0.1 m, the hover check's, for
paper_hover; 0.3 m for quick). The clock is the process's wall time less that check's; the whole
command's time is given too. "SAC alone" is the time at which SAC's own evaluation
passed, when it did. For a population (`run.num_seeds` K > 1, the default preset's two seeds side
by side) a run seeded S trains seeds S to S + K - 1 and the table names the member whose policy
passed; give runs seeds K apart (`--seeds 10 12 14 16 18` for K = 2) so that no seed is trained in
two runs. Median and worst over the runs go to benchmarks/RESULTS.md (section train_speed) with the
machine and its load.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _report import machine_description, write_section  # noqa: E402

from quadjax.agents.config import DEFAULT_PRESET, load_preset  # noqa: E402
from quadjax.cli._tyro import parse_config  # noqa: E402


def _sac_pass_time(run_dir: Path, pass_rmse: float) -> float | None:
    """Wall time (s, the trainer's clock) of SAC's first passing evaluation, None if none."""
    with (run_dir / "metrics.csv").open() as f:
        for row in csv.DictReader(f):
            if row.get("eval_crashes") and float(row["eval_crashes"]) == 0 and float(
                    row["eval_rmse_worst"]) <= pass_rmse:
                return float(row["wall_time_s"])
    return None


def run_seed(preset: str, seed: int, extra: list[str], root: Path, pass_rmse: float) -> dict:
    """One cold-start training run of `preset` with `seed` (and the flags `extra`); its times and
    hover check, and when SAC's own evaluation first passed at `pass_rmse`."""
    run_dir = root / f"{preset}-seed{seed}"
    cmd = [sys.executable, "-m", "quadjax.train", "--preset", preset, "--no-progress", "--run-dir", str(run_dir),
           "--run.seed", str(seed), "--eval.stop-on-pass", *extra]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    whole = time.perf_counter() - t0
    load = os.getloadavg()[0]
    check = json.loads((run_dir / "hover_check.json").read_text())  # the command's closing hover check
    seconds = whole - check["seconds"]
    with (run_dir / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    member = int(float(rows[-1].get("eval_member") or 0))  # a population's best evaluated member (0: one seed)
    refined = (run_dir / "refine.csv").exists()
    refine_steps = 0
    if refined:
        with (run_dir / "refine.csv").open() as f:
            refine_steps = int(list(csv.DictReader(f))[-1]["iteration"])
    return {"seed": seed, "seconds": seconds, "whole_s": whole, "passed": check["passed"], "crashes": check["crashes"],
            "rmse_worst": check["rmse_worst"], "sac_updates": int(rows[-1]["updates"]), "member_seed": seed + member,
            "sac_pass_s": _sac_pass_time(run_dir, pass_rmse), "refine_steps": refine_steps,
            "policy": check["policy"], "load_1min": load}


def _summary(values: list[float | None], budget: str) -> str:
    """Median and worst of per-seed times; a seed without a time did not pass within the budget."""
    done = [v for v in values if v is not None]
    if len(done) == len(values):
        return f"median **{statistics.median(values):.0f} s**, worst **{max(values):.0f} s**"
    if not done:
        return f"none within {budget}"
    return (f"median of those {statistics.median(done):.0f} s, worst {max(done):.0f} s; "
            f"{len(values) - len(done)} not within {budget}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="paper_hover")
    parser.add_argument("--seeds", nargs="+", type=int,
                        help="run seeds (default: five runs whose members do not overlap, 0 2 4 6 8 for a "
                             "population of two)")
    parser.add_argument("--root", help="where the runs are written (default: a temporary folder)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave RESULTS.md alone")
    parser.add_argument("--section", help="the RESULTS.md section to write (default: train_speed for the "
                        "default preset, train_speed_PRESET for another)")
    parser.add_argument("extra", nargs="*", help="training flags for every run (after --)")
    args = parser.parse_args()
    root = Path(args.root or tempfile.mkdtemp(prefix="quadjax-train-speed-"))
    config = parse_config(load_preset(args.preset), list(args.extra), "train_speed.py", "")  # what every run trains
    args.seeds = args.seeds or [i * config.run.num_seeds for i in range(5)]
    section = args.section or ("train_speed" if args.preset == DEFAULT_PRESET else f"train_speed_{args.preset}")
    results = []
    for seed in args.seeds:
        r = run_seed(args.preset, seed, args.extra, root, config.eval.pass_rmse)
        results.append(r)
        sac = f"{r['sac_pass_s']:.0f} s" if r["sac_pass_s"] is not None else "never"
        print(f"seed {seed}: {r['seconds']:.0f} s, hover check {'passed' if r['passed'] else 'FAILED'} "
              f"({r['crashes']} crashes, worst {r['rmse_worst']:.3f} m), SAC alone {sac}, "
              f"{r['refine_steps']} refinement steps, load {r['load_1min']:.1f}", flush=True)

    budget = f"{config.run.total_steps} SAC steps"
    pipeline = [r["seconds"] if r["passed"] else None for r in results]
    sac_alone = [r["sac_pass_s"] for r in results]
    seeds = " ".join(map(str, args.seeds))
    population = config.run.num_seeds > 1
    members = (f"; a population of {config.run.num_seeds} split by {config.run.population_split} over "
               f"{config.run.cpu_devices} CPU devices: run seed S trains seeds S to S + {config.run.num_seeds - 1} "
               "and stops when its best member passes" if population else "")
    lines = [
        f"Machine: {machine_description()}",
        f"Command: `python benchmarks/train_speed.py --preset {args.preset} --seeds {seeds}"
        + (f" -- {' '.join(args.extra)}" if args.extra else "") + "`",
        f"Preset: {args.preset} ({config.sac.num_envs} envs, {config.sac.updates_per_step} updates/step, "
        f"n-step {config.sac.n_step}, critic LayerNorm {config.sac.critic_layer_norm}, initial alpha "
        f"{config.sac.init_alpha:g}{members}; budget {budget}, then up to {config.refine.iterations} refinement steps; "
        f"evaluations on {config.eval.seeds} starts" + (f", a pass confirmed on {config.eval.confirm} x "
                                                       f"{config.eval.seeds} more" if config.eval.confirm else "")
        + ")",
        "",
        "| seed | cold start to a passing policy (s) | whole command, its hover check included (s) "
        "| hover check of the policy to fly (100 seeds) | SAC alone passed at (s) | SAC updates"
        + (" (each member) | member flown" if population else "") + " | refinement steps | load (1 min) |",
        "|---|---|---|---|---|---|---|---|" + ("---|" if population else ""),
    ]
    for r in results:
        check = f"{'pass' if r['passed'] else 'FAIL'}: {r['crashes']} crashes, worst {r['rmse_worst']:.3f} m"
        sac = f"{r['sac_pass_s']:.0f}" if r["sac_pass_s"] is not None else "never"
        passed_by = f" | seed {r['member_seed']}" if population else ""
        lines.append(f"| {r['seed']} | {r['seconds']:.0f} | {r['whole_s']:.0f} | {check} | {sac} | {r['sac_updates']}"
                     f"{passed_by} | {r['refine_steps']} | {r['load_1min']:.1f} |")
    command = "Default pipeline" if args.preset == DEFAULT_PRESET else f"The {args.preset} command"
    lines += ["", f"{command}: {sum(p is not None for p in pipeline)} of {len(pipeline)} seeds pass; "
              f"{_summary(pipeline, budget)}.",
              f"SAC alone: {sum(s is not None for s in sac_alone)} of {len(sac_alone)} seeds pass; "
              f"{_summary(sac_alone, budget)}."]
    title = "Training speed" + (f", preset {args.preset}" if section != "train_speed" else "")
    text = f"## {title} (`benchmarks/train_speed.py`)\n\n" + "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section(section, text)


if __name__ == "__main__":
    main()
