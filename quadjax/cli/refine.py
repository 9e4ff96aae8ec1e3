"""Refine a trained policy by gradient descent through the differentiable simulator.

    python -m quadjax refine --policy runs/paper_hover-seed0-20261213-120000
    python -m quadjax refine --policy policies/paper_hover.npz --iterations 600 --refine.lr 3e-5
    python -m quadjax refine --policy policies/tracking.networks.msgpack --preset tracking

(also `python -m quadjax.cli.refine`). The starting policy is a training run directory
(its best evaluated actor, else its policy.npz, on the run's own config), an exported
policy (.npz, on the preset that trained it, from its metadata, or `--preset`), or a
checkpoint or networks file (.msgpack, with `--preset`). The fields of that config that
refinement reads (run, task, vehicle, refine, eval) can be overridden as in `python -m
quadjax.train` (`--refine.lr 3e-5 --refine.huber 0.1`); the SAC fields come with the
starting policy (its widths) or its config (the observation scaling it was trained with).
The refinement (`quadjax.agents.refine`, run by `quadjax.runs.training.refine_run`)
writes refine.csv, refined_policy.npz (its best evaluation, the starting policy included)
and refine_last_policy.npz (the last iterate) to `--out`: by default the run directory,
or RUN_ROOT/refine-NAME-TIME.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from quadjax.agents.config import DEFAULT_PRESET, TrainConfig, list_presets, load_preset
from quadjax.agents.refine import actor_params_from_policy
from quadjax.agents.sac.trainer import make_trainer
from quadjax.cli._tyro import describe, parse_config
from quadjax.policy.runtime import Policy, PolicyFileError
from quadjax.runs.training import TrainingDiverged, refine_run, refine_steps

__all__ = ["build_parser", "main"]

PROG = "python -m quadjax refine"
GROUPS = ("run", "task", "vehicle", "refine", "eval")
"""The config's concerns refinement reads, and so the ones its command line offers."""
FIELDS = {"run": ("name", "seed", "run_root"),
          "eval": ("seeds", "trajectory", "duration", "pass_rmse", "stop_on_pass", "confirm")}
"""Of those, the groups it reads only in part: the fields it offers of them (SAC's length,
checkpoints, logging, populations, CPU split and evaluation schedule are the training command's:
a refinement is one learner's)."""


def _start(args: argparse.Namespace) -> tuple[TrainConfig, Any, str]:
    """(task config, starting actor parameters or a Policy, description) from --policy."""
    path = Path(args.policy)
    if path.is_dir():
        if not (path / "config.json").is_file():
            raise ValueError(f"{path} is not a training run directory (no config.json)")
        config = TrainConfig.load(path / "config.json")
        if (path / "best_networks.msgpack").is_file():
            return config, path / "best_networks.msgpack", f"{path} (best evaluated actor)"
        return config, Policy.load(path / "policy.npz"), f"{path / 'policy.npz'}"
    if path.suffix == ".msgpack":  # a checkpoint or networks file (save_networks)
        if not args.preset:
            raise ValueError(f"{path}: pass --preset, the task these networks were trained on")
        return load_preset(args.preset), path, f"{path} (actor)"
    policy = Policy.load(path)
    preset = args.preset or str(policy.metadata.get("meta_train_preset", "")) or None
    if preset is None:
        raise ValueError(f"{path} does not say which preset trained it: pass --preset")
    return load_preset(preset), policy, str(path)


def build_parser() -> argparse.ArgumentParser:
    """The options of `python -m quadjax refine` read before the config's fields (`--help`
    goes on to tyro, which lists those)."""
    parser = argparse.ArgumentParser(prog=PROG, add_help=False, allow_abbrev=False)
    parser._optionals.title = "the starting policy and the output"
    parser.add_argument("--policy", help="training run directory, an exported policy (.npz), or a "
                        "checkpoint or networks file (.msgpack, with --preset); required")
    parser.add_argument("--preset", metavar="NAME", help=f"training preset to refine on ({', '.join(list_presets())}; "
                        "default: the run's config, or the preset that trained the .npz, from its metadata)")
    parser.add_argument("--iterations", type=int, metavar="INT", help="refinement steps, rounded up to whole "
                        "--refine.chunk (default: the config's refine.iterations, or 600 where that is 0)")
    parser.add_argument("--out", metavar="DIR", help="output directory for refine.csv, refined_policy.npz (the best "
                        "evaluated iterate) and refine_last_policy.npz (the last) (default: the run directory, or "
                        "RUN_ROOT/refine-NAME-TIME)")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True,
                        help="show a progress bar (default: True)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """`python -m quadjax refine`: refine a run's best actor or an exported policy on its task;
    returns the exit status (2: a bad argument or input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    wants_help = any(a in ("-h", "--help") for a in rest)
    try:
        if args.policy is None and not wants_help:
            raise ValueError("--policy is required (a run directory, an exported .npz, or a .msgpack with --preset)")
        if args.policy is None:  # --help alone: the fields on the preset's (or the default preset's) values
            config, start, source = load_preset(args.preset or DEFAULT_PRESET), None, ""
        else:
            config, start, source = _start(args)
        if isinstance(start, Policy):
            widths = tuple(int(w.shape[1]) for w in start.weights[:-1])
            config = config.replace(**{"sac.actor_hidden": widths})
        # Asked to refine, it refines all its iterations (--eval.stop-on-pass stops at the first pass).
        config = config.replace(**{"eval.stop_on_pass": False})
        shown = f"the {args.preset or DEFAULT_PRESET} preset" if args.policy is None else f"--policy {args.policy}"
        config = parse_config(config, rest, PROG, describe(parser, __doc__.split("\n\n")[0], shown), GROUPS,
                              only=FIELDS)
        # A config's refine.iterations = 0 (SAC only) means 600 here, unless this command line set it.
        if args.iterations is not None:
            flag, iterations = "--iterations", args.iterations
        elif any(a.split("=")[0] == "--refine.iterations" for a in rest):
            flag, iterations = "--refine.iterations", config.refine.iterations
        else:
            flag, iterations = "--refine.iterations", config.refine.iterations or 600
        if iterations < 1:
            raise ValueError(f"{flag} must be >= 1, got {iterations}")
        config = config.replace(**{"refine.iterations": iterations}).validate()
        trainer = make_trainer(config)
        if isinstance(start, Policy):
            for name, got, want in (("obs_mean", start.obs_mean, trainer.obs_mean),
                                    ("obs_std", start.obs_std, trainer.obs_std)):
                if not np.allclose(got, np.asarray(want)):
                    raise ValueError(f"the policy's {name} differs from the task config's observation scaling")
            actor = actor_params_from_policy(start, config.sac.init_log_std)
        else:
            try:
                saved = serialization.msgpack_restore(Path(start).read_bytes())["state"]["replicated"]
            except Exception as err:  # noqa: BLE001 - msgpack raises many types for a bad file
                raise ValueError(f"{start} is not a readable quadjax checkpoint or networks file: {err}") from err
            actor = jax.tree.map(jnp.asarray, saved["actor_average"] if "actor_average" in saved else saved["actor"])
        if args.out:
            out = Path(args.out)
        elif Path(args.policy).is_dir():
            out = Path(args.policy)
        else:
            out = Path(config.run.run_root) / f"refine-{Path(args.policy).stem}-{time.strftime('%Y%m%d-%H%M%S')}"
        out.mkdir(parents=True, exist_ok=True)
        steps = refine_steps(iterations, config.refine.chunk)
        rounded = f" ({flag} {iterations} rounded up to whole --refine.chunk {config.refine.chunk})" \
            if steps != iterations else ""
        print(f"refining {source} on preset {config.run.name!r} for {steps} steps{rounded} "
              f"({PROG} {' '.join(shlex.quote(a) for a in argv)})")
        carried = {}  # what the starting policy says of the SAC run that made it
        if isinstance(start, Policy):
            carried = {k[len("meta_"):]: v for k, v in start.metadata.items()
                       if k in ("meta_env_steps", "meta_updates", "meta_seed")}
        path = refine_run(trainer, out, actor, progress=args.progress, metadata=carried)
    except (ValueError, PolicyFileError, TrainingDiverged, KeyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"refined policy: {path} (best evaluation), {out / 'refine_last_policy.npz'} (last iterate)\n"
          f"log: {out / 'refine.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
