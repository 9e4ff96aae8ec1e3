"""Robustness scenarios: `SCENARIOS`, `run_scenarios`, `robust_targets`, `write_scenario_report`.

Named groups of evaluation cases (`SCENARIOS`), flown by every given policy (through
`quadjax.policy.runtime`, as a user runs it) and by the classical relaxed-hover baseline
(designed for each failed rotor) on the same seeds, 40 s each:

  paper    the paper's five maneuvers, rotor 1 failed, nominal vehicle, no wind;
  rotors   hover and circle_xy with each of the four rotors failed;
  upset    hover after a failure mid-flight (`randomization.UPSET_START`: up to 30 deg of
           tilt, 2 rad/s, 1 m/s, PWMs near hover), each rotor failed;
  wind     the saddle at wind levels 0..5 m/s (SPEC section 5 gusts);
  corners  hover at the 64 corners of the domain randomisation box (`randomization.param_corners`).

`robust_targets` checks the robust preset's pass criteria (policies/robust.md) against the figures.
`write_scenario_report` writes `scenarios.md` (one table per scenario, the criteria) and
`scenarios.json` into a directory. The command line is `python -m quadjax scenarios`
(`quadjax.cli.scenarios`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from quadjax.report.tables import _jsonable, fmt
from quadjax.rollout.evaluation import Case, run_cases
from quadjax.sim.params import ROTORS, make_params
from quadjax.sim.randomization import param_corners
from quadjax.sim.trajectories import MANEUVERS
from quadjax.utils import machine_description

__all__ = ["SCENARIOS", "scenario_cases", "run_scenarios", "robust_targets", "write_scenario_report"]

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
"""failed rotor (1..4) -> a `quadjax.rollout.evaluation.Controller` for it (the same object for the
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
