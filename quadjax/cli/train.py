"""Train a single-rotor-failure SAC policy: `python -m quadjax.train`.

    python -m quadjax.train                         # default preset, CPU-sized
    python -m quadjax.train --preset tracking --seed 3 --num_envs 512
    python -m quadjax.train --resume runs/paper_hover-seed0-20261213-120000

(also `python -m quadjax.cli.train`). Each run writes to its own directory
(`quadjax.runs.training`): `config.json` (the resolved config), `metrics.csv` (one row
per chunk), TensorBoard events in `tb/`, PNG plots of the training curves,
`checkpoint.msgpack` (atomic, the whole training state), `policy.npz` (the exported
policy, SPEC section 6, at the last checkpoint) and `best_policy.npz` (the policy of the
best evaluation so far) with its networks in `best_networks.msgpack` (a warm start for
another run: `--init_from`), and with `refine_iterations > 0` `refined_policy.npz` (that
policy refined through the simulator, `quadjax.agents.refine`: the one to fly) with its
log `refine.csv`. A run killed at any moment resumes from its last checkpoint with
`--resume`, with nothing lost or duplicated in `metrics.csv`.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import sys

from quadjax.agents.config import DEFAULT_PRESET, TrainConfig, list_presets, load_preset, parse_field_value
from quadjax.runs.checkpoint import CheckpointError
from quadjax.runs.training import TrainingDiverged, train

__all__ = ["build_parser", "main"]


def _field_docs() -> dict[str, str]:
    """Field docstrings of TrainConfig (the string under each field)."""
    source = inspect.getsource(TrainConfig)
    tree = ast.parse(source)
    docs: dict[str, str] = {}
    body = tree.body[0].body
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
            docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


_FIELD_DOCS = _field_docs()


def build_parser() -> argparse.ArgumentParser:
    """The `python -m quadjax.train` command line."""
    parser = argparse.ArgumentParser(
        prog="python -m quadjax.train", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Any TrainConfig field can be set with --field value; tuples as comma lists (--failed_rotors 1,2).")
    parser.add_argument("--preset", default=DEFAULT_PRESET,
                        help=f"training preset in train/ ({', '.join(list_presets())})")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue an interrupted run from its checkpoint")
    parser.add_argument("--run_dir", help="directory for this run (default: runs/NAME-seedS-TIME)")
    parser.add_argument("--no_progress", action="store_true", help="no progress bar")
    default = load_preset(DEFAULT_PRESET)
    for field in dataclasses.fields(TrainConfig):
        doc = (TrainConfig.__dataclass_fields__[field.name].metadata.get("doc")
               or _FIELD_DOCS.get(field.name, ""))
        value = getattr(default, field.name)
        shown = ",".join(str(v) for v in value) if isinstance(value, tuple) else value
        parser.add_argument(f"--{field.name}", metavar=field.name.upper(),
                            help=f"{doc} ({DEFAULT_PRESET}: {shown}; another preset may set it)".replace("%", "%%"))
    return parser


def _parse(name: str, text: str):
    """`parse_field_value`, a value it cannot read ending the command with status 2."""
    try:
        return parse_field_value(name, text)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None


def main(argv: list[str] | None = None) -> int:
    """Run `python -m quadjax.train`; returns the exit status (2: a bad argument or input)."""
    args = build_parser().parse_args(argv)
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    overrides = {name: _parse(name, value) for name, value in vars(args).items()
                 if name in fields and value is not None}
    try:
        if args.resume:
            if overrides:
                raise ValueError(f"--resume uses the run's saved config; do not pass {sorted(overrides)}")
            run_dir = train(run_dir=args.resume, resume=True, progress=not args.no_progress)
        else:
            config = load_preset(args.preset).replace(**overrides)
            config.validate()
            run_dir = train(config, run_dir=args.run_dir, progress=not args.no_progress)
    except (ValueError, TrainingDiverged, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"run directory: {run_dir}\npolicy: {run_dir / 'policy.npz'}")
    if (run_dir / "best_policy.npz").exists():
        print(f"best evaluated policy: {run_dir / 'best_policy.npz'}")
    if (run_dir / "refined_policy.npz").exists():
        print(f"refined policy (the one to fly): {run_dir / 'refined_policy.npz'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
