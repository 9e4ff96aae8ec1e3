"""Could any action sequence have saved a crashed flight? A search through the simulator.

    python benchmarks/recoverability.py --policy policies/robust.npz --rotor 3 --start upset
    python benchmarks/recoverability.py --policy policies/any_rotor_hover.npz --rotor 3 --start upset --only 66

Flies the case (hover, the given rotor failed, the given start distribution) on the SPEC
evaluation seeds as `quadjax.evaluation.run_cases` does, and for each crashed seed (or the
seeds named by --only) searches for a correction: a residual added to the policy's action
over the first --horizon steps, optimised with Adam through the differentiable simulator
to keep the goal error small (a soft maximum of it over the flight). The flight is then
flown on under the policy alone for --tail steps. Reported per seed: the peak goal error of
the policy alone and of the best correction found, against the 3 m crash distance.

A correction that stays within 3 m proves the flight could be saved (it is a flight of the
same simulator); one that does not proves nothing, but says the search did not find one.
The search is local: it saves near misses (an intermediate robust iterate's two rotor-3
upset crashes, 3.3 and 3.4 m alone, came down to 2.1 and 2.3 m), not flights that diverge
far (the second command: any_rotor_hover.npz's seed 66, 32 m alone, 7.5 m at best).
Writes its table into RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import machine_description, write_section  # noqa: E402

from quadjax.env import EnvConfig, QuadrotorEnv  # noqa: E402
from quadjax.evaluation import STARTS, Case, numpy_controller, run_cases  # noqa: E402
from quadjax.inference import Policy  # noqa: E402
from quadjax.params import make_params  # noqa: E402
from quadjax.refine import policy_action_fn  # noqa: E402
from quadjax.trajectories import MANEUVERS  # noqa: E402

CRASH_DISTANCE = EnvConfig().crash_distance


def make_search(policy: Policy, case: Case, seeds: int, *, horizon: int, tail: int, iterations: int,
                lr: float) -> Callable[[int], dict]:
    """seed index -> peak goal error of the policy alone and with the best residual found.
    One compiled program serves every seed (the start state is its argument)."""
    base = make_params("paper")
    # pwm_clip_gradient only changes the gradient at the PWM clip, not the flight.
    env = QuadrotorEnv(EnvConfig(failed_rotors=(case.failed_rotor,), trajectories=("hover",),
                                 episode_length=horizon + tail + 1, pwm_clip_gradient=0.1),
                       base, randomize_params=lambda key, p: p)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)  # run_cases' seed keys
    start = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), STARTS[case.start])
    act = policy_action_fn(policy)
    optimiser = optax.adam(lr)

    def errors(residual, state0):
        padded = jnp.concatenate([residual, jnp.zeros((tail, 4), residual.dtype)])

        def body(state, r):
            state = env.step(state, act(state.obs) + r)
            return state, state.metrics["distance"]
        return jax.lax.scan(body, state0, padded)[1]

    def loss(residual, state0):
        d = jnp.minimum(errors(residual, state0), 2 * CRASH_DISTANCE)
        return 0.05 * jnp.mean(d ** 2) + jax.nn.logsumexp(20.0 * d) / 20.0  # a soft peak

    @jax.jit
    def update(residual, opt_state, state0):
        updates, opt_state = optimiser.update(jax.grad(loss)(residual, state0), opt_state)
        return optax.apply_updates(residual, updates), opt_state

    peak = jax.jit(lambda residual, state0: errors(residual, state0).max())

    def search(seed_index: int) -> dict:
        state0 = env.reset_to(keys[seed_index], params=case.vehicle(base), failed_rotor=jnp.int32(case.failed_rotor),
                              trajectory_kind=jnp.int32(MANEUVERS.index(case.maneuver)),
                              wind_level=jnp.float32(case.wind_level), start=start)
        residual = jnp.zeros((horizon, 4), jnp.float32)
        alone = float(peak(residual, state0))
        best, opt_state = alone, optimiser.init(residual)
        for i in range(1, iterations + 1):
            residual, opt_state = update(residual, opt_state, state0)
            if i % 25 == 0 or i == iterations:
                best = min(best, float(peak(residual, state0)))
        return {"seed": seed_index, "alone": alone, "best": best}
    return search


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", required=True, help="exported policy .npz")
    parser.add_argument("--rotor", type=int, default=3, choices=(1, 2, 3, 4))
    parser.add_argument("--start", default="upset", choices=sorted(STARTS))
    parser.add_argument("--seeds", type=int, default=100, help="evaluation seeds flown to find the crashes")
    parser.add_argument("--only", type=int, nargs="*", help="search these seed indices instead of the crashed ones")
    parser.add_argument("--horizon", type=int, default=300, help="steps with a residual (0.01 s each)")
    parser.add_argument("--tail", type=int, default=200, help="steps flown on by the policy alone")
    parser.add_argument("--iterations", type=int, default=2000)
    parser.add_argument("--lr", type=float, default=0.02)
    parser.add_argument("--no-record", action="store_true", help="print only; leave RESULTS.md alone")
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    policy = Policy.load(args.policy)
    case = Case("hover", failed_rotor=args.rotor, start=args.start)
    run = run_cases(numpy_controller(policy), [case], seeds=args.seeds, duration_s=40.0, record=0)
    crashed = np.nonzero(np.asarray(run.per_seed["crashed"]).reshape(-1))[0].tolist()
    targets = crashed if args.only is None else args.only
    print(f"{args.policy}: {case.label}, {len(crashed)} of {args.seeds} seeds crash {crashed}; searching {targets}")
    search = make_search(policy, case, args.seeds, horizon=args.horizon, tail=args.tail, iterations=args.iterations,
                         lr=args.lr)
    rows = []
    for i in targets:
        r = search(i)
        r["crashed"] = i in crashed
        if not r["crashed"] and r["alone"] > CRASH_DISTANCE:
            raise RuntimeError(f"seed {i}: the start rebuilt here does not fly as in the evaluation")
        if r["crashed"] and r["alone"] <= CRASH_DISTANCE:
            print(f"seed {i} crashes after the {args.horizon + args.tail} steps searched: raise --tail")
        rows.append(r)
        print(f"seed {i}: peak goal error {r['alone']:.3f} m alone, {r['best']:.3f} m with the best correction",
              flush=True)
    command = "python benchmarks/recoverability.py " + " ".join(argv if argv is not None else sys.argv[1:])
    table = "\n".join(f"| {r['seed']} | {'yes' if r['crashed'] else 'no'} | {r['alone']:.3f} | {r['best']:.3f} | "
                      f"{'yes' if r['best'] <= CRASH_DISTANCE else 'not found'} |" for r in rows)
    body = (f"## Recoverability of crashed flights (`benchmarks/recoverability.py`)\n\n`{command}`\n\n"
            f"Machine: {machine_description()}\n\n"
            f"`{args.policy}`, {case.label}: {len(crashed)} of {args.seeds} seeds crash. For each seed searched, "
            f"a residual on the policy's action over the first {args.horizon} steps, then {args.tail} steps of the "
            f"policy alone; {args.iterations} Adam steps (lr {args.lr}) on a soft peak of the goal error through "
            f"the simulator. A peak within 3 m proves the flight can be saved; above, no correction was found.\n\n"
            "| seed | crashed in the evaluation | peak goal error, policy alone (m) | best correction found (m) | "
            "saved |\n|---|---|---|---|---|\n" + table + f"\n\nTotal {time.perf_counter() - t0:.0f} s.")
    print(body)
    if not args.no_record:
        write_section(f"recoverability_{Path(args.policy).stem}_rotor{args.rotor}_{args.start}", body)


if __name__ == "__main__":
    main()
