"""Robustness scenarios: `python -m quadjax scenarios`.

    python -m quadjax scenarios --policy robust=policies/robust.npz --policy paper_hover=policies/paper_hover.npz \\
        --out eval/scenarios
    python -m quadjax scenarios --policy policies/robust.npz --seeds 4 --duration 6 --scenarios rotors,upset

Named groups of evaluation cases (`quadjax.report.scenarios.SCENARIOS`), flown by every given
policy (through `quadjax.policy.runtime`, as a user runs it) and by the classical relaxed-hover
baseline (designed for each failed rotor) on the same seeds, 40 s each:

  paper    the paper's five maneuvers, rotor 1 failed, nominal vehicle, no wind;
  rotors   hover and circle_xy with each of the four rotors failed;
  upset    hover after a failure mid-flight (`randomization.UPSET_START`: up to 30 deg of
           tilt, 2 rad/s, 1 m/s, PWMs near hover), each rotor failed;
  wind     the saddle at wind levels 0..5 m/s (SPEC section 5 gusts);
  corners  hover at the 64 corners of the domain randomisation box (`randomization.param_corners`).

The first policy is checked against the robust preset's pass criteria (issue 7), with the
second as its reference. Writes `scenarios.md` (one table per scenario, the criteria) and
`scenarios.json` into --out. Also runnable as `python -m quadjax.cli.scenarios`.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from quadjax.baseline import BaselineConfig, BaselineController
from quadjax.policy.runtime import PolicyFileError
from quadjax.report.scenarios import SCENARIOS, ControllerFactory, run_scenarios, scenario_cases, write_scenario_report
from quadjax.rollout.evaluation import EvalError, check_policy, numpy_controller
from quadjax.runs.loading import load_policy
from quadjax.sim.params import make_params

__all__ = ["build_parser", "main"]


def _policy_factory(spec: str, preset: str) -> tuple[str, ControllerFactory]:
    name, _, path = spec.rpartition("=")
    policy, _ = load_policy(path)
    check_policy(policy, preset, make_params(preset))
    controller = numpy_controller(policy)
    return name or Path(path).stem, lambda rotor: controller


def _baseline_factory(preset: str) -> ControllerFactory:
    params = make_params(preset)
    designed: dict[int, Any] = {}  # one design (and one simulation) per rotor

    def factory(rotor: int) -> Any:
        if rotor not in designed:
            designed[rotor] = BaselineController(params, BaselineConfig(failed_rotor=rotor))
        return designed[rotor]
    return factory


def build_parser() -> argparse.ArgumentParser:
    """The `python -m quadjax scenarios` command line."""
    parser = argparse.ArgumentParser(prog="python -m quadjax scenarios", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("--policy", action="append", required=True,
                        help="[NAME=]PATH of an exported policy, run directory or checkpoint; repeat to compare. "
                             "The first is the one checked against the robust criteria, the second its reference")
    parser.add_argument("--scenarios", default=",".join(SCENARIOS), help=f"comma list (default {','.join(SCENARIOS)})")
    parser.add_argument("--out", default="eval/scenarios", help="report directory (default eval/scenarios)")
    parser.add_argument("--seeds", type=int, default=100, help="perturbed starts per case (default 100)")
    parser.add_argument("--duration", type=float, default=40.0, help="seconds per run (default 40)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-baseline", action="store_true", help="leave the classical baseline out")
    parser.add_argument("--preset", default="paper", help="parameter preset the policies must match (default paper)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run `python -m quadjax scenarios`; returns the exit status (2: a bad argument or input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        names = [n.strip() for n in args.scenarios.split(",") if n.strip()]
        scenario_cases(names)
        if args.seeds < 1:
            raise EvalError(f"--seeds must be >= 1, got {args.seeds}")
        if Path(args.out).exists() and not Path(args.out).is_dir():  # found out before the flights, not after
            raise EvalError(f"--out {args.out} is a file, not a directory")
        if not args.duration > 5.0:
            raise EvalError(f"--duration must be > 5 (s; rmse is taken over t >= 5 s), got {args.duration}")
        controllers = dict(_policy_factory(spec, args.preset) for spec in args.policy)
        if len(controllers) != len(args.policy):
            raise EvalError("two --policy entries have the same name; name them NAME=PATH")
        if not args.no_baseline:
            if "baseline" in controllers:
                raise EvalError("the name 'baseline' is the classical controller's; name the policy otherwise "
                                "(NAME=PATH) or pass --no-baseline")
            controllers["baseline"] = _baseline_factory(args.preset)
        t0 = time.perf_counter()
        results = run_scenarios(controllers, names, seeds=args.seeds, duration_s=args.duration, seed=args.seed)
        results["seconds"] = time.perf_counter() - t0
        results["command"] = "python -m quadjax scenarios " + " ".join(shlex.quote(a) for a in argv)
        policy_names = list(controllers)
        reference = policy_names[1] if len(args.policy) > 1 else None
        path = write_scenario_report(results, args.out, policy_names[0], reference)
    except (EvalError, PolicyFileError, ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for t in results["targets"]:
        print(f"{'PASS' if t['passed'] else 'FAIL'}  {t['criterion']}: {t['figure']}")
    print(f"\nreport: {path}  ({results['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
