"""Robustness scenarios: `python -m quadjax scenarios`.

    python -m quadjax scenarios --policy robust=policies/robust.npz --policy paper_hover=policies/paper_hover.npz \\
        --out eval/scenarios                        # the shipped report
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

The first policy is checked against the robust preset's pass criteria (policies/robust.md,
`quadjax.report.scenarios.robust_targets`), with the second as its reference. Writes
`scenarios.md` (one table per scenario, the criteria) and `scenarios.json` into --out. Also
runnable as `python -m quadjax.cli.scenarios`.
"""

from __future__ import annotations

import dataclasses
import math
import shlex
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import tyro

from quadjax.baseline import BaselineConfig, BaselineController
from quadjax.cli._tyro import VehiclePreset, parse
from quadjax.policy.runtime import PolicyFileError
from quadjax.report.scenarios import SCENARIOS, ControllerFactory, run_scenarios, scenario_cases, write_scenario_report
from quadjax.rollout.evaluation import EvalError, check_policy, numpy_controller
from quadjax.runs.loading import load_policy
from quadjax.sim.params import make_params
from quadjax.sim.trajectories import HOLD_TIME

__all__ = ["Args", "main"]

PROG = "python -m quadjax scenarios"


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


@dataclasses.dataclass(frozen=True)
class Args:
    """The options of `python -m quadjax scenarios`."""

    policy: Annotated[tuple[str, ...], tyro.conf.UseAppendAction]
    """[NAME=]PATH of a policy (.npz, run directory, checkpoint; required); repeat to compare: first checked, second
    reference"""
    scenarios: tuple[str, ...] = tuple(SCENARIOS)
    """scenarios to fly (space- or comma-separated)"""
    out: str = "runs/scenarios"
    """report directory (the shipped report in eval/scenarios is regenerated with --out eval/scenarios)"""
    seeds: int = 100
    """perturbed starts per case"""
    duration: float = 40.0
    """seconds per run (> 5: rmse is taken over t >= 5 s)"""
    seed: int = 0
    """seed of the perturbations and wind directions"""
    baseline: bool = True
    """also fly the classical relaxed-hover baseline (designed for each failed rotor)"""
    vehicle_preset: VehiclePreset = "paper"
    """vehicle preset (quadjax.sim.params.PRESETS) the policies must match"""


def main(argv: list[str] | None = None) -> int:
    """Run `python -m quadjax scenarios`; returns the exit status (2: a bad argument or input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse(Args, argv, PROG, __doc__)
    try:
        if not args.policy:
            raise EvalError("--policy is required (repeat it to compare policies)")
        names = [n.strip() for item in args.scenarios for n in item.split(",") if n.strip()]
        scenario_cases(names)
        if args.seeds < 1:
            raise EvalError(f"--seeds must be >= 1, got {args.seeds}")
        if Path(args.out).exists() and not Path(args.out).is_dir():  # found out before the flights, not after
            raise EvalError(f"--out {args.out} is a file, not a directory")
        if not (math.isfinite(args.duration) and args.duration > HOLD_TIME):
            raise EvalError(f"--duration must be finite and > {HOLD_TIME:g} (s; rmse is taken over t >= "
                            f"{HOLD_TIME:g} s), got {args.duration}")
        controllers = dict(_policy_factory(spec, args.vehicle_preset) for spec in args.policy)
        if len(controllers) != len(args.policy):
            raise EvalError("two --policy entries have the same name; name them NAME=PATH")
        if args.baseline:
            if "baseline" in controllers:
                raise EvalError("the name 'baseline' is the classical controller's; name the policy otherwise "
                                "(NAME=PATH) or pass --no-baseline")
            controllers["baseline"] = _baseline_factory(args.vehicle_preset)
        t0 = time.perf_counter()
        results = run_scenarios(controllers, names, seeds=args.seeds, duration_s=args.duration, seed=args.seed)
        results["seconds"] = time.perf_counter() - t0
        results["command"] = f"{PROG} " + " ".join(shlex.quote(a) for a in argv)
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
