"""The SPEC section 5 evaluation suite of a policy and the classical baseline: `run_suite`.

`run_suite(policy)` flies the five maneuvers (hover, land, circle_xy, circle_yz, saddle),
each also with wind (level 2 m/s by default), over many seeds at once (one vmapped JAX
simulation per controller, `quadjax.rollout.evaluation.run_cases`), 40 s each with rotor 1
failed at t = 0, for the learned policy (a `quadjax.policy.runtime.Policy`, exactly as a
user imports it; `quadjax.runs.loading.load_policy` also makes one from a training run or
checkpoint) and for the relaxed-hover baseline (`quadjax.baseline`), on the same seeds,
and a robustness sweep (wind level 0..5 m/s, mass, inertia and thrust coefficient scaled
by 0.8..1.2, on the hover); `quadjax.report.tables.write_report` turns its results into
`report.md`, `summary.md`, `summary.json` and the PNGs. `write_videos` renders the recorded
saddle of each controller with MuJoCo (`quadjax.report.render`). The command line is
`python -m quadjax.eval` (`quadjax.cli.eval`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from quadjax.baseline import BaselineConfig, BaselineController
from quadjax.policy.runtime import Policy
from quadjax.report.render import VideoConfig, render_rollout
from quadjax.rollout.evaluation import Case, EvalError, check_policy, numpy_controller, run_cases
from quadjax.sim.params import make_params
from quadjax.sim.trajectories import MANEUVERS
from quadjax.utils import machine_description

__all__ = ["run_suite", "suite_cases", "write_videos"]

SWEEP_WIND = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)
SWEEP_SCALES = (0.8, 0.9, 1.0, 1.1, 1.2)


# -- The suite -----------------------------------------------------------------------------


def suite_cases(maneuvers: tuple[str, ...] = MANEUVERS, wind_level: float = 2.0, sweep: bool = True,
                sweep_maneuver: str = "hover") -> tuple[list, list[str], list[str]]:
    """(all cases, labels of the main cases, labels of the sweep cases), without duplicates."""
    for m in (*maneuvers, sweep_maneuver):
        if m not in MANEUVERS:
            raise EvalError(f"unknown maneuver {m!r}; choose from {', '.join(MANEUVERS)}")
    main = [Case(m) for m in maneuvers] + ([Case(m, wind_level) for m in maneuvers] if wind_level > 0 else [])
    sweep_cases = []
    if sweep:
        sweep_cases += [Case(sweep_maneuver, v) for v in SWEEP_WIND]
        for field in ("mass_scale", "inertia_scale", "k_thrust_scale"):
            sweep_cases += [Case(sweep_maneuver, **{field: s}) for s in SWEEP_SCALES]
    cases, seen = [], set()
    for c in main + sweep_cases:
        if c.label not in seen:
            seen.add(c.label)
            cases.append(c)
    return cases, [c.label for c in main], list(dict.fromkeys(c.label for c in sweep_cases))


def _records(run, figure_cases: list[str]) -> dict[str, dict]:
    out = {}
    labels = [c.label for c in run.cases]
    for case in figure_cases:
        rec = run.recorded(labels.index(case))
        out[case] = {"time": np.asarray(rec.time), "position": np.asarray(rec.position)[:, 0],
                     "goal": np.asarray(rec.goal)[:, 0], "pwm": np.asarray(rec.pwm)[:, 0],
                     "quaternion": np.asarray(rec.quaternion)[:, 0],  # for --video
                     "active": np.asarray(rec.active)[:, 0], "crashed": bool(np.asarray(rec.crashed)[:, 0].max() > 0.5)}
    return out


def run_suite(policy: Policy, *, policy_name: str = "policy", seeds: int = 100, duration_s: float = 40.0,
              maneuvers: tuple[str, ...] = MANEUVERS, wind_level: float = 2.0, sweep: bool = True,
              sweep_maneuver: str = "hover", preset: str = "paper", failed_rotor: int = 1, seed: int = 0,
              baseline: bool = True, command: str = "", policy_path: str = "") -> dict:
    """Run every case for the policy and (unless `baseline` is false) the relaxed-hover
    baseline on the same seeds; returns what `quadjax.report.tables.write_report` needs."""
    params = make_params(preset)
    check_policy(policy, preset, params)
    cases, main_cases, sweep_cases = suite_cases(maneuvers, wind_level, sweep, sweep_maneuver)
    figure_cases = [c for c in main_cases if c in maneuvers] + [f"{m}_wind{wind_level:g}" for m in maneuvers
                                                                if m == "saddle" and wind_level > 0]
    controllers: dict[str, Any] = {policy_name: numpy_controller(policy)}
    design = None
    if baseline:
        t0 = time.perf_counter()
        ctrl = BaselineController(params, _baseline_config(failed_rotor))
        design = {**ctrl.describe(), "design_seconds": time.perf_counter() - t0}
        controllers["baseline"] = ctrl
    results: dict[str, Any] = {
        "policy": policy_path, "policy_name": policy_name, "preset": preset, "seeds": seeds,
        "duration_s": duration_s, "wind_level": wind_level, "failed_rotor": failed_rotor, "seed": seed,
        "main_cases": main_cases, "sweep_cases": sweep_cases, "sweep_maneuver": sweep_maneuver,
        "figure_cases": figure_cases, "total_cases": len(cases), "command": command, "machine": machine_description(),
        "baseline_design": design, "controllers": {},
    }
    for name, ctrl in controllers.items():
        run = run_cases(ctrl, cases, seeds, duration_s=duration_s, seed=seed, params=params,
                        failed_rotor=failed_rotor, record=1)
        results["controllers"][name] = {"metrics": run.metrics, "seconds": run.seconds,
                                        "compile_seconds": run.compile_seconds,
                                        "records": _records(run, figure_cases)}
    return results


def _baseline_config(failed_rotor: int):
    return BaselineConfig(failed_rotor=failed_rotor)


def write_videos(results: dict, out: Path, case: str, fmt: str = "gif") -> list[Path]:
    """Render the recorded seed 0 of `case` for every controller of `results` (`quadjax.report.render`).

    Raises `quadjax.report.render.RenderUnavailable` when no OpenGL context can be made."""
    paths = []
    for name, res in results["controllers"].items():
        rec = res["records"][case]
        label = f"{name}: {case}, rotor {results['failed_rotor']} failed" + (" (crashed)" if rec["crashed"] else "")
        paths.append(render_rollout(rec, out / f"{case}_{name}.{fmt}", VideoConfig(label=label),
                                    failed_rotor=results["failed_rotor"]))
    return paths
