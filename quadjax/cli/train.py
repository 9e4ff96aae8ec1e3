"""Train a single-rotor-failure SAC policy: `python -m quadjax.train`.

    python -m quadjax.train                                  # default preset, CPU-sized
    python -m quadjax.train --preset quick --run.seed 3 --sac.num-envs 512
    python -m quadjax.train --config RUN_DIR/config.json --run.seed 1   # a run's config, another seed
    python -m quadjax.train --resume RUN_DIR     # RUN_DIR: a run's directory, runs/paper_hover-seed0-TIME
    python -m quadjax.train --run-dir runs/two --run.num-seeds 1 --run.cpu-devices 1 \\
        --coordinator 127.0.0.1:4711 --num-processes 2 --process-id 0   # and --process-id 1 beside it
    python -m quadjax.train --preset robust --dry-run        # a pipeline preset: its stages' commands

(also `quadjax train` and `python -m quadjax.cli.train`). The starting config is a preset
(`--preset`, default paper_hover), a run's config.json (`--config`) or, with `--resume`,
the interrupted run's own; every field of `quadjax.agents.config.TrainConfig` can then be
set by its dotted, dashed path (`--sac.num-envs 512`, `--task.failed-rotors 1 2`,
`--run.no-tensorboard`; tuples as separate words). `--help` lists them, each with its type
and the starting config's value (`--preset quick --help`: quick's). `--dry-run`
prints the resolved config and exits.

A preset with a pipeline file, `train/pipelines/NAME.toml` (`robust`, `tracking`), is made by
several commands in a row rather than one SAC run, for example DAgger, then refinement stages
(`quadjax.runs.pipeline`). `--preset robust` runs its stages one after the other into the run
directory, `--resume` goes on from the first unfinished stage, `--dry-run` prints their
commands; `--config FILE.toml` runs a pipeline file of your own. A pipeline's settings are its
stages' own, so it takes no field overrides.

Each run writes to its own directory (`quadjax.runs.training`): `config.json` (the resolved
config, nested; `--config` takes it back), `metrics.csv` (one row per chunk), TensorBoard
events in `tb/`, PNG plots of the training curves, `checkpoint.msgpack` (atomic, the whole
training state), `policy.npz` (the exported policy, SPEC section 6, at the last checkpoint)
and `best_policy.npz` (the policy of the best evaluation so far) with its networks in
`best_networks.msgpack` (a warm start for another run: `--run.init-from`), and with
`refine.iterations > 0` `refined_policy.npz` (that policy refined through the simulator,
`quadjax.agents.refine`: the one to fly) with its log `refine.csv`; at the end the command
flies the policy to fly on the SPEC hover check (hover runs; `hover_check.json`, `--no-check`
to skip it), on other starts than the evaluations that chose it. A run killed at any
moment resumes from its last checkpoint with `--resume`, with nothing lost or duplicated in
`metrics.csv`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path

import jax

from quadjax.agents.config import DEFAULT_PRESET, RunConfig, TrainConfig, list_presets, load_preset
from quadjax.cli._tyro import describe, parse_config
from quadjax.policy.runtime import Policy
from quadjax.rollout.evaluation import hover_check
from quadjax.runs import distributed, pipeline
from quadjax.runs.checkpoint import CheckpointError, warm_start_file
from quadjax.runs.loading import policy_to_fly
from quadjax.runs.training import TrainingDiverged, train

__all__ = ["build_parser", "load_start", "pipeline_source", "parse_config", "main", "summary", "held_out_check"]

PROG = "python -m quadjax.train"


def build_parser() -> argparse.ArgumentParser:
    """The options read before the config's fields: where the config starts, and the run's
    directory and progress bar (`--help` goes on to tyro, which lists the fields)."""
    parser = argparse.ArgumentParser(prog=PROG, add_help=False, allow_abbrev=False)
    parser._optionals.title = "the starting config and the run"
    start = parser.add_mutually_exclusive_group()
    piped = pipeline.pipeline_presets()
    start.add_argument("--preset", help=f"training preset in train/ ({', '.join(list_presets())}; "
                       f"default {DEFAULT_PRESET}" + (f"; {', '.join(piped)}: a pipeline of stages, "
                                                      "train/pipelines/" if piped else "") + ")")
    start.add_argument("--config", metavar="FILE", help="a run's config.json (or a preset-style TOML file)")
    start.add_argument("--resume", metavar="RUN_DIR", help="continue an interrupted run from its checkpoint, "
                       "on its own config.json (a pipeline run: from its first unfinished stage)")
    parser.add_argument("--run-dir", metavar="DIR", help="directory for this run (default: "
                        "RUN_ROOT/NAME-seedS-TIME; a pipeline: RUN_ROOT/NAME-TIME)")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True,
                        help="show a progress bar (default: True)")
    parser.add_argument("--check", action=argparse.BooleanOptionalAction, default=True,
                        help="at the end of a run evaluated on the hover, run the SPEC hover check (100 seeds, "
                             "40 s, through quadjax.inference) on the policy to fly, from other starts than the "
                             "evaluations that chose it, and write hover_check.json (default: True)")
    parser.add_argument("--dry-run", action="store_true",
                        help="print the resolved config (a pipeline: its stages' commands) and exit")
    multi = parser.add_argument_group("multi-process data parallelism (jax.distributed; every process runs the "
                                      "same command with its own --process-id and the same --run-dir)")
    multi.add_argument("--coordinator", metavar="HOST:PORT", help="process 0's address")
    multi.add_argument("--num-processes", type=int, default=1, metavar="INT", help="processes in the run (default: 1)")
    multi.add_argument("--process-id", type=int, default=0, metavar="INT",
                       help="this process's index, 0 .. N-1 (default: 0)")
    return parser


def load_start(args: argparse.Namespace) -> TrainConfig:
    """The starting config of `--preset`, `--config` or `--resume` (ValueError naming the problem)."""
    if args.resume:
        path = Path(args.resume) / "config.json"
        if not path.is_file():
            raise ValueError(f"{args.resume} is not a quadjax run directory (no config.json, nor the "
                             f"{pipeline.PIPELINE_COPY} of a pipeline run)")
        return TrainConfig.load(path)
    if args.config:
        path = Path(args.config)
        if not path.is_file():
            raise ValueError(f"--config: no file {path}")
        return load_preset(str(path)) if path.suffix == ".toml" else TrainConfig.load(path)
    return load_preset(args.preset or DEFAULT_PRESET)


def refined_note(path: Path) -> str:
    """Which refinement iterate a refined_policy.npz holds: iteration 0 is the policy the refinement
    started from (it passed the refinement's first evaluation, or no iterate flew better)."""
    try:
        iteration = int(Policy.load(path).metadata.get("meta_refine_iterations", -1))
    except ValueError:  # PolicyFileError: the file speaks for itself when it is flown
        return ""
    if iteration == 0:
        return (" (iteration 0: the policy the refinement started from; it passed the refinement's first "
                "evaluation, or no iterate flew better)")
    return f" (iteration {iteration})" if iteration > 0 else ""


def planned_devices(config: TrainConfig, num_processes: int) -> int:
    """The devices a run of `config` would train on over `num_processes` processes like this one:
    `run.cpu_devices` each where it splits the CPU, else this process's devices (`--dry-run`'s
    check; it starts JAX's backends, so the run itself does not call it)."""
    if config.run.cpu_devices > 1 and jax.default_backend() == "cpu":
        return config.run.cpu_devices * num_processes
    return jax.local_device_count() * num_processes


def start_name(args: argparse.Namespace) -> str:
    """What `load_start` reads, in words (`--help` names it: its defaults are its values)."""
    if args.resume:
        return f"the run {args.resume}"
    if args.config:
        return f"the config {args.config}"
    return f"the {args.preset or DEFAULT_PRESET} preset"


def pipeline_source(args: argparse.Namespace) -> Path | None:
    """The pipeline file the command runs: `--preset NAME` with a train/pipelines/NAME.toml, a
    `--config` TOML file that lists stages, or the copy in a pipeline run's `--resume` directory;
    None for a training run."""
    if args.resume:
        copy = Path(args.resume) / pipeline.PIPELINE_COPY
        return copy if copy.is_file() else None
    if args.config:
        path = Path(args.config)
        if path.suffix == ".toml" and path.is_file():
            try:
                return path if pipeline.is_pipeline(tomllib.loads(path.read_text())) else None
            except tomllib.TOMLDecodeError as err:
                raise ValueError(f"--config {path}: {err}") from None
        return None
    return pipeline.pipeline_file(args.preset or DEFAULT_PRESET)


def _run_pipeline(args: argparse.Namespace, source: Path, rest: list[str], parser: argparse.ArgumentParser) -> int:
    """`python -m quadjax.train` on a pipeline: its stages, one after the other (or their commands)."""
    wants_help = any(a in ("-h", "--help") for a in rest)
    if rest and not wants_help:
        raise ValueError(f"{source} is a pipeline: its settings are its stages' own, so it takes no field overrides "
                         f"({' '.join(rest)}); copy the file, change it, and pass --config COPY")
    if args.num_processes > 1 or args.coordinator:
        raise ValueError(f"{source} is a pipeline: its stages run one process each (no --coordinator)")
    if args.resume:
        run_dir = Path(args.resume)
    elif args.run_dir:
        run_dir = Path(args.run_dir)
    else:
        name = args.preset or Path(source).stem
        run_dir = Path(RunConfig.run_root) / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"
    if wants_help or args.dry_run:
        if wants_help:
            parser.print_help()
            print(f"\n{source} is a pipeline of stages, each a `python -m quadjax TOOL` command:")
        for stage in pipeline.stages(pipeline.load_pipeline(source), run_dir, args.progress):
            print(f"{stage.name}: {stage.shell()}")
        return 0
    print(f"pipeline {source}: run directory {run_dir}" + (" (resumed)" if args.resume else ""), flush=True)
    try:
        result = pipeline.run_pipeline(source, run_dir, resume=bool(args.resume), progress=args.progress,
                                       echo=lambda line: print(line, flush=True))
    except RuntimeError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"interrupted; the finished stages are kept: go on with {PROG} --resume {run_dir}", file=sys.stderr)
        return 130
    print(f"run directory: {run_dir}\npolicy to fly: {result}\nstage log: {run_dir / pipeline.PIPELINE_LOG}\n"
          f"its figures: python -m quadjax scenarios --policy {run_dir.name}={result} --out {run_dir / 'scenarios'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run `python -m quadjax.train`; returns the exit status (2: a bad argument or input, 1: a
    pipeline stage that failed)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    wants_help = any(a in ("-h", "--help") for a in rest)
    try:
        source = pipeline_source(args)
        if source is not None:
            return _run_pipeline(args, source, rest, parser)
        start = load_start(args)
        if args.resume and rest and not wants_help:
            raise ValueError(f"--resume continues the run on its saved config; do not pass {rest}")
        # Validated for its processes here, before they connect to each other.
        config = parse_config(start, rest, PROG, describe(parser, __doc__.split("\n\n")[0], start_name(args)),
                              num_processes=args.num_processes)
        if config.run.init_from and not args.resume:
            warm_start_file(config.run.init_from)  # a missing file named before anything compiles
        if args.dry_run:  # the checks a run makes of its devices too, without starting it
            config.validate(num_devices=planned_devices(config, args.num_processes), num_processes=args.num_processes)
            print(json.dumps(config.to_dict(), indent=2))
            return 0
        distributed.use_cpu_devices(config.run.cpu_devices)  # before JAX starts; a resumed run's own
        if args.num_processes > 1 or args.coordinator:
            if not args.coordinator:
                raise ValueError("--num-processes > 1 needs --coordinator HOST:PORT (process 0's address)")
            distributed.initialize(args.coordinator, args.num_processes, args.process_id)
        if args.resume:
            run_dir = train(run_dir=args.resume, resume=True, progress=args.progress)
        else:
            run_dir = train(config, run_dir=args.run_dir, progress=args.progress)
    except (ValueError, TrainingDiverged, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if not distributed.is_main():
        return 0
    print(f"run directory: {run_dir}\npolicy: {run_dir / 'policy.npz'}")
    if (run_dir / "best_policy.npz").exists():
        print(f"best evaluated policy: {run_dir / 'best_policy.npz'}")
    if (run_dir / "refined_policy.npz").exists():
        print(f"refined policy: {run_dir / 'refined_policy.npz'}{refined_note(run_dir / 'refined_policy.npz')}")
    print(summary(run_dir))
    if args.check:
        report = held_out_check(run_dir)
        if report:
            print(report)
    return 0


def held_out_check(run_dir: Path, seeds: int = 100, duration_s: float = 40.0) -> str | None:
    """The SPEC hover check (`quadjax.rollout.evaluation.hover_check`: rotor 1 failed, `seeds`
    SPEC starts, `duration_s` s) of the run's policy to fly, at the run's `eval.pass_rmse`,
    written to `hover_check.json`: figures from other starts than the evaluations that chose the
    policy. A line saying what it measured; None for a run not evaluated on the hover, or without
    a policy yet."""
    path = policy_to_fly(run_dir)
    if path is None or not (run_dir / "config.json").exists():
        return None
    name = path.name
    config = TrainConfig.load(run_dir / "config.json")
    if config.eval.trajectory != "hover":
        return None
    t0 = time.perf_counter()
    check = hover_check(Policy.load(run_dir / name), seeds=seeds, threshold=config.eval.pass_rmse,
                        duration_s=duration_s)
    record = {"policy": name, "seeds": seeds, "duration_s": duration_s, "seconds": time.perf_counter() - t0,
              **{k: check[k] for k in ("threshold", "crashes", "rmse_mean", "rmse_worst", "passed")}}
    (run_dir / "hover_check.json").write_text(json.dumps(record, indent=2) + "\n")
    verdict = "passes" if check["passed"] else "does NOT pass"
    return (f"hover check of {name} ({seeds} SPEC starts, {duration_s:g} s, rotor 1 failed, through "
            f"quadjax.inference): {check['crashes']} crashes, worst rmse {check['rmse_worst']:.3f} m, mean "
            f"{check['rmse_mean']:.3f} m: {verdict} (no crash, worst <= {config.eval.pass_rmse:g} m); "
            f"{run_dir / 'hover_check.json'}")


def summary(run_dir: Path) -> str:
    """The policy to fly (refined, else best evaluated, else latest), its evaluation's figures
    and whether they pass, and the training curves' figure."""
    path = policy_to_fly(run_dir)
    if path is None or not (run_dir / "config.json").exists():
        return f"no policy in {run_dir} yet"
    name = path.name
    config = TrainConfig.load(run_dir / "config.json")
    meta = Policy.load(run_dir / name).metadata
    lines = [f"policy to fly: {run_dir / name}"]
    if "meta_eval_crashes" in meta:
        crashes, worst = float(meta["meta_eval_crashes"]), float(meta["meta_eval_rmse_worst"])
        verdict = "passes" if crashes == 0 and worst <= config.eval.pass_rmse else "does NOT pass"
        starts = int(float(meta.get("meta_eval_starts", config.eval.seeds)))
        where = f"{starts} {config.eval.trajectory} starts, {config.eval.duration:g} s"
        lines.append(f"  its evaluation ({where}): "
                     f"{crashes:g} crashes, worst rmse {worst:.3f} m, mean {float(meta['meta_eval_rmse_mean']):.3f} m: "
                     f"{verdict} (no crash, worst <= {config.eval.pass_rmse:g} m)")
    lines.append(f"training curves: {run_dir / 'training_curves.png'}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
