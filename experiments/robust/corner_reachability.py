"""Can any controller hover the heavy, weak corners within 0.1 m? An oracle and a search.

    python experiments/robust/corner_reachability.py --k-yaw 2
    python experiments/robust/corner_reachability.py --k-yaw 0.5 --iterations 3000

The issue's corners criterion asks for a worst-seed hover rmse <= 0.1 m at every corner of
the robust box. No controller in the scenario report flies the 16 corners with mass x1.2 and
kT x0.8 (the only ones with no two-rotor hover, `experiments/robust/corner_frontier.py`). This asks
how close any flight of the simulator gets there, with everything a policy does not have:
for each of those corners (those with the --k-yaw given), it designs the relaxed-hover
baseline on the true vehicle (`corner_frontier.oracle_design`: `ORACLE_CONFIG`, spinning up on two rotors;
where that design has no hover under w_max, a three-rotor design at the corner's best
opposite ratio with its gain schedule at 0.8 and 1.2 of the equilibrium spin), flies it on
--seeds seeds, and then searches, for the seeds named by --only, a correction of its first
--horizon steps that minimises the rmse over t >= 5 s (`recoverability.make_search`,
objective "rmse": Adam through the differentiable simulator, on a soft peak of the goal
error until a flight within 3 m is found if the oracle crashes; the whole flight of 40 s
scored as the evaluation scores it).

Any flight the search finds is a flight of the same simulator from the same start, so its
rmse is an upper bound on the best one; the search is local, so it is no proof that a
better flight does not exist. Measured (RESULTS.md, seed 0, 1000 Adam steps): at the 8 k_yaw
x2 corners (PWM 0.993-0.998 on the busiest rotor) the oracle alone crashes every flight and
the search finds a flight within 3 m at one corner only, with rmse 0.920 m, nine times the
criterion (`recoverability.py` found 0.94-0.96 m for two seeds of another). At the 8 k_yaw
x0.5 corners (PWM 0.971-0.979) it finds 0.099 m at mass x1.2, inertia x0.8, kT x0.8, kQ x1.2,
tau x0.7, 0.107 m at its inertia x1.2 twin (0.104 m with 3000 steps, `recoverability.py
--objective rmse`), 0.205-0.379 m at four more and no flight within 3 m at the two with kQ x0.8
and tau x1.3. Writes its table into RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import crashes_and_worst, machine_description, write_section  # noqa: E402
from corner_frontier import margins, oracle_design  # noqa: E402
from recoverability import CRASH_DISTANCE, make_search  # noqa: E402

from quadjax.report.scenarios import SCENARIOS  # noqa: E402
from quadjax.rollout.evaluation import Case, run_cases  # noqa: E402


def heavy_weak_corners(k_yaw: float | None) -> list[Case]:
    """The scenario report's corners with no two-rotor hover (mass x1.2, kT x0.8), those with
    k_yaw x`k_yaw` only if given."""
    return [c for c in SCENARIOS["corners"] if c.mass_scale == 1.2 and c.k_thrust_scale == 0.8
            and (k_yaw is None or c.k_yaw_scale == k_yaw)]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--k-yaw", type=float, choices=(0.5, 2.0), help="only the corners with this k_yaw scale")
    parser.add_argument("--seeds", type=int, default=20, help="seeds the oracle alone flies")
    parser.add_argument("--only", type=int, nargs="+", default=[0], help="seed indices searched at each corner")
    parser.add_argument("--horizon", type=int, default=700, help="steps with a correction (0.01 s each)")
    parser.add_argument("--tail", type=int, default=800, help="steps flown on by the oracle alone in the search")
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--lr", type=float, default=0.01)
    parser.add_argument("--no-record", action="store_true", help="print only; leave RESULTS.md alone")
    args = parser.parse_args(argv)
    if any(not 0 <= s < args.seeds for s in args.only):
        parser.error(f"--only seeds must be in [0, --seeds={args.seeds})")

    t0 = time.perf_counter()
    rows = []
    for case in heavy_weak_corners(args.k_yaw):
        three = margins(case)[1]
        text, oracle = oracle_design(case)
        alone = crashes_and_worst(run_cases(oracle, [case], seeds=args.seeds, record=0).metrics[0], args.seeds)
        search = make_search(oracle, case, args.seeds, horizon=args.horizon, tail=args.tail,
                             iterations=args.iterations, lr=args.lr, objective="rmse")
        for seed in args.only:
            r = search(seed)
            found = r["flight_peak"] <= CRASH_DISTANCE
            rows.append(f"| {case.label.removeprefix('hover_rotor1_')} | {three:.3f} | {text} | {alone} | {seed} | "
                        f"{r['flight_peak']:.2f} | {r['flight_at'][5.0]:.3f} | "
                        + (f"{r['flight_rmse']:.3f} |" if found else "none within 3 m |"))
            print(rows[-1], flush=True)
    command = "python experiments/robust/corner_reachability.py " + " ".join(argv if argv is not None else sys.argv[1:])
    which = f", k_yaw x{args.k_yaw:g}" if args.k_yaw else ""
    body = (f"## Can the heavy, weak corners be hovered within 0.1 m{which}? "
            "(`experiments/robust/corner_reachability.py`)\n\n"
            f"`{command}`\n\nMachine: {machine_description()}\n\n"
            "Hover, rotor 1 failed, SPEC section 5 seeds, at the corners with mass x1.2 and kT x0.8"
            + (f" and k_yaw x{args.k_yaw:g}" if args.k_yaw else "") + ". Oracle: the relaxed-hover baseline designed "
            f"on the true vehicle, flown alone on {args.seeds} seeds of 40 s (crashes, worst rmse of the others). "
            f"Searched: a correction of its first {args.horizon} steps ({args.tail} more steps of the oracle alone in "
            f"the search), {args.iterations} Adam steps (lr {args.lr}) on the mean squared goal error over t >= 5 s "
            "through the simulator (from a crashing flight, on a soft peak of the goal error first, until a flight "
            "within 3 m is found); the best found within 3 m flown for 40 s and scored as the evaluation scores it. "
            "Each rmse found bounds the best flight from above; the search is local, so it proves no lower bound.\n\n"
            "| corner | three-rotor margin PWM | oracle design | oracle alone: crashes | worst rmse (m) | seed | "
            "searched flight: peak (m) | goal error at 5 s (m) | rmse (m) |\n"
            "|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows)
            + f"\n\nTotal {time.perf_counter() - t0:.0f} s.")
    print(body)
    if not args.no_record:
        write_section("corner_reachability" + (f"_kyaw{args.k_yaw:g}" if args.k_yaw else ""), body)


if __name__ == "__main__":
    main()
