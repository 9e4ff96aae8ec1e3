"""Robustness scenarios: `python -m quadjax.scenarios`.

    python -m quadjax.scenarios --policy robust=policies/robust.npz --policy paper_hover=policies/paper_hover.npz \\
        --out eval/scenarios
    python -m quadjax.scenarios --policy policies/robust.npz --seeds 4 --duration 6 --scenarios rotors,upset

Named groups of evaluation cases (`SCENARIOS`), flown by every given policy (through
`quadjax.inference`, as a user runs it) and by the classical relaxed-hover baseline
(designed for each failed rotor) on the same seeds, 40 s each:

  paper    the paper's five maneuvers, rotor 1 failed, nominal vehicle, no wind;
  rotors   hover and circle_xy with each of the four rotors failed;
  upset    hover after a failure mid-flight (`randomization.UPSET_START`: up to 30 deg of
           tilt, 2 rad/s, 1 m/s, PWMs near hover), each rotor failed;
  wind     the saddle at wind levels 0..5 m/s (SPEC section 5 gusts);
  corners  hover at the 64 corners of the domain randomisation box (`randomization.param_corners`).

`robust_targets` checks the robust preset's pass criteria (issue 7) against the figures.
Writes `scenarios.md` (one table per scenario, the criteria) and `scenarios.json` into --out.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from quadjax._machine import machine_description
from quadjax.evaluation import Case
from quadjax.randomization import param_corners
from quadjax.trajectories import MANEUVERS

__all__ = ["SCENARIOS", "scenario_cases", "run_scenarios", "robust_targets", "write_scenario_report", "main"]

ROTORS = (1, 2, 3, 4)
WIND_LEVELS = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)
_CORNER_FIELDS = {"mass": "mass_scale", "inertia": "inertia_scale", "k_thrust": "k_thrust_scale",
                  "k_torque": "k_torque_scale", "motor_tau": "motor_tau_scale", "k_yaw": "k_yaw_scale"}

SCENARIOS: dict[str, list[Case]] = {
    "paper": [Case(m, failed_rotor=1) for m in MANEUVERS],
    "rotors": [Case(m, failed_rotor=k) for k in ROTORS for m in ("hover", "circle_xy")],
    "upset": [Case("hover", failed_rotor=k, start="upset") for k in ROTORS],
    "wind": [Case("saddle", v, failed_rotor=1) for v in WIND_LEVELS],
    "corners": [Case("hover", failed_rotor=1, **{_CORNER_FIELDS[n]: s for n, s in corner.items()})
                for corner in param_corners()],
}
"""Scenario name -> its cases (each with its failed rotor)."""

ControllerFactory = Callable[[int], Any]
"""failed rotor (1..4) -> a `quadjax.evaluation.Controller` for it (the same object for the
same rotor: cases with one controller are simulated together)."""


def scenario_cases(names: tuple[str, ...] | list[str] = tuple(SCENARIOS)) -> list[Case]:
    """The cases of the named scenarios, without duplicates, in order."""
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise ValueError(f"unknown scenario(s) {unknown}; choose from {', '.join(SCENARIOS)}")
    out: dict[str, Case] = {}
    for name in names:
        for case in SCENARIOS[name]:
            out.setdefault(case.label, case)
    return list(out.values())


def run_scenarios(controllers: dict[str, ControllerFactory], names: tuple[str, ...] | list[str] = tuple(SCENARIOS),
                  *, seeds: int = 100, duration_s: float = 40.0, seed: int = 0, params: Any = None) -> dict:
    """Fly every case of the named scenarios with every controller, on the same seeds.

    Each case is flown by the controller its factory makes for the case's failed rotor;
    the cases that share a controller are one vmapped simulation (`run_cases`)."""
    from quadjax.evaluation import run_cases
    from quadjax.params import make_params

    params = params or make_params("paper")
    cases = scenario_cases(names)
    results: dict[str, Any] = {
        "scenarios": {n: [c.label for c in SCENARIOS[n]] for n in names}, "seeds": seeds, "duration_s": duration_s,
        "seed": seed, "machine": machine_description(), "controllers": {},
    }
    for cname, factory in controllers.items():
        metrics: dict[str, dict] = {}
        t0 = time.perf_counter()
        # One simulation per distinct controller: a policy that serves every rotor flies all cases at once.
        groups: dict[int, tuple[Any, list[Case]]] = {}
        for case in cases:
            ctrl = factory(case.failed_rotor)
            groups.setdefault(id(ctrl), (ctrl, []))[1].append(case)
        for ctrl, group in groups.values():
            run = run_cases(ctrl, group, seeds, duration_s=duration_s, seed=seed, params=params, record=0)
            metrics.update({m["case"]: m for m in run.metrics})
        results["controllers"][cname] = {"metrics": metrics, "seconds": time.perf_counter() - t0}
    return results


def _worst(metrics: dict[str, dict], labels: list[str], key: str) -> tuple[float, str]:
    values = [(float(metrics[lab][key]), lab) for lab in labels]
    return max(values)


def robust_targets(results: dict, policy: str, reference: str | None = None, hover_rmse: float = 0.1,
                   tolerance: float = 0.2) -> list[dict]:
    """Issue 7's pass criteria for controller `policy`, each {criterion, figure, passed}.

    `reference` (the paper-setting policy) is what the paper maneuvers are compared with:
    the policy's mean rmse (crash = inf) on each may exceed the reference's by at most
    `tolerance`. Criteria whose scenario was not run are left out."""
    m = results["controllers"][policy]["metrics"]
    sc = results["scenarios"]
    out = []

    def add(criterion: str, figure: str, passed: bool) -> None:
        out.append({"criterion": criterion, "figure": figure, "passed": bool(passed)})

    if "rotors" in sc:
        crashes, case = _worst(m, sc["rotors"], "crashes")
        add("no crash with any rotor failed, hover and circle_xy", f"most crashes {crashes:g} ({case})", crashes == 0)
        hover = [lab for lab in sc["rotors"] if lab.startswith("hover")]
        rmse, case = _worst(m, hover, "rmse_worst")
        add(f"hover worst-seed rmse <= {hover_rmse} m with each rotor failed", f"{rmse:.3f} m ({case})",
            rmse <= hover_rmse)
    if "upset" in sc:
        crashes, case = _worst(m, sc["upset"], "crashes")
        add("no crash in upset recovery (each rotor)", f"most crashes {crashes:g} ({case})", crashes == 0)
    if "wind" in sc:
        crashes, case = _worst(m, sc["wind"], "crashes")
        add("no crash on the saddle with wind up to 5 m/s", f"most crashes {crashes:g} ({case})", crashes == 0)
    if "corners" in sc:
        rmse, case = _worst(m, sc["corners"], "rmse_worst")
        crashing = sum(m[lab]["crashes"] > 0 for lab in sc["corners"])
        meeting = sum(m[lab]["crashes"] == 0 and float(m[lab]["rmse_worst"]) <= hover_rmse for lab in sc["corners"])
        above = len(sc["corners"]) - crashing - meeting
        fly = "flies" if above == 1 else "fly"
        add(f"hover worst-seed rmse <= {hover_rmse} m at every parameter corner",
            f"{crashing} of {len(sc['corners'])} corners crash, {above} {fly} above {hover_rmse} m, {meeting} within; "
            f"worst {rmse:.3f} m ({case})", crashing == 0 and rmse <= hover_rmse)
    if "paper" in sc and reference is not None:
        ref = results["controllers"][reference]["metrics"]
        ratios = {lab: float(m[lab]["rmse_mean"]) / float(ref[lab]["rmse_mean"]) for lab in sc["paper"]}
        worst = max(ratios, key=ratios.get)
        add(f"paper maneuvers: mean rmse at most {1 + tolerance:g} x {reference}'s",
            f"worst ratio {ratios[worst]:.2f} ({worst})", ratios[worst] <= 1 + tolerance)
    return out


def _cell(metrics: dict, seeds: int) -> str:
    from quadjax.report import fmt

    return f"{metrics['crashes']}/{seeds} | {fmt(metrics['rmse_worst_flown'])} | {fmt(metrics['rmse_mean_flown'])}"


def _case_rows(results: dict, labels: list[str]) -> list[str]:
    """One table row per case: crashes / worst / mean rmse of each controller."""
    names, seeds = list(results["controllers"]), results["seeds"]
    return [f"| {lab} | " + " | ".join(_cell(results["controllers"][n]["metrics"][lab], seeds) for n in names) + " |"
            for lab in labels]


def scenario_tables(results: dict) -> str:
    """Markdown: per scenario, crashes / worst rmse / mean rmse (flown seeds) of each controller.
    The corners scenario is summarised over all corners and over the corners flown without a crash,
    then listed corner by corner."""
    names = list(results["controllers"])
    seeds = results["seeds"]
    head = "| case | " + " | ".join(f"{n}: crashes | worst rmse (m) | mean rmse (m)" for n in names) + " |"
    rule = "|---|" + "---|---|---|" * len(names)
    parts = []
    for scenario, labels in results["scenarios"].items():
        parts += [f"### {scenario}", "", head, rule]
        if scenario == "corners":
            for title, pick in (("all corners", labels), ("corners with no crash", None)):
                row = [f"{title}"]
                for n in names:
                    m = results["controllers"][n]["metrics"]
                    chosen = pick if pick is not None else [lab for lab in labels if m[lab]["crashes"] == 0]
                    if not chosen:
                        row.append("0 corners | - | -")
                        continue
                    crashes = sum(m[lab]["crashes"] for lab in chosen)
                    worst, case = _worst(m, chosen, "rmse_worst")
                    worst_text = f"{worst:.3f} ({case})" if np.isfinite(worst) else "crashed"
                    flown = [float(m[lab]["rmse_mean_flown"]) for lab in chosen
                             if m[lab]["rmse_mean_flown"] is not None and np.isfinite(m[lab]["rmse_mean_flown"])]
                    mean_text = f"{np.mean(flown):.3f}" if flown else "-"
                    row.append(f"{crashes}/{seeds * len(chosen)} in {len(chosen)} corners | {worst_text} | {mean_text}")
                parts.append("| " + " | ".join(row) + " |")
            parts += ["", "Each corner:", "", head, rule]
            parts += _case_rows(results, labels)
        else:
            parts += _case_rows(results, labels)
        parts.append("")
    return "\n".join(parts)


def write_scenario_report(results: dict, out_dir: str | Path, policy: str | None = None,
                          reference: str | None = None) -> Path:
    """Write scenarios.md and scenarios.json into `out_dir`; returns the .md path."""
    from quadjax.report import _jsonable

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lines = ["# Robustness scenarios", "",
             f"{results['seeds']} seeds per case, {results['duration_s']:g} s each, seed {results['seed']}; "
             f"machine: {results['machine']}.", ""]
    if results.get("command"):
        lines += ["Reproduce: `" + results["command"] + "`", ""]
    if policy is not None:
        targets = robust_targets(results, policy, reference)
        results["targets"] = targets
        lines += [f"## Criteria for {policy}", "", "| criterion | figure | met |", "|---|---|---|"]
        lines += [f"| {t['criterion']} | {t['figure']} | {'yes' if t['passed'] else '**no**'} |" for t in targets]
        lines.append("")
    lines += ["## Scenarios", "", "rmse over t >= 5 s of the seeds that did not crash.", "",
              scenario_tables(results)]
    for name, res in results["controllers"].items():
        lines.append(f"{name}: {res['seconds']:.0f} s of simulation.  ")
    path = out / "scenarios.md"
    path.write_text("\n".join(lines) + "\n")
    (out / "scenarios.json").write_text(json.dumps(_jsonable(results), indent=1) + "\n")
    return path


def _policy_factory(spec: str, preset: str) -> tuple[str, ControllerFactory]:
    from quadjax.eval import check_policy, load_policy
    from quadjax.evaluation import numpy_controller
    from quadjax.params import make_params

    name, _, path = spec.rpartition("=")
    policy, _ = load_policy(path)
    check_policy(policy, preset, make_params(preset))
    controller = numpy_controller(policy)
    return name or Path(path).stem, lambda rotor: controller


def _baseline_factory(preset: str) -> ControllerFactory:
    from quadjax.baseline import BaselineConfig, BaselineController
    from quadjax.params import make_params

    params = make_params(preset)
    designed: dict[int, Any] = {}  # one design (and one simulation) per rotor

    def factory(rotor: int) -> Any:
        if rotor not in designed:
            designed[rotor] = BaselineController(params, BaselineConfig(failed_rotor=rotor))
        return designed[rotor]
    return factory


def build_parser() -> argparse.ArgumentParser:
    """The `python -m quadjax.scenarios` command line."""
    parser = argparse.ArgumentParser(prog="python -m quadjax.scenarios", description=__doc__.split("\n\n")[0],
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
    """Run `python -m quadjax.scenarios`; returns the exit status (2: a bad argument or input)."""
    from quadjax.eval import EvalError
    from quadjax.inference import PolicyFileError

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
        results["command"] = "python -m quadjax.scenarios " + " ".join(shlex.quote(a) for a in argv)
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
