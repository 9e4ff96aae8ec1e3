"""Run a staged pipeline (pipeline.toml: how policies/robust.npz was made), one command per stage.

    python experiments/robust/run_pipeline.py --dry-run           # print every stage's command
    python experiments/robust/run_pipeline.py                     # run them all, in order
    python experiments/robust/run_pipeline.py --from stage16      # go on from stage 16 (earlier outputs kept)
    python experiments/robust/run_pipeline.py --out runs/robust-2 # another output root

Each stage runs as its own process (`launcher` of the pipeline file, `python` meaning this
interpreter); the run stops at the first stage that fails. At the end the refinement stages'
logs (each stage's refine.csv) are gathered into OUT/stage_logs.csv, one row per logged
iteration with the stage's number in a `stage` column, the format of this folder's
stage_logs.csv. The pipeline file's header describes its format.
"""

from __future__ import annotations

import argparse
import csv
import shlex
import subprocess
import sys
import tomllib
from collections.abc import Iterable
from pathlib import Path

HERE = Path(__file__).resolve().parent


def load(path: str | Path) -> dict:
    """The pipeline file as a dict (tomllib keeps the order of tables and keys)."""
    with open(path, "rb") as f:
        return tomllib.load(f)


def _expand(items: list, vehicles: dict, lists: dict[str, list[str]]) -> list[str]:
    """An array value with its short names ([vehicles]) and "@STAGE" references replaced."""
    out: list[str] = []
    for item in items:
        if item.startswith("@"):
            if item[1:] not in lists:
                raise ValueError(f"{item}: no earlier stage of that name sets vehicle.focus")
            out += lists[item[1:]]
        elif item in vehicles:
            named = vehicles[item]
            out += _expand(named if isinstance(named, list) else [named], vehicles, lists)
        else:
            out.append(item)
    return out


def commands(pipeline: dict, out: str | None = None) -> list[tuple[str, str, list[str]]]:
    """(name, tool, argv after the launcher) of every stage, in order."""
    root = out or pipeline["out"]
    vehicles, lists, result = pipeline.get("vehicles", {}), {}, []
    for stage in pipeline["stage"]:
        argv: list[str] = []
        for flag, value in stage.get("args", {}).items():
            if value is True:
                argv.append(f"--{flag}")
            else:
                argv += [f"--{flag}", str(value).replace("{out}", root)]
        overrides: dict[str, object] = {}
        for name in stage.get("sets", []):
            overrides.update(pipeline["sets"][name])
        overrides.update(stage.get("set", {}))
        for field, value in overrides.items():
            flag = "--" + field.replace("_", "-")  # the commands' flags: --refine.transient-envs
            if isinstance(value, list):
                value = _expand(value, vehicles, lists)
                if field == "vehicle.focus":
                    lists[stage["name"]] = value
                argv += [flag, *value]
            else:
                argv += [flag, str(value)]
        result.append((stage["name"], stage["tool"], argv))
    return result


def launcher(template: str, tool: str) -> list[str]:
    """The stage's program: the pipeline's launcher with `python` as this interpreter."""
    words = shlex.split(template.replace("{tool}", tool))
    return [sys.executable if words[0] == "python" else words[0], *words[1:]]


def merge_logs(parts: Iterable[tuple[str, Path]], dest: str | Path) -> Path:
    """Write the CSV logs `parts` ((stage label, path) pairs, in order) as one CSV with the stage
    label in a first `stage` column; every part must have the same header. Values are copied
    as text, unchanged."""
    header, rows = None, []
    for label, path in parts:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            head = next(reader)
            if header is not None and head != header:
                raise ValueError(f"{path}: columns {head} differ from the first log's {header}")
            header = head
            rows += [[label, *row] for row in reader]
    if header is None:
        raise ValueError("no logs to merge")
    with open(dest, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["stage", *header])
        writer.writerows(rows)
    return Path(dest)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pipeline", default=str(HERE / "pipeline.toml"), help="the pipeline file")
    parser.add_argument("--out", help="output root (default: the pipeline's `out`)")
    parser.add_argument("--from", dest="start", metavar="STAGE",
                        help="start at this stage; the stages before it must have run into the same --out")
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    args = parser.parse_args(argv)

    pipeline = load(args.pipeline)
    stages = commands(pipeline, args.out)
    names = [name for name, _, _ in stages]
    if args.start is not None and args.start not in names:
        parser.error(f"--from {args.start}: the stages are {', '.join(names)}")
    first = names.index(args.start) if args.start else 0
    root = Path(args.out or pipeline["out"])
    for i, (name, tool, stage_argv) in enumerate(stages[first:], start=first + 1):
        command = launcher(pipeline["launcher"], tool) + stage_argv
        print(f"[{i}/{len(stages)}] {name}: {shlex.join(command)}", flush=True)
        if not args.dry_run and subprocess.run(command).returncode != 0:
            print(f"stage {name} failed; rerun from it with --from {name}", file=sys.stderr)
            return 1
    if args.dry_run:
        return 0
    logs = [(name.removeprefix("stage"), root / name / "refine.csv") for name, tool, _ in stages if tool == "refine"]
    print(f"stage logs: {merge_logs(logs, root / 'stage_logs.csv')}")
    print(f"policy: {pipeline['result'].replace('{out}', str(root))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
