"""One policy for any failed rotor, distilled from a rotor-1 policy through the vehicle's symmetries.

    python -m quadjax distill --teacher policies/paper_hover.npz --preset any_rotor_hover --out runs/distill
    python -m quadjax distill --teacher baseline --preset robust --out runs/distill-baseline

(also `python -m quadjax.cli.distill`). The preset defines the task the student flies (its
failed rotors, goals, wind, starts and vehicles) and the student's observation scaling; the
teacher is an exported rotor-1 policy or, with `--teacher baseline`, the relaxed-hover LQR
(`quadjax.baseline`) designed for rotor 1. The distillation (`quadjax.agents.distill`) logs
to distill.csv; the student is evaluated as the trainer evaluates its actors
(`quadjax.agents.sac.trainer.make_evaluator`) and exported, with that evaluation in its
metadata, as distilled_policy.npz in `--out`.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import jax

from quadjax.agents.config import load_preset
from quadjax.agents.distill import DistillConfig, make_distiller
from quadjax.agents.refine import policy_action_fn
from quadjax.agents.sac.trainer import make_evaluator
from quadjax.baseline import BaselineConfig, BaselineController
from quadjax.policy.export import export_policy
from quadjax.policy.runtime import Policy, PolicyFileError
from quadjax.sim.params import make_params
from quadjax.task.env import QuadrotorEnv, observation_normalization

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The `python -m quadjax distill` command line."""
    parser = argparse.ArgumentParser(prog="python -m quadjax distill", description=__doc__.split("\n\n")[0])
    parser.add_argument("--teacher", required=True, help="exported rotor-1 policy (.npz), or 'baseline' for the "
                        "relaxed-hover LQR (quadjax.baseline) designed for rotor 1")
    parser.add_argument("--preset", required=True, help="training preset that defines the task (its failed_rotors, "
                        "goals, wind, starts, vehicles) and the student's observation scaling")
    parser.add_argument("--out", required=True, help="output directory (distill.csv, distilled_policy.npz)")
    parser.add_argument("--iterations", type=int, default=DistillConfig.iterations)
    parser.add_argument("--student_hidden", default="128,128", help="student widths (default 128,128)")
    parser.add_argument("--beta_iterations", type=int, default=DistillConfig.beta_iterations)
    parser.add_argument("--lr", type=float, default=DistillConfig.lr)
    parser.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: list[str] | None = None) -> int:
    """`python -m quadjax distill`: distil a rotor-1 policy into an any-rotor policy; returns the
    exit status (2: a bad argument or input)."""
    args = build_parser().parse_args(argv)
    try:
        task = load_preset(args.preset)
        try:
            widths = tuple(int(w) for w in args.student_hidden.split(",") if w.strip())
        except ValueError:
            raise ValueError(f"--student_hidden must be comma-separated layer widths, e.g. 128,128; "
                             f"got {args.student_hidden!r}") from None
        config = DistillConfig(iterations=args.iterations, student_hidden=widths, seed=args.seed,
                               beta_iterations=args.beta_iterations, lr=args.lr)
        params = make_params(task.param_preset)
        env = QuadrotorEnv(task.env_config(), params,
                           randomize_params=task.params_randomizer())
        if args.teacher == "baseline":
            # The relaxed-hover LQR designed for rotor 1 of the nominal vehicle (a controller with memory).
            teacher = BaselineController(params, BaselineConfig(failed_rotor=1))
        else:
            # The teacher runs on its own networks and scaling; the student uses the task's scaling.
            policy = Policy.load(args.teacher)
            if policy.preset != task.param_preset:
                raise ValueError(f"the teacher {args.teacher} was trained on parameter preset {policy.preset!r}, "
                                 f"the task ({args.preset}) flies {task.param_preset!r}")
            teacher = policy_action_fn(policy)

        # The task with the student's widths, checked as the trainer checks a config before compiling.
        student_task = task.replace(actor_hidden=widths).validate(num_devices=len(jax.devices()))
        obs_mean, obs_std = observation_normalization(student_task.obs_error_scale, student_task.obs_velocity_scale)
        student, init, chunk = make_distiller(task, config, env, teacher, obs_mean, obs_std)
        evaluate = make_evaluator(student_task, env, student, obs_mean, obs_std)
    except (ValueError, PolicyFileError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    state = init(jax.random.PRNGKey(config.seed))
    rows, t0 = [], time.perf_counter()
    for _ in range(math.ceil(config.iterations / config.chunk)):
        state, metrics = chunk(state)
        row = {"iteration": int(state.iterations), "wall_time_s": round(time.perf_counter() - t0, 2),
               **{k: float(v) for k, v in jax.device_get(metrics).items()}}
        rows.append(row)
        print(row, flush=True)
    eval_ = {k: float(v) for k, v in jax.device_get(evaluate(state.student, jax.random.PRNGKey(1))).items()}
    print("evaluation:", eval_)
    with (out / "distill.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    path = export_policy(out / "distilled_policy.npz", state.student, obs_mean, obs_std,
                         action_scale=task.env_config().action_scale, w_max=float(params.w_max),
                         u_hover=float(params.u_hover), preset=task.param_preset,
                         metadata={"train_preset": task.name, "teacher": str(args.teacher),
                                   "distill_iterations": int(state.iterations), **{k: eval_[k] for k in eval_}})
    print(f"distilled policy: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
