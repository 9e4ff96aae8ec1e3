"""Where does a policy stop flying the heavy, weak vehicles? A sweep toward mass x1.2, kT x0.8.

    python experiments/robust/corner_frontier.py --policy policies/robust.npz
    python experiments/robust/corner_frontier.py --policy policies/robust.npz --vehicle inertia=1.2,k_yaw=0.5

The 16 corners of the robust box with mass x1.2 and kT x0.8 crash every seed of the scenario
report's corners. This flies hover with rotor 1 failed (SPEC section 5 seeds, 40 s) on the
vehicles from nominal to mass x1.2, kT x0.8, mass x(1 + 0.2 s) and kT x(1 - 0.2 s) for s =
0, 0.1, ..., 1 (the other factors nominal, or as --vehicle sets them: s = 1 is one of those
corners only when --vehicle puts every other factor at an end), and puts next to each the
PWM that the relaxed hover on two rotors needs (the opposite rotor off, equal neighbours:
`baseline.relaxed_hover_pwm` with ratios=(0,)), the smallest highest PWM of the three-rotor
relaxed hovers (`baseline.relaxed_hover_pwm`), and the mean PWM the policy gives the
neighbours and the opposite rotor from t = 1 s on, over the first --record seeds of each
vehicle. On this line, a policy that flies on two rotors only must crash once the two-rotor
hover runs out of thrust (its PWM near 1), though three rotors could still carry the
vehicle.

A second table flies the 64 corners of the box (as the scenario report does) and lists each
one's two-rotor hover PWM and three-rotor margin next to the policy's crashes and worst
rmse, the tightest margin first. With --oracle it adds, for the corners that have no
two-rotor hover, the relaxed-hover baseline designed on that true vehicle (an oracle no
policy is: `ORACLE_CONFIG`, the design `experiments/robust/recoverability.py` flies at such a
corner; where its opposite ratio has no hover under w_max, a three-rotor design at the
corner's own best ratio, the one of its three-rotor margin: `oracle_design`) on the same
seeds, or why it has no design there. Writes both tables into RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import crashes_and_worst, machine_description, write_section  # noqa: E402
from recoverability import parse_vehicle  # noqa: E402

from quadjax.baseline import BaselineConfig, BaselineController, relaxed_hover_pwm, solve_equilibrium  # noqa: E402
from quadjax.inference import Policy  # noqa: E402
from quadjax.report.scenarios import SCENARIOS  # noqa: E402
from quadjax.rollout.evaluation import Case, numpy_controller, run_cases  # noqa: E402
from quadjax.sim.params import make_params  # noqa: E402

STEPS = tuple(i / 10 for i in range(11))
"""Positions s along the line from nominal (0) to mass x1.2, kT x0.8 (1)."""
SETTLE_S = 1.0
"""The policy's PWMs are averaged from this time on (after the first spin-up)."""
ORACLE_CONFIG = {"opposite_ratio": 0.2, "schedule": (8.0, 10.0, 28.0, 42.0), "two_rotor_below": 12.0,
                 "max_tilt_deg": 6.0}
"""--oracle: the baseline design for a vehicle with no two-rotor hover (spin up on two rotors
below 12 rad/s, the opposite rotor at 0.2 of a neighbour's thrust in the hover)."""


def line_case(s: float, others: dict[str, float]) -> Case:
    """Hover, rotor 1 failed, on the vehicle at `s` of the way to mass x1.2, kT x0.8 (`others` as given)."""
    return Case("hover", failed_rotor=1, mass_scale=round(1 + 0.2 * s, 6), k_thrust_scale=round(1 - 0.2 * s, 6),
                **others)


def margins(case: Case) -> tuple[float, float]:
    """(two-rotor hover PWM, three-rotor margin PWM) of the case's vehicle and failed rotor
    (`relaxed_hover_pwm` with the opposite rotor off, and over opposite ratios 0..1)."""
    vehicle = case.vehicle(make_params("paper"))
    return (relaxed_hover_pwm(vehicle, case.failed_rotor, ratios=(0.0,))[0],
            relaxed_hover_pwm(vehicle, case.failed_rotor)[0])


def oracle_design(case: Case) -> tuple[str, BaselineController]:
    """(description, the baseline designed on the case's true vehicle): `ORACLE_CONFIG`, or
    where that has no hover under w_max a three-rotor design at the vehicle's best opposite
    ratio (the one of its three-rotor margin) with the gain schedule at 0.8 and 1.2 of its
    equilibrium spin. Raises RuntimeError or ValueError if neither can be designed."""
    vehicle = case.vehicle(make_params("paper"))
    try:
        return "spin-up design (ORACLE_CONFIG)", BaselineController(
            vehicle, BaselineConfig(failed_rotor=case.failed_rotor, **ORACLE_CONFIG))
    except (RuntimeError, ValueError):
        pass
    ratio = relaxed_hover_pwm(vehicle, case.failed_rotor)[1]
    spin = float(np.linalg.norm(solve_equilibrium(vehicle, case.failed_rotor, ratio).body_rates))
    schedule = (round(0.8 * spin, 1), round(1.2 * spin, 1))
    return (f"three rotors, ratio {ratio:g}, schedule {list(schedule)} rad/s",
            BaselineController(vehicle, BaselineConfig(failed_rotor=case.failed_rotor, opposite_ratio=ratio,
                                                       schedule=schedule)))


def oracle_cells(case: Case, seeds: int) -> str:
    """`oracle_design` flown on the case's true vehicle: crashes and worst rmse cells (with
    the design where it is not `ORACLE_CONFIG`), or why there is no design."""
    try:
        text, oracle = oracle_design(case)
    except (RuntimeError, ValueError) as e:
        return f"no design ({str(e).split(';')[0]}) | -"
    flown = crashes_and_worst(run_cases(oracle, [case], seeds=seeds, record=0).metrics[0], seeds)
    return flown if text.startswith("spin-up") else f"{text}: {flown}"


def corner_table(policy: Policy, seeds: int, oracle: bool = False) -> str:
    """The 64 corners, tightest three-rotor margin first: margins, crashes, worst rmse of the
    flights that did not crash (and the oracle baseline's where no two-rotor hover exists)."""
    cases = SCENARIOS["corners"]
    run = run_cases(numpy_controller(policy), cases, seeds=seeds, record=0)
    rows = []
    for case, metrics in zip(cases, run.metrics, strict=True):
        two, three = margins(case)
        extra = ""
        if oracle:
            extra = f" {oracle_cells(case, seeds)} |" if two > 1.0 else " | |"
        rows.append((-three, f"| {case.label.removeprefix('hover_rotor1_')} | {two:.3f} | {three:.3f} | "
                             f"{crashes_and_worst(metrics, seeds)} |{extra}"))
    head = "| corner | two-rotor hover PWM | three-rotor margin PWM | crashes | rmse worst, flown (m) |"
    head += " oracle baseline: crashes | rmse worst, flown (m) |" if oracle else ""
    return head + "\n" + "|---" * head.count(" | ") + "|---|\n" + "\n".join(row for _, row in sorted(rows))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", required=True, help="exported policy .npz")
    parser.add_argument("--vehicle", default="", help="scales of the other factors, e.g. inertia=1.2,k_yaw=0.5")
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--record", type=int, default=8, help="seeds per vehicle whose PWMs are averaged")
    parser.add_argument("--no-corners", action="store_true", help="leave out the table of the 64 corners")
    parser.add_argument("--oracle", action="store_true", help="corners table: add the baseline designed on each "
                        "corner that has no two-rotor hover (ORACLE_CONFIG)")
    parser.add_argument("--no-record", action="store_true", help="print only; leave RESULTS.md alone")
    args = parser.parse_args(argv)
    if args.oracle and args.no_corners:
        parser.error("--oracle adds a column to the corners table, which --no-corners leaves out")
    others = parse_vehicle(args.vehicle)
    if {"mass_scale", "k_thrust_scale"} & set(others):
        parser.error("--vehicle sets the other factors; the sweep sets mass and k_thrust")
    if not 1 <= args.record <= args.seeds:
        parser.error(f"--record must be in [1, --seeds], got {args.record}")

    t0 = time.perf_counter()
    cases = [line_case(s, others) for s in STEPS]
    policy = Policy.load(args.policy)
    run = run_cases(numpy_controller(policy), cases, seeds=args.seeds, record=args.record)
    rows = []
    for i, (s, case, metrics) in enumerate(zip(STEPS, cases, run.metrics, strict=True)):
        pwm, active, time_s = [], [], np.asarray(run.record.time)
        for j in range(args.record):
            flight = run.recorded(i, j)
            pwm.append(np.asarray(flight.pwm)[:, 0])
            active.append(np.asarray(flight.active)[:, 0].astype(bool) & (time_s >= SETTLE_S))
        pwm, active = np.concatenate(pwm), np.concatenate(active)
        two, three = margins(case)
        rows.append(f"| {s:.1f} | {case.mass_scale:g} | {case.k_thrust_scale:g} | {two:.3f} | "
                    f"{three:.3f} | {metrics['crashes']}/{args.seeds} | "
                    + (f"{metrics['rmse_mean_flown']:.3f} | {metrics['rmse_worst_flown']:.3f}"
                       if metrics["crashes"] < args.seeds else "- | -")
                    + (f" | {pwm[active][:, [1, 3]].mean():.3f} | {pwm[active][:, 2].mean():.3f} |"
                       if active.any() else " | - | - |"))
        print(rows[-1], flush=True)
    command = "python experiments/robust/corner_frontier.py " + " ".join(argv if argv is not None else sys.argv[1:])
    fixed = ", ".join(f"{k.removesuffix('_scale')} x{v:g}" for k, v in others.items()) or "nominal"
    body = (f"## Toward mass x1.2, kT x0.8 (`experiments/robust/corner_frontier.py`)\n\n`{command}`\n\n"
            f"Machine: {machine_description()}\n\n"
            f"`{args.policy}`, hover with rotor 1 failed, {args.seeds} seeds of 40 s per vehicle, mass x(1 + 0.2 s) "
            f"and kT x(1 - 0.2 s), other factors {fixed}. Two-rotor hover PWM: the neighbours' PWM in the relaxed "
            "hover with the opposite rotor off (above 1: none). Three-rotor margin: the smallest highest PWM of the "
            "relaxed hovers with the opposite rotor at 0..1 of a neighbour's thrust. The policy's PWMs: mean over "
            f"t >= {SETTLE_S:g} s of the first {args.record} seeds' flights (while they last).\n\n"
            "| s | mass | kT | two-rotor hover PWM | three-rotor margin PWM | crashes | rmse mean (m) | "
            "rmse worst (m) | policy: neighbours' PWM | policy: opposite rotor's PWM |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows)
            + ("" if args.no_corners else
               f"\n\nThe 64 corners of the box (hover, rotor 1 failed, {args.seeds} seeds of 40 s each), the tightest "
               "three-rotor margin first" + (f"; oracle: the baseline designed on the true vehicle with {ORACLE_CONFIG}"
                                             if args.oracle else "") + ":\n\n"
               + corner_table(policy, args.seeds, args.oracle))
            + f"\n\nTotal {time.perf_counter() - t0:.0f} s.")
    print(body)
    if not args.no_record:
        tag = "_".join(f"{k.removesuffix('_scale')}{v:g}" for k, v in others.items())
        write_section(f"corner_frontier_{Path(args.policy).stem}" + (f"_{tag}" if tag else ""), body)


if __name__ == "__main__":
    main()
