"""Wall time of the full evaluation suite (`python -m quadjax.eval`) with both controllers.

    python benchmarks/eval_suite.py [--policy policies/paper_hover.npz] [--seeds 100]

The suite: five SPEC maneuvers, each also with 2 m/s wind, plus the robustness sweep
on the hover (wind 0..5 m/s; mass, inertia and thrust coefficient x0.8..1.2), 40 s
each, `--seeds` perturbed starts per case; for the shipped policy (NumPy, through
`quadjax.inference`) and the relaxed-hover baseline (JAX). Prints the figures with
the machine and writes the `eval_suite` section of benchmarks/RESULTS.md. Target: at
most 2 minutes for everything at 100 seeds.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import machine_description, write_section  # noqa: E402

from quadjax.report.suite import run_suite  # noqa: E402
from quadjax.runs.loading import load_policy  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", default="policies/paper_hover.npz")
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md alone")
    args = parser.parse_args()
    load_start = os.getloadavg()[0]
    t0 = time.perf_counter()
    policy, source = load_policy(args.policy)
    results = run_suite(policy, seeds=args.seeds, policy_path=source)
    total = time.perf_counter() - t0
    load_end = os.getloadavg()[0]
    cases = results["total_cases"]
    lines = [
        "## Evaluation suite (`benchmarks/eval_suite.py`)",
        "",
        f"`python benchmarks/eval_suite.py --policy {args.policy} --seeds {args.seeds}`",
        "",
        f"Machine: {machine_description()}. Load average (1 min) {load_start:.1f} at the start and "
        f"{load_end:.1f} at the end (the machine is shared with other jobs).",
        "",
        f"{cases} cases (5 maneuvers, each also with 2 m/s wind, and the robustness sweep on the hover) x "
        f"{args.seeds} seeds x 40 s = {cases * args.seeds:,} runs of 4,000 steps per controller, each controller "
        "in one jitted, vmapped scan (the policy through `jax.pure_callback` into NumPy, the baseline in JAX).",
        "",
        "| controller | compile (s) | total (s) | env steps/s (total) |",
        "|---|---|---|---|",
    ]
    for name, r in results["controllers"].items():
        steps = cases * args.seeds * 4000
        lines.append(f"| {name} | {r['compile_seconds']:.1f} | {r['seconds']:.1f} | {steps / r['seconds']:,.0f} |")
    design = results["baseline_design"]["design_seconds"]
    verdict = "met" if total <= 120 else "**not met**"
    lines += ["", f"Baseline design (equilibria, linearisations, LQR schedule): {design:.1f} s. "
              f"**Whole suite, both controllers, from loading the policy: {total:.1f} s** "
              f"(target 120 s: {verdict}). Figures and report writing are not included."]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        write_section("eval_suite", body)


if __name__ == "__main__":
    main()
