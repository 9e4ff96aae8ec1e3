"""Time from a cold start to the first checkpoint that passes the hover check.

    python benchmarks/train_speed.py                      # default preset, up to 30 min
    python benchmarks/train_speed.py --max_minutes 5 --check_every 4
    python benchmarks/train_speed.py --keep_going --sac.updates-per-step 8 --sac.actor-lr 3e-4

Any TrainConfig field can be overridden with the training command's flags
(`--sac.num-envs 512`; `python -m quadjax.train --help` lists them).

Trains the preset chunk by chunk in this process (imports and compilation
included in the clock), exports the policy every `--check_every` chunks and
runs the hover check on it through the NumPy inference module (SPEC section 5
hover, 40 s, 100 seeds, no crash and worst-seed rmse <= 0.1 m). With
`--refine N`, every checked policy that does not crash (but has not passed) is
refined for N steps through the simulator (`quadjax.agents.refine`, the step the training
CLI runs after SAC when refine.iterations > 0) and checked again; the refinement
is on the training clock. The time spent in the checks is excluded from the
training clock and reported apart.
Writes the figures and the machine to benchmarks/RESULTS.md (section train_speed).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

T0 = time.perf_counter()


import jax  # noqa: E402

from quadjax.agents.config import TrainConfig, load_preset  # noqa: E402
from quadjax.agents.sac.trainer import make_trainer  # noqa: E402
from quadjax.cli.train import parse_config  # noqa: E402
from quadjax.inference import Policy  # noqa: E402
from quadjax.policy.export import export_policy  # noqa: E402
from quadjax.rollout.evaluation import hover_check  # noqa: E402
from quadjax.runs.checkpoint import save_networks, warm_start  # noqa: E402

_REFINER_CACHE: dict = {}


def _refine(config: TrainConfig, trainer, state, steps: int):
    """The exported actor of `state` refined for `steps` steps (`quadjax.agents.refine`); (params, seconds)."""
    from quadjax.agents.refine import refine_params

    t = time.perf_counter()
    actor = refine_params(trainer, trainer.policy_params(state), steps, config.run.seed, _REFINER_CACHE)
    return actor, time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="paper_hover")
    parser.add_argument("--max_minutes", type=float, default=30.0, help="give up after this much training time")
    parser.add_argument("--check_every", type=int, default=4, help="chunks between hover checks")
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--no_write", action="store_true", help="print only; leave RESULTS.md alone")
    parser.add_argument("--keep_going", action="store_true",
                        help="train on after the first pass (to --max_minutes), checking as before")
    parser.add_argument("--save_dir", help="keep every checked policy here as UPDATES.npz")
    parser.add_argument("--refine", type=int, default=0, metavar="N",
                        help="refine each crash-free checked policy for N steps and check it again (0: off)")
    parser.add_argument("--refine_max_crashes", type=int, default=0,
                        help="refine checked policies with at most this many crashing seeds (default 0)")
    args, rest = parser.parse_known_args()

    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from _report import machine_description, write_section

    # The preset's own length (its learning-rate schedule depends on it); --max_minutes caps the clock.
    start = load_preset(args.preset).replace(**{"eval.every": 0})
    try:
        config = parse_config(start, rest, "python benchmarks/train_speed.py", __doc__.split("\n\n")[0])
    except ValueError as err:
        raise SystemExit(f"error: {err}") from None
    trainer = make_trainer(config)
    state = trainer.init(jax.random.PRNGKey(config.run.seed))
    if config.run.init_from:
        state = warm_start(state, config.run.init_from)
    jax.block_until_ready(state)
    check_time, refine_time, chunk_times, history = 0.0, 0.0, [], []
    passed_at = None
    tmp = tempfile.mkdtemp()
    for chunk in range(config.num_chunks):
        t = time.perf_counter()
        state, metrics = trainer.chunk(state)
        jax.block_until_ready(metrics)
        chunk_times.append(time.perf_counter() - t)
        train_clock = time.perf_counter() - T0 - check_time
        if (chunk + 1) % args.check_every == 0:
            t = time.perf_counter()
            path = export_policy(f"{tmp}/policy.npz", trainer.policy_params(state), trainer.obs_mean, trainer.obs_std,
                                 action_scale=0.15, w_max=float(trainer.env.params.w_max),
                                 u_hover=float(trainer.env.params.u_hover), preset=config.vehicle.preset)
            result = hover_check(Policy.load(path), seeds=args.seeds)
            if args.save_dir:
                Path(args.save_dir).mkdir(parents=True, exist_ok=True)
                updates = int(state.replicated.updates)
                shutil.copy(path, Path(args.save_dir) / f"{updates}.npz")
                save_networks(Path(args.save_dir) / f"{updates}.msgpack", state)  # for --run.init-from ...
            check_time += time.perf_counter() - t
            history.append((train_clock, int(state.replicated.updates), result))
            print(f"{train_clock:7.1f} s  updates {int(state.replicated.updates):7d}  crashes {result['crashes']:3d}"
                  f"  rmse mean {result['rmse_mean']:.3f}  worst {result['rmse_worst']:.3f}", flush=True)
            if args.refine and not result["passed"] and result["crashes"] <= args.refine_max_crashes:
                t = time.perf_counter()
                refined, seconds = _refine(config, trainer, state, args.refine)
                path = export_policy(f"{tmp}/refined.npz", refined, trainer.obs_mean, trainer.obs_std,
                                     action_scale=0.15, w_max=float(trainer.env.params.w_max),
                                     u_hover=float(trainer.env.params.u_hover), preset=config.vehicle.preset)
                check_start = time.perf_counter()
                result = hover_check(Policy.load(path), seeds=args.seeds)
                check_time += time.perf_counter() - check_start
                refine_time += check_start - t
                train_clock += check_start - t
                history.append((train_clock, int(state.replicated.updates), result))
                print(f"{train_clock:7.1f} s  + refined {args.refine} steps ({seconds:.0f} s): crashes "
                      f"{result['crashes']:3d}  rmse mean {result['rmse_mean']:.3f}  worst {result['rmse_worst']:.3f}",
                      flush=True)
            if result["passed"] and passed_at is None:
                passed_at = history[-1]
            if passed_at is not None and not args.keep_going:
                break
        if train_clock > args.max_minutes * 60:
            break

    steady = chunk_times[1:] or chunk_times
    per_chunk = sum(steady) / len(steady)
    updates_s = config.run.chunk_steps * config.sac.updates_per_step / per_chunk
    env_steps_s = config.run.chunk_steps * config.sac.num_envs / per_chunk
    best = min(history, key=lambda h: (h[2]["crashes"], h[2]["rmse_worst"])) if history else None
    lines = [
        f"Machine: {machine_description()}",
        f"Command: `python benchmarks/train_speed.py --preset {args.preset} --max_minutes {args.max_minutes:g}"
        f" --check_every {args.check_every}" + (f" --refine {args.refine}" if args.refine else "")
        + (f" --refine_max_crashes {args.refine_max_crashes}" if args.refine and args.refine_max_crashes else "")
        + (f" {' '.join(rest)}" if rest else "") + "`",
        f"XLA_FLAGS: `{os.environ.get('XLA_FLAGS', '')}`",
        "",
        "| figure | value |",
        "|---|---|",
        f"| preset | {args.preset} ({config.sac.num_envs} envs, {config.sac.updates_per_step} updates/step, batch "
        f"{config.sac.batch_size}, actor {config.sac.actor_hidden}, critic {config.sac.critic_hidden}) |",
        f"| first chunk (compile + {config.run.chunk_steps} steps) | {chunk_times[0]:.1f} s |",
        f"| updates/s (steady) | {updates_s:.0f} |",
        f"| env steps/s during training (steady) | {env_steps_s:.0f} |",
    ]
    if passed_at:
        lines.append(f"| time to pass the hover check (cold start, checks excluded) | **{passed_at[0]:.0f} s** "
                     f"({passed_at[1]} updates; worst rmse {passed_at[2]['rmse_worst']:.3f} m) |")
    else:
        lines.append(f"| time to pass the hover check | **not within {min(args.max_minutes, train_clock / 60):.0f} min "
                     f"({config.run.total_steps} vectorised steps)** |")
    if best:
        lines.append(f"| best check seen | {best[2]['crashes']} crashes, worst rmse {best[2]['rmse_worst']:.3f} m, "
                     f"mean {best[2]['rmse_mean']:.3f} m at {best[0]:.0f} s |")
    if args.refine:
        lines.append(f"| of the training clock: refinement ({args.refine} steps per refined check) | "
                     f"{refine_time:.0f} s |")
    lines.append(f"| time spent in hover checks (excluded) | {check_time:.0f} s |")
    text = "## Training speed (`benchmarks/train_speed.py`)\n\n" + "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section("train_speed", text)


if __name__ == "__main__":
    main()
