"""Can one feedback law fly a light corner and its heavy twin? Baseline designs flown crosswise.

    python experiments/robust/twin_corners.py --policy policies/robust.npz

A light corner of the robust box (mass x0.8, inertia x1.2, kT x0.8) and its heavy twin (mass
x1.2, inertia x0.8, kT x1.2) with the same kQ, tau and k_yaw have the same mass/kT: they
hover at the same PWMs and spin, so a policy that sees one observation cannot tell them
apart in hover, while the light one has 1/2.25 of the heavy one's roll and pitch authority
(kT / inertia). For each of the four (kQ, tau) pairs at k_yaw x0.5 (where the robust policy
crashed five of the eight twins before its focus stages) this designs the
relaxed-hover baseline (default `BaselineConfig`) on the light twin, on the vehicle between
them (mass, inertia and kT nominal) and on the heavy twin, and flies each design, and the
policy, on both twins: hover with rotor 1 failed, the SPEC seeds, 40 s. Writes its table
into RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import crashes_and_worst, machine_description, write_section  # noqa: E402

from quadjax.baseline import BaselineConfig, BaselineController, solve_equilibrium  # noqa: E402
from quadjax.inference import Policy  # noqa: E402
from quadjax.rollout.evaluation import Case, numpy_controller, run_cases  # noqa: E402
from quadjax.sim.params import make_params  # noqa: E402

TWINS = {"light": {"mass_scale": 0.8, "inertia_scale": 1.2, "k_thrust_scale": 0.8},
         "between": {"mass_scale": 1.0, "inertia_scale": 1.0, "k_thrust_scale": 1.0},
         "heavy": {"mass_scale": 1.2, "inertia_scale": 0.8, "k_thrust_scale": 1.2}}
"""Mass, inertia and kT scales of the two twins and of the design point between them."""
DESIGNED_ON = {"light": "on the light twin", "between": "between them", "heavy": "on the heavy twin"}
PAIRS = ((0.8, 0.7), (0.8, 1.3), (1.2, 0.7), (1.2, 1.3))
"""(kQ, tau) scales of the four twin pairs."""
K_YAW = 0.5


def twin_cases(k_torque: float, motor_tau: float) -> dict[str, Case]:
    """Hover, rotor 1 failed, on each vehicle of `TWINS` with these kQ, tau and `K_YAW` scales."""
    return {name: Case("hover", failed_rotor=1, k_torque_scale=k_torque, motor_tau_scale=motor_tau,
                       k_yaw_scale=K_YAW, **scales) for name, scales in TWINS.items()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", help="exported policy .npz, flown on the twins too")
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--no-record", action="store_true", help="print only; leave RESULTS.md alone")
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    nominal = make_params("paper")
    rows = []
    for k_torque, motor_tau in PAIRS:
        cases = twin_cases(k_torque, motor_tau)
        flown = [cases["light"], cases["heavy"]]
        hovers = [solve_equilibrium(c.vehicle(nominal), 1, 0.0) for c in flown]
        same = (f"{hovers[0].pwm.max():.3f} / {hovers[1].pwm.max():.3f}, "
                f"{abs(hovers[0].body_rates[2]):.1f} / {abs(hovers[1].body_rates[2]):.1f}")
        controllers = {f"baseline designed {DESIGNED_ON[name]}":
                       BaselineController(cases[name].vehicle(nominal), BaselineConfig(failed_rotor=1))
                       for name in TWINS}
        if args.policy:
            controllers[f"`{args.policy}`"] = numpy_controller(Policy.load(args.policy))
        for who, controller in controllers.items():
            light, heavy = run_cases(controller, flown, seeds=args.seeds, record=0).metrics
            rows.append(f"| {k_torque:g}, {motor_tau:g} | {same} | {who} | {crashes_and_worst(light, args.seeds)} | "
                        f"{crashes_and_worst(heavy, args.seeds)} |")
            print(rows[-1], flush=True)
    command = "python experiments/robust/twin_corners.py " + " ".join(argv if argv is not None else sys.argv[1:])
    ratio = (TWINS["heavy"]["k_thrust_scale"] / TWINS["heavy"]["inertia_scale"]) / (
        TWINS["light"]["k_thrust_scale"] / TWINS["light"]["inertia_scale"])
    body = (f"## A light corner and its heavy twin (`experiments/robust/twin_corners.py`)\n\n`{command}`\n\n"
            f"Machine: {machine_description()}\n\n"
            f"Light: mass x0.8, inertia x1.2, kT x0.8; heavy: mass x1.2, inertia x0.8, kT x1.2 ({ratio:.2f} times the "
            f"light one's roll and pitch authority); both with the kQ and tau scales of the row and k_yaw x{K_YAW:g}. "
            "Between: mass, inertia and kT nominal. Hover with rotor 1 failed, "
            f"{args.seeds} seeds of 40 s each; rmse worst over the seeds that did not crash. The two-rotor hover "
            "(`solve_equilibrium`, opposite rotor off) of light / heavy: highest PWM, spin (rad/s).\n\n"
            "| kQ, tau | two-rotor hover: PWM, spin | controller | light: crashes | rmse worst (m) | "
            "heavy: crashes | rmse worst (m) |\n|---|---|---|---|---|---|---|\n" + "\n".join(rows)
            + f"\n\nTotal {time.perf_counter() - t0:.0f} s.")
    print(body)
    if not args.no_record:
        write_section("twin_corners", body)


if __name__ == "__main__":
    main()
