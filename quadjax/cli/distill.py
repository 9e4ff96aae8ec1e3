"""One policy for any failed rotor, distilled from a rotor-1 policy through the vehicle's symmetries.

    python -m quadjax distill --teacher policies/paper_hover.npz --preset any_rotor_hover --out runs/distill
    python -m quadjax distill --teacher baseline --preset robust --out runs/distill-baseline \
        --distill.iterations 6000 --distill.student-hidden 256 256

(also `python -m quadjax.cli.distill`). The preset defines the task the student flies (its
failed rotors, goals, wind, starts and vehicles) and the student's observation scaling; its
task, vehicle and eval fields can be overridden as in `python -m quadjax.train`
(`--task.wind-range 0 2`), the distillation's own settings as `--distill.FIELD`. The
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
from quadjax.cli._tyro import describe, parse_options
from quadjax.policy.export import export_policy
from quadjax.policy.runtime import Policy, PolicyFileError
from quadjax.sim.params import make_params
from quadjax.task.env import QuadrotorEnv, observation_normalization

__all__ = ["FIELDS", "GROUPS", "build_parser", "main"]

PROG = "python -m quadjax distill"


GROUPS = ("task", "vehicle", "eval")
"""The preset's concerns the command line offers: what the student flies and how it is evaluated
(its observation scaling stays the preset's; its widths are distill.student_hidden)."""
FIELDS = {"eval": ("seeds", "trajectory", "duration")}
"""Of the evaluation, what the student's one evaluation reads (no schedule, no pass or stop)."""


def build_parser() -> argparse.ArgumentParser:
    """The options of `python -m quadjax distill` read before the fields (`--help` goes on to
    tyro, which lists those)."""
    parser = argparse.ArgumentParser(prog=PROG, add_help=False, allow_abbrev=False)
    parser._optionals.title = "the teacher, the task and the output"
    parser.add_argument("--teacher", help="exported rotor-1 policy (.npz), or 'baseline' for the "
                        "relaxed-hover LQR (quadjax.baseline) designed for rotor 1; required")
    parser.add_argument("--preset", help="training preset that defines the task (its task.failed_rotors, "
                        "goals, wind, starts, vehicles) and the student's observation scaling; required")
    parser.add_argument("--out", help="output directory (distill.csv, distilled_policy.npz); required")
    return parser


def main(argv: list[str] | None = None) -> int:
    """`python -m quadjax distill`: distil a rotor-1 policy into an any-rotor policy; returns the
    exit status (2: a bad argument or input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    wants_help = any(a in ("-h", "--help") for a in rest)
    try:
        missing = [f"--{name}" for name in ("teacher", "preset", "out") if getattr(args, name) is None]
        if missing and not wants_help:
            hint = "; the policy to distil is --teacher" if "--policy" in rest and "--teacher" in missing else ""
            raise ValueError(f"{', '.join(missing)} required{hint}")
        task, options = parse_options(load_preset(args.preset or "any_rotor_hover"), rest, PROG,
                                      describe(parser, __doc__.split("\n\n")[0],
                                               f"the {args.preset or 'any_rotor_hover'} preset"), GROUPS,
                                      {"distill": DistillConfig()}, only=FIELDS)
        config = options["distill"]
        widths = config.student_hidden
        params = make_params(task.vehicle.preset)
        env = QuadrotorEnv(task.task, params, randomize_params=task.vehicle.randomizer())
        if args.teacher == "baseline":
            # The relaxed-hover LQR designed for rotor 1 of the nominal vehicle (a controller with memory).
            teacher = BaselineController(params, BaselineConfig(failed_rotor=1))
        else:
            # The teacher runs on its own networks and scaling; the student uses the task's scaling.
            policy = Policy.load(args.teacher)
            if policy.preset != task.vehicle.preset:
                raise ValueError(f"the teacher {args.teacher} was trained on parameter preset {policy.preset!r}, "
                                 f"the task ({args.preset}) flies {task.vehicle.preset!r}")
            teacher = policy_action_fn(policy)

        # The task with the student's widths, checked as the trainer checks a config before compiling.
        student_task = task.replace(**{"sac.actor_hidden": widths}).validate(num_devices=len(jax.devices()))
        obs_mean, obs_std = observation_normalization(student_task.sac.obs_error_scale,
                                                      student_task.sac.obs_velocity_scale)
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
                         action_scale=task.task.action_scale, w_max=float(params.w_max),
                         u_hover=float(params.u_hover), preset=task.vehicle.preset,
                         metadata={**task.policy_metadata(), "seed": config.seed, "teacher": str(args.teacher),
                                   "distill_iterations": int(state.iterations), **{k: eval_[k] for k in eval_}})
    print(f"distilled policy: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
