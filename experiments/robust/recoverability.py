"""Could any action sequence have saved a crashed flight? A search through the simulator.

    python experiments/robust/recoverability.py --policy policies/robust.npz --rotor 3 --start upset
    python experiments/robust/recoverability.py --policy policies/any_rotor_hover.npz --rotor 3 --start upset --only 66
    python experiments/robust/recoverability.py --baseline --opposite-ratio 0.2 --schedule 28,42 --rotor 1 \\
        --start spec --vehicle mass=1.2,inertia=1.2,k_thrust=0.8,k_torque=1.2,motor_tau=0.7,k_yaw=0.5 --only 0 1 2 \\
        --horizon 400 --tail 600 --iterations 800 --lr 0.01
    python experiments/robust/recoverability.py --baseline --opposite-ratio 0.2 --schedule 8,10,28,42 \\
        --two-rotor-below 12 --max-tilt 6 --rotor 1 --start spec \\
        --vehicle mass=1.2,inertia=1.2,k_thrust=0.8,k_torque=1.2,motor_tau=0.7,k_yaw=0.5 --only
    python experiments/robust/recoverability.py --baseline --opposite-ratio 0.2 --schedule 8,10,28,42 \\
        --two-rotor-below 12 --max-tilt 6 --rotor 1 --start spec \\
        --vehicle mass=1.2,inertia=1.2,k_thrust=0.8,k_torque=1.2,motor_tau=0.7,k_yaw=0.5 --only 0 \\
        --horizon 700 --tail 800 --iterations 3000 --lr 0.01 --objective rmse

Flies the case (hover, the given rotor failed, the given start distribution, the vehicle
scaled by --vehicle) on the SPEC evaluation seeds as `quadjax.rollout.evaluation.run_cases` does,
under a controller: an exported policy (--policy), or (--baseline) the relaxed-hover
baseline designed on the true, scaled vehicle, an oracle no policy has. For each crashed
seed (or the seeds named by --only) it searches for a correction: a residual added to the
controller's action over the first --horizon steps, optimised with Adam through the
differentiable simulator to keep the goal error small (a soft maximum of it over the
flight), then --tail steps of the controller alone. The best correction found is then flown
for the whole evaluation (40 s: the correction, then the controller alone) and scored as
the evaluation scores a flight: its peak goal error (a crash above 3 m) and its rmse over
t >= 5 s.

A correction whose 40 s flight stays within 3 m proves the flight could be saved (it is a
flight of the same simulator); one that does not proves nothing, but says the search did not
find one (a flight can stay within 3 m for the steps searched and crash later).
Each searched seed's row also describes its start: tilt, body rate, speed and the body rate
that no thrust can oppose (`start_descriptions`: about the neighbours' diagonal, where the
opposite rotor's thrust is the only thrust torque left, in the sense it turns the vehicle), and
the report names the starts where that rate is largest.
The search is local: it saves near misses (an intermediate robust iterate's two rotor-3
upset crashes, 3.3 and 3.4 m alone, came down to 2.1 and 2.3 m), not flights that diverge
far (the second command: any_rotor_hover.npz's seed 66, 32 m alone, 4.3 m at best). The
third asks whether a heavy, weak corner that every controller in the scenario report
crashes (mass x1.2, kT x0.8) can be flown at all: the baseline designed on that vehicle for
three rotors crashes every seed (12-13 m from the goal at its peak), and the search finds
corrections of its first 4 s that keep it within 3 m. The fourth flies the baseline that spins up on two rotors first
(`BaselineConfig.two_rotor_below`) at that corner and searches nothing (`--only` alone).
`--objective rmse` searches for the smallest rmse over t >= 5 s instead (the fifth: how
close to the corners criterion's 0.1 m a flight of that vehicle gets, 0.104 m for seed 0;
`experiments/robust/corner_reachability.py` asks it at every heavy, weak corner).
`--method cem` samples corrections instead of following the gradient (the cross-entropy
method), a search that the gradient's local optima do not trap:

    python experiments/robust/recoverability.py --policy policies/robust.npz --rotor 3 --start upset --only 88 \\
        --method cem --horizon 300 --tail 300 --iterations 300

Writes its table into RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import machine_description, write_section  # noqa: E402

from quadjax.agents.refine import policy_action_fn  # noqa: E402
from quadjax.baseline import BaselineConfig, BaselineController  # noqa: E402
from quadjax.inference import Policy  # noqa: E402
from quadjax.rollout.evaluation import STARTS, Case, Controller, jax_controller, numpy_controller, run_cases  # noqa: E402
from quadjax.sim.dynamics import rotor_positions  # noqa: E402
from quadjax.sim.params import make_params  # noqa: E402
from quadjax.sim.randomization import PARAM_SCALE_RANGES  # noqa: E402
from quadjax.sim.trajectories import HOLD_TIME, MANEUVERS  # noqa: E402
from quadjax.task.env import EnvConfig, QuadrotorEnv  # noqa: E402

CRASH_DISTANCE = EnvConfig().crash_distance
DURATION_S = 40.0
"""Length of the scored flight (SPEC section 5)."""


def parse_vehicle(text: str) -> dict[str, float]:
    """"mass=1.2,k_thrust=0.8" -> {"mass_scale": 1.2, "k_thrust_scale": 0.8} (Case fields)."""
    scales: dict[str, float] = {}
    for item in filter(None, text.split(",")):
        name, sep, value = item.partition("=")
        try:
            if not sep or name not in PARAM_SCALE_RANGES:
                raise ValueError
            scales[f"{name}_scale"] = float(value)
        except ValueError:
            names = list(PARAM_SCALE_RANGES)
            raise SystemExit(f"--vehicle: expected NAME=SCALE, NAME one of {names}; got {item!r}") from None
    return scales


def case_env_and_starts(case: Case, seeds: int) -> tuple[QuadrotorEnv, Callable[[int], Any]]:
    """The environment the search flies (hover, `case`'s failed rotor, 40 s) and seed index -> the
    state at the failure, as `run_cases` draws it for that seed (its seed keys)."""
    base = make_params("paper")
    steps = int(round(DURATION_S / float(base.dt)))
    # pwm_clip_gradient only changes the gradient at the PWM clip, not the flight.
    env = QuadrotorEnv(EnvConfig(failed_rotors=(case.failed_rotor,), trajectories=("hover",),
                                 episode_length=steps + 1, pwm_clip_gradient=0.1),
                       base, randomize_params=lambda key, p: p)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)  # run_cases' seed keys
    start = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), STARTS[case.start])

    def start_of(seed_index: int) -> Any:
        return env.reset_to(keys[seed_index], params=case.vehicle(base), failed_rotor=jnp.int32(case.failed_rotor),
                            trajectory_kind=jnp.int32(MANEUVERS.index(case.maneuver)),
                            wind_level=jnp.float32(case.wind_level), start=start)
    return env, start_of


def make_search(controller: Controller, case: Case, seeds: int, *, horizon: int, tail: int, iterations: int,
                lr: float, objective: str = "peak", method: str = "adam", population: int = 1024,
                knot_steps: int = 10) -> Callable[[int], dict[str, Any]]:
    """seed index -> peak goal error of the controller alone and with the best residual found,
    that residual ((horizon, 4) actions), and the whole 40 s flight with it scored as the
    evaluation scores it.
    `objective` "peak" searches for a flight within the crash distance (a soft peak of the
    goal error); "rmse" for the smallest rmse over the evaluation's window (t >= 5 s) of the
    steps searched, with a penalty on goal errors above 0.8 of the crash distance, and keeps
    the best iterate by that rmse among those within the crash distance. From a flight that
    crashes, "rmse" first searches as "peak" does until one within the crash distance is found.
    `method` "adam" follows the gradient through the simulator (local); "cem" samples instead
    (`cem_search`: a residual held over `knot_steps` steps at a time, `population` flights per
    iteration), which the gradient's local optima do not trap.
    One compiled program serves every seed (the start state is its argument)."""
    base = make_params("paper")
    steps = int(round(DURATION_S / float(base.dt)))
    if horizon + tail > steps:
        raise SystemExit(f"--horizon + --tail must be at most {steps} steps, got {horizon + tail}")
    env, start_of = case_env_and_starts(case, seeds)
    memory0 = controller.init(1)
    optimiser = optax.adam(lr)
    first_row = int(round(HOLD_TIME / float(base.dt)))  # the rmse window starts at this row (row 0: t = 0)
    if objective not in ("peak", "rmse"):
        raise ValueError(f"objective must be 'peak' or 'rmse', got {objective!r}")
    if method not in ("adam", "cem"):
        raise ValueError(f"method must be 'adam' or 'cem', got {method!r}")
    if objective == "rmse" and horizon + tail < first_row + 100:
        raise SystemExit(f"--objective rmse: --horizon + --tail must reach past the rmse window's start "
                         f"(t = {HOLD_TIME:g} s) by at least 100 steps, got {horizon + tail}")

    def errors(residual, state0, length):
        padded = jnp.concatenate([residual, jnp.zeros((length - horizon, 4), residual.dtype)])

        def body(carry, r):
            state, memory = carry
            action, memory = controller.step(memory, state.obs[None])
            state = env.step(state, action[0] + r)
            return (state, memory), state.metrics["distance"]
        return jax.lax.scan(body, (state0, memory0), padded)[1]  # row k + 1 of the flight

    def loss(residual, state0, rmse_phase):
        d = jnp.minimum(errors(residual, state0, horizon + tail), 2 * CRASH_DISTANCE)
        soft_peak = 0.05 * jnp.mean(d ** 2) + jax.nn.logsumexp(20.0 * d) / 20.0
        over = jax.nn.relu(d - 0.8 * CRASH_DISTANCE)
        window = jnp.mean(d[first_row - 1:] ** 2) + 10.0 * jnp.mean(over ** 2)
        return jnp.where(rmse_phase, window, soft_peak)

    @jax.jit
    def update(residual, opt_state, state0, rmse_phase):
        updates, opt_state = optimiser.update(jax.grad(loss)(residual, state0, rmse_phase), opt_state)
        return optax.apply_updates(residual, updates), opt_state

    @jax.jit
    def score(residual, state0):
        """(peak goal error, rmse over the window) of the steps searched."""
        d = errors(residual, state0, horizon + tail)
        return d.max(), jnp.sqrt(jnp.mean(d[first_row - 1:] ** 2))

    def rank(peak_and_rmse) -> tuple[int, float]:
        """What the search keeps the smallest of: the peak ("peak"); the rmse of flights within the
        crash distance, then the peak of those that are not ("rmse")."""
        peak, rmse = (float(x) for x in peak_and_rmse)
        if objective == "peak" or peak > CRASH_DISTANCE:
            return int(objective == "rmse"), peak
        return 0, rmse

    whole = jax.jit(lambda residual, state0: errors(residual, state0, steps))

    @jax.jit
    def costs(knots, state0):
        """The ranking of `rank` as one number per sampled residual (lower is better):
        the rmse of flights within the crash distance ("rmse"), else the crash distance plus the peak."""
        def cost(k):
            peak, rmse = score(jnp.repeat(k, knot_steps, axis=0)[:horizon], state0)
            return peak if objective == "peak" else jnp.where(peak <= CRASH_DISTANCE, rmse, CRASH_DISTANCE + peak)
        return jax.vmap(cost)(knots)

    def sampled(state0) -> jax.Array:
        knots = cem_search(lambda k: costs(k, state0), (-(-horizon // knot_steps), 4), iterations, population)
        return jnp.repeat(knots, knot_steps, axis=0)[:horizon]

    def search(seed_index: int) -> dict[str, Any]:
        state0 = start_of(seed_index)
        residual = jnp.zeros((horizon, 4), jnp.float32)
        alone_scores = score(residual, state0)
        alone = float(alone_scores[0])
        if method == "cem":  # its first sample is the zero residual, so it is never worse than alone
            return scored(seed_index, alone, sampled(state0), state0)
        best_rank, best_residual, opt_state = rank(alone_scores), residual, optimiser.init(residual)
        # "rmse" from a crashing flight: the soft peak first, until a flight within the crash distance is found.
        rmse_phase = objective == "rmse" and best_rank[0] == 0
        for i in range(1, iterations + 1):
            residual, opt_state = update(residual, opt_state, state0, jnp.asarray(rmse_phase))
            if i % 25 == 0 or i == iterations:
                found = rank(score(residual, state0))
                if found < best_rank:  # the search is not monotone: keep the best iterate, not the last
                    best_rank, best_residual = found, residual
                if objective == "rmse" and not rmse_phase and best_rank[0] == 0:
                    rmse_phase, residual, opt_state = True, best_residual, optimiser.init(best_residual)
        return scored(seed_index, alone, best_residual, state0)

    def scored(seed_index: int, alone: float, best_residual: jax.Array, state0) -> dict[str, Any]:
        """The search's result for one seed, its best correction flown for the whole 40 s."""
        best = float(score(best_residual, state0)[0])
        flight = np.asarray(whole(best_residual, state0))
        window = flight[first_row - 1:]
        return {"seed": seed_index, "alone": alone, "best": best, "residual": np.asarray(best_residual),
                "flight_peak": float(flight.max()), "flight_at": {t: float(flight[int(round(t / float(base.dt))) - 1])
                                                                  for t in (HOLD_TIME, 10.0, 20.0)},
                "flight_rmse": float(np.sqrt(np.mean(window ** 2))) if flight.max() <= CRASH_DISTANCE else float("inf")}
    return search


def start_descriptions(start: Any, failed_rotor: int, params: Any) -> dict[str, np.ndarray]:
    """The states at the failure (`QuadState`s, stacked one per seed): tilt (deg), |body rate|
    (rad/s), speed (m/s) and the body rate no thrust can oppose (rad/s). With one rotor failed, the
    roll-pitch torque about the axis along the two neighbours' diagonal comes from the opposite
    rotor's thrust alone, so it only ever pushes one way: a rate about that axis in that sense can
    be slowed by the rotors' gyroscopic term, not by any thrust."""
    q = np.asarray(start.quaternion, np.float64)
    rates = np.asarray(start.body_rates, np.float64)
    positions = np.asarray(rotor_positions(params))
    opposite = (failed_rotor + 1) % 4  # 0-based index of the rotor opposite the failed one
    neighbour = positions[failed_rotor % 4]  # the next rotor round: one of the two neighbours
    pushes = np.array([-positions[opposite, 1], positions[opposite, 0]])  # the opposite thrust's torque axis
    axis = neighbour / np.linalg.norm(neighbour)
    axis = axis * np.sign(axis @ pushes)
    upright = np.sqrt(q[..., 0] ** 2 + q[..., 3] ** 2)  # cos(tilt / 2)
    return {"tilt_deg": np.degrees(2 * np.arccos(np.minimum(1.0, upright))), "rate": np.linalg.norm(rates, axis=-1),
            "unopposed_rate": rates[..., :2] @ axis, "speed": np.linalg.norm(np.asarray(start.velocity), axis=-1)}


def cem_search(costs: Callable[[jax.Array], jax.Array], shape: tuple[int, ...], iterations: int,
               population: int, elite: int = 24, seed: int = 0) -> jax.Array:
    """The cross-entropy method: each iteration samples `population` candidates from a Gaussian
    (the first is its mean; the first mean is 0) and refits the Gaussian to the `elite` lowest
    costs, smoothed with the previous fit. `costs` maps (population, *shape) candidates to
    (population,) costs. Returns the lowest-cost candidate seen."""
    if population <= elite:
        raise ValueError(f"population must exceed the {elite} elites, got {population}")
    rng = np.random.default_rng(seed)
    mean, std = np.zeros(shape), np.ones(shape)
    best_cost, best = np.inf, np.zeros(shape)
    for _ in range(iterations):
        x = np.clip(mean + std * rng.standard_normal((population, *shape)), -2.0, 2.0)
        x[0] = mean
        f = np.asarray(costs(jnp.asarray(x, jnp.float32)))
        order = np.argsort(f)
        if f[order[0]] < best_cost:
            best_cost, best = float(f[order[0]]), x[order[0]]
        elites = x[order[:elite]]
        mean = 0.7 * elites.mean(0) + 0.3 * mean
        std = 0.7 * elites.std(0) + 0.3 * std + 0.02  # the floor keeps it sampling
    return jnp.asarray(best, jnp.float32)


def build_controller(args: argparse.Namespace, case: Case) -> tuple[str, Controller, Controller]:
    """(description, controller the evaluation flies, the same as traceable JAX for the search)."""
    if args.policy:
        policy = Policy.load(args.policy)
        act = policy_action_fn(policy)
        return f"`{args.policy}`", numpy_controller(policy), jax_controller(lambda obs, key: act(obs))
    config: dict[str, Any] = {"failed_rotor": case.failed_rotor, "opposite_ratio": args.opposite_ratio,
                              "two_rotor_below": args.two_rotor_below}
    if args.schedule:
        config["schedule"] = tuple(float(r) for r in args.schedule.split(","))
    if args.max_tilt is not None:
        config["max_tilt_deg"] = args.max_tilt
    try:
        baseline = BaselineController(case.vehicle(make_params("paper")), BaselineConfig(**config))
    except (RuntimeError, ValueError) as e:
        raise SystemExit(f"--baseline: no design for this vehicle ({e}); try another --opposite-ratio, a "
                         "--schedule of spin rates near its equilibrium spin, or --two-rotor-below") from e
    spin = float(np.linalg.norm(baseline.equilibrium.body_rates))
    text = (f"the relaxed-hover baseline designed on the true vehicle (opposite ratio {args.opposite_ratio:g}, "
            f"equilibrium spin {spin:.1f} rad/s, PWM {np.round(baseline.equilibrium.pwm, 3).tolist()}, "
            f"schedule {[round(float(r), 1) for r in baseline.schedule_rates]} rad/s"
            + (f", two rotors below {args.two_rotor_below:g} rad/s" if args.two_rotor_below else "")
            + (f", axis tilt at most {args.max_tilt:g} deg" if args.max_tilt is not None else "") + ")")
    return text, baseline, baseline


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", help="exported policy .npz")
    who.add_argument("--baseline", action="store_true",
                     help="the relaxed-hover baseline, designed on the flown (scaled) vehicle")
    parser.add_argument("--opposite-ratio", type=float, default=0.0,
                        help="--baseline: equilibrium thrust of the rotor opposite the failed one over a neighbour's")
    parser.add_argument("--schedule", help="--baseline: spin rates (rad/s) of its gain schedule, comma separated")
    parser.add_argument("--two-rotor-below", type=float, default=0.0,
                        help="--baseline: spin rate (rad/s) below which its designs fly on two rotors")
    parser.add_argument("--max-tilt", type=float, help="--baseline: largest commanded axis tilt (deg)")
    parser.add_argument("--rotor", type=int, default=3, choices=(1, 2, 3, 4))
    parser.add_argument("--start", default="upset", choices=sorted(STARTS))
    parser.add_argument("--vehicle", default="", help="parameter scales, e.g. mass=1.2,k_thrust=0.8 (default: nominal)")
    parser.add_argument("--seeds", type=int, default=100, help="evaluation seeds flown to find the crashes")
    parser.add_argument("--only", type=int, nargs="*", help="search these seed indices instead of the crashed ones")
    parser.add_argument("--horizon", type=int, default=300, help="steps with a residual (0.01 s each)")
    parser.add_argument("--tail", type=int, default=200, help="steps flown on by the controller alone in the search")
    parser.add_argument("--iterations", type=int, default=2000)
    parser.add_argument("--lr", type=float, default=0.02)
    parser.add_argument("--objective", default="peak", choices=("peak", "rmse"),
                        help="search for a flight within the crash distance (peak) or for the smallest rmse "
                             "over t >= 5 s (rmse; --horizon + --tail must reach past 5 s)")
    parser.add_argument("--method", default="adam", choices=("adam", "cem"),
                        help="search by the gradient through the simulator (adam, local) or by sampling (cem: "
                             "--population flights per iteration, the residual held over --knot-steps steps)")
    parser.add_argument("--population", type=int, default=1024, help="--method cem: flights per iteration")
    parser.add_argument("--knot-steps", type=int, default=10, help="--method cem: steps each sampled value is held")
    parser.add_argument("--no-record", action="store_true", help="print only; leave RESULTS.md alone")
    args = parser.parse_args(argv)
    if not args.baseline and (args.schedule or args.opposite_ratio or args.two_rotor_below or args.max_tilt):
        parser.error("--opposite-ratio, --schedule, --two-rotor-below and --max-tilt describe the --baseline design")

    t0 = time.perf_counter()
    case = Case("hover", failed_rotor=args.rotor, start=args.start, **parse_vehicle(args.vehicle))
    who_text, evaluated, traceable = build_controller(args, case)
    run = run_cases(evaluated, [case], seeds=args.seeds, duration_s=DURATION_S, record=0)
    start_of = case_env_and_starts(case, args.seeds)[1]
    starts = start_descriptions(jax.vmap(start_of)(jnp.arange(args.seeds)).pipeline_state.quad, args.rotor,
                                case.vehicle(make_params("paper")))
    crash_mask = np.asarray(run.per_seed["crashed"]).reshape(-1)
    crashed = np.nonzero(crash_mask)[0].tolist()
    targets = crashed if args.only is None else args.only
    flown = np.asarray(run.per_seed["rmse"]).reshape(-1)[~crash_mask]
    others = (f" (the {flown.size} others: rmse mean {flown.mean():.3f} m, worst {flown.max():.3f} m)"
              if flown.size and crashed else "")
    listed = f" {crashed}" if len(crashed) <= 20 else ""
    print(f"{who_text}, {case.label}: {len(crashed)} of {args.seeds} seeds crash{listed}{others}; "
          f"searching {targets}")
    search = make_search(traceable, case, args.seeds, horizon=args.horizon, tail=args.tail,
                         iterations=args.iterations, lr=args.lr, objective=args.objective, method=args.method,
                         population=args.population, knot_steps=args.knot_steps)
    rows = []
    for i in targets:
        r = search(i)
        r["crashed"] = i in crashed
        r["start"] = {name: float(values[i]) for name, values in starts.items()}
        if not r["crashed"] and r["alone"] > CRASH_DISTANCE:
            raise RuntimeError(f"seed {i}: the start rebuilt here does not fly as in the evaluation")
        if r["crashed"] and r["alone"] <= CRASH_DISTANCE:
            print(f"seed {i} crashes after the {args.horizon + args.tail} steps searched: raise --tail")
        rows.append(r)
        print(f"seed {i}: peak goal error {r['alone']:.3f} m alone, {r['best']:.3f} m with the best correction; "
              f"its 40 s flight: peak {r['flight_peak']:.3f} m, rmse {r['flight_rmse']:.3f} m (goal error at t = "
              + ", ".join(f"{t:g} s {e:.3f} m" for t, e in r["flight_at"].items()) + ")", flush=True)
    command = "python experiments/robust/recoverability.py " + " ".join(argv if argv is not None else sys.argv[1:])
    table = "\n".join(f"| {r['seed']} | {r['start']['tilt_deg']:.1f} | {r['start']['rate']:.2f} | "
                      f"{r['start']['unopposed_rate']:.2f} | {r['start']['speed']:.2f} | "
                      f"{'yes' if r['crashed'] else 'no'} | {r['alone']:.3f} | {r['best']:.3f} | "
                      f"{'yes' if r['flight_peak'] <= CRASH_DISTANCE else 'not found'} | {r['flight_peak']:.3f} | "
                      f"{r['flight_rmse']:.3f} |" for r in rows)
    searched = (
        f" For each seed searched, a residual on the controller's action over the first {args.horizon} steps, then "
        f"{args.tail} steps of the controller alone; "
        + (f"{args.iterations} Adam steps (lr {args.lr}) on "
           + ("a soft peak of the goal error" if args.objective == "peak" else
              "the mean squared goal error over t >= 5 s of the steps searched (kept: the smallest such rmse within "
              "3 m; from a crashing flight, a soft peak of the goal error first, until a flight within 3 m is found)")
           + " through the simulator" if args.method == "adam" else
           f"{args.iterations} iterations of the cross-entropy method, {args.population} sampled flights each, the "
           f"residual held over {args.knot_steps} steps at a time, kept: the smallest "
           + ("peak goal error" if args.objective == "peak" else "rmse over t >= 5 s within 3 m, else peak"))
        + ". The best correction is then flown for 40 s (the controller alone "
        "after it) and scored as the evaluation scores a flight (rmse over t >= 5 s; inf: a crash). A 40 s flight "
        "within 3 m proves the flight can be saved; above, no correction was found. The start: tilt, body rate, "
        "the body rate no thrust can oppose (about the neighbours' diagonal, in the sense the opposite rotor's "
        "thrust turns the vehicle: the only thrust torque about that axis, so only the rotors' gyroscopic "
        "term can slow it) and speed.\n\n"
        "| seed | start: tilt (deg) | body rate (rad/s) | rate no thrust opposes (rad/s) | speed (m/s) | "
        "crashed in the evaluation | peak goal error, controller alone (m) | best correction found (m) | "
        "saved (40 s) | 40 s flight: peak (m) | rmse (m) |\n|---|---|---|---|---|---|---|---|---|---|---|\n" + table
    ) if rows else " No seed searched."
    top = np.argsort(-starts["unopposed_rate"])[:3]
    unopposed = (f" Over the {args.seeds} starts, the largest rates no thrust opposes: "
                 + ", ".join(f"{starts['unopposed_rate'][i]:.2f} rad/s (seed {i}{', crashed' * bool(crash_mask[i])})"
                             for i in top) + ".")
    name = Path(args.policy).stem if args.policy else "oracle_baseline" + ("_spinup" * bool(args.two_rotor_below))
    suffix = "_rmse" * (args.objective == "rmse") + "_cem" * (args.method == "cem")
    search_kind = ", rmse search" * (args.objective == "rmse") + ", sampling search" * (args.method == "cem")
    body = (f"## Recoverability: {name}, {case.label}{search_kind} (`experiments/robust/recoverability.py`)\n\n"
            f"`{command}`\n\n"
            f"Machine: {machine_description()}\n\n"
            f"{who_text[0].upper() + who_text[1:]}, {case.label}: {len(crashed)} of {args.seeds} seeds crash"
            f"{others}.{unopposed}{searched}\n\nTotal {time.perf_counter() - t0:.0f} s.")
    print(body)
    if not args.no_record:
        write_section(f"recoverability_{name}_{case.label.removeprefix('hover_')}{suffix}", body)


if __name__ == "__main__":
    main()
