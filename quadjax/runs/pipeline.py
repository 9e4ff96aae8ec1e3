"""Staged pipelines: a policy made by several commands in a row (DAgger, then refinement stages),
written as data and run by one command, `python -m quadjax.train --preset NAME`.

A preset NAME is a pipeline when `train/pipelines/NAME.toml` exists (`robust`: how
`policies/robust.npz` was made). The file's format:
- `result`: the file the pipeline hands on (the policy to fly), "{out}" standing for the run
  directory (in `args` too, and "{presets}" for the training presets' folder, so that a `train`
  stage can start from a preset's own config: `config = "{presets}/tracking.toml"`);
- `[sets.NAME]`: field overrides shared by stages, by dotted path (`"refine.lr" = "5e-5"` runs
  as `--refine.lr 5e-5`); a stage's `sets` lists the ones it takes, in order, and its own
  `set` comes after them (a field it names again takes the stage's value). Values are strings,
  as on a command line; an array is one word per item (a tuple field);
- `[vehicles]`: short names for vehicle labels (the scenario report's labels). In an array
  value each name of this table stands for its label(s), and "@STAGE" for that stage's whole
  `vehicle.focus` list;
- `[[stage]]`: `name`, `tool` (a `python -m quadjax` command: train, distill or refine), `args`
  (its flags before the overrides, in order; true: a flag without a value), `sets`, `set`.

Each stage runs as its own process, `python -m quadjax TOOL ...`, writing into the folder
its `--out` (or `--run-dir`) names, by convention RUN_DIR/STAGE. The run directory keeps a
copy of the pipeline file (`pipeline.toml`) and a log of the stages (`pipeline.csv`: name,
status, seconds, command). A run stopped at any point (a failed stage, an interrupt) goes on
from its first unfinished stage with `python -m quadjax.train --resume RUN_DIR`, with every
finished stage's files kept (a `train` stage resumes its own run; the others start over). At
the end the refinement stages' logs are gathered into `stage_logs.csv`, one row per logged
iteration with the stage in a first `stage` column.
"""

from __future__ import annotations

import csv
import shlex
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quadjax.agents.config import RENAMED_FIELDS, list_presets, preset_dir

__all__ = ["STAGE_TOOLS", "Stage", "pipeline_file", "is_pipeline", "load_pipeline", "stages", "run_pipeline",
           "run_stage", "merge_logs", "pipeline_presets", "result_path", "PIPELINE_COPY", "PIPELINE_LOG"]

STAGE_TOOLS = ("train", "distill", "refine")
"""The commands a stage may run (`python -m quadjax TOOL`)."""

_BAR_TOOLS = ("train", "refine")
"""The stage tools that draw a progress bar (`--no-progress` turns it off)."""

PIPELINE_COPY = "pipeline.toml"
"""The pipeline file's copy in a run directory: what `--resume` runs."""

PIPELINE_LOG = "pipeline.csv"
"""The stages' log in a run directory: one row per stage run (name, status, seconds, command)."""

_KEYS = {"result", "sets", "vehicles", "stage"}
_STAGE_KEYS = {"name", "tool", "args", "sets", "set"}


@dataclass(frozen=True)
class Stage:
    """One command of a pipeline: its name, the `python -m quadjax` tool, and the tool's argv."""

    name: str
    tool: str
    argv: tuple[str, ...]

    def command(self) -> list[str]:
        """The stage's process: this interpreter running `python -m quadjax TOOL ARGV`."""
        return [sys.executable, "-m", "quadjax", self.tool, *self.argv]

    def shell(self) -> str:
        """The stage's command as a user would type it: `python -m quadjax TOOL ARGV`."""
        return shlex.join(["python", "-m", "quadjax", self.tool, *self.argv])

    def out(self) -> Path | None:
        """The folder the stage writes: its `--out` (distill, refine) or `--run-dir` (train)."""
        for flag in ("--out", "--run-dir"):
            if flag in self.argv[:-1]:
                return Path(self.argv[self.argv.index(flag) + 1])
        return None

    def resumed(self) -> Stage:
        """The stage to run again after it stopped part way: a `train` stage whose run directory
        holds a run resumes it (`train` refuses to start over in an existing directory); the
        others start over, their files replaced."""
        out = self.out()
        if self.tool == "train" and out is not None and (out / "config.json").is_file():
            keep = tuple(a for a in self.argv if a == "--no-progress")
            return Stage(self.name, self.tool, ("--resume", str(out), *keep))
        return self


def pipeline_file(preset: str) -> Path | None:
    """`train/pipelines/PRESET.toml` when the preset is made by a pipeline, else None."""
    path = preset_dir() / "pipelines" / f"{preset}.toml"
    return path if path.is_file() else None


def is_pipeline(values: Mapping[str, Any]) -> bool:
    """Whether a parsed TOML file is a pipeline (it lists stages) rather than a training config."""
    return "stage" in values


def load_pipeline(path: str | Path) -> dict[str, Any]:
    """The pipeline file at `path`, checked: ValueError naming the first problem (an unknown key
    or tool, a stage without a name, a name given twice, a shared set that is not defined)."""
    path = Path(path)
    try:
        pipeline = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"pipeline {path}: {err}") from None
    where = f"pipeline {path}"
    unknown = sorted(set(pipeline) - _KEYS)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; a pipeline has {sorted(_KEYS)}")
    if not isinstance(pipeline.get("stage"), list) or not pipeline["stage"]:
        raise ValueError(f"{where}: no [[stage]] tables")
    if not isinstance(pipeline.get("result"), str):
        raise ValueError(f"{where}: `result` (the path of the policy it hands on, with {{out}}) is missing")
    names: list[str] = []
    for i, stage in enumerate(pipeline["stage"], start=1):
        name = stage.get("name")
        if not isinstance(name, str) or not name:
            raise ValueError(f"{where}: stage {i} has no name")
        if name in names:
            raise ValueError(f"{where}: two stages are named {name!r}")
        names.append(name)
        bad = sorted(set(stage) - _STAGE_KEYS)
        if bad:
            raise ValueError(f"{where}: stage {name}: unknown key(s) {bad}; a stage has {sorted(_STAGE_KEYS)}")
        if stage.get("tool") not in STAGE_TOOLS:
            raise ValueError(f"{where}: stage {name}: tool {stage.get('tool')!r} is not one of {STAGE_TOOLS}")
        _check_stage(pipeline, stage, f"{where}: stage {name}")
    for table, values in pipeline.get("sets", {}).items():
        _check_values(values, f"{where}: [sets.{table}]")
    try:
        stages(pipeline, "{out}")  # the short names and @STAGE references resolve
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None
    return pipeline


def _check_values(values: Any, where: str) -> None:
    """A table of overrides: dotted field -> a string, or an array of strings (a tuple field)."""
    if not isinstance(values, Mapping):
        raise ValueError(f"{where} must be a table of field = value")
    for field, value in values.items():
        items = value if isinstance(value, list) else [value]
        if not all(isinstance(v, str) for v in items):
            raise ValueError(f"{where}: {field} = {value!r}: write values as strings, as on a command line "
                             f"(\"5e-5\", an array of them for a tuple field)")


def _check_stage(pipeline: Mapping[str, Any], stage: Mapping[str, Any], where: str) -> None:
    """A stage's `args` (flag -> string, or true for a flag without a value), `sets` (names of
    [sets.NAME] tables) and `set` (overrides)."""
    args = stage.get("args", {})
    if not isinstance(args, Mapping) or not all(isinstance(v, str) or v is True for v in args.values()):
        raise ValueError(f"{where}: args must be a table of flag = \"value\" (or true for a flag without one)")
    sets = stage.get("sets", [])
    if not isinstance(sets, list) or not all(isinstance(n, str) for n in sets):
        raise ValueError(f"{where}: sets must be an array of [sets.NAME] names, got {sets!r}")
    missing = [n for n in sets if n not in pipeline.get("sets", {})]
    if missing:
        raise ValueError(f"{where}: no [sets.{missing[0]}] table")
    _check_values(stage.get("set", {}), f"{where}: set")


def _expand(items: list, vehicles: Mapping[str, Any], lists: Mapping[str, list[str]]) -> list[str]:
    """An array value with its short names ([vehicles]) and "@STAGE" references replaced."""
    out: list[str] = []
    for item in items:
        if item.startswith("@"):
            if item[1:] not in lists:
                raise ValueError(f"{item}: no stage before this one of that name sets vehicle.focus")
            out += lists[item[1:]]
        elif item in vehicles:
            named = vehicles[item]
            out += _expand(named if isinstance(named, list) else [named], vehicles, lists)
        else:
            out.append(item)
    return out


def stages(pipeline: Mapping[str, Any], out: str | Path, progress: bool = True) -> list[Stage]:
    """Every stage of `pipeline` (from `load_pipeline`) as the command it runs, in order, with
    "{out}" replaced by the run directory `out` (and `--no-progress` where a stage would draw a
    progress bar and `progress` is off)."""
    root = str(out)
    vehicles, lists, result = pipeline.get("vehicles", {}), {}, []
    for stage in pipeline["stage"]:
        argv: list[str] = []
        for flag, value in stage.get("args", {}).items():
            if value is True:
                argv.append(f"--{flag}")
            else:
                argv += [f"--{flag}", str(value).replace("{out}", root).replace("{presets}", str(preset_dir()))]
        overrides: dict[str, Any] = {}
        for name in stage.get("sets", []):
            overrides.update(pipeline["sets"][name])
        overrides.update(stage.get("set", {}))
        for field, value in overrides.items():
            if field in RENAMED_FIELDS:  # refused here, not hours later when the stage starts
                raise ValueError(f"stage {stage['name']}: {field} is now {RENAMED_FIELDS[field]}")
            flag = "--" + field.replace("_", "-")  # the commands' flags: --refine.transient-envs
            if isinstance(value, list):
                try:
                    value = _expand(value, vehicles, lists)
                except ValueError as err:
                    raise ValueError(f"stage {stage['name']}: {field}: {err}") from None
                if field == "vehicle.focus":
                    lists[stage["name"]] = value
                argv += [flag, *value]
            else:
                argv += [flag, str(value)]
        if not progress and stage["tool"] in _BAR_TOOLS:
            argv.append("--no-progress")
        result.append(Stage(stage["name"], stage["tool"], tuple(argv)))
    return result


def run_stage(stage: Stage, grace_s: float = 120.0) -> int:
    """Run one stage as its own process; its exit status. On an interrupt (Ctrl-C reaches the
    stage too) the stage is given `grace_s` to finish writing its files before it is killed."""
    process = subprocess.Popen(stage.command())
    try:
        return process.wait()
    except KeyboardInterrupt:
        try:
            process.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            process.kill()
        raise


def _logged(run_dir: Path) -> list[tuple[str, str]]:
    """(stage, status) of every row of the run directory's stage log, in order."""
    log = run_dir / PIPELINE_LOG
    if not log.is_file():
        return []
    with open(log, newline="") as f:
        return [(row["stage"], row["status"]) for row in csv.DictReader(f)]


def _log(run_dir: Path, stage: Stage, status: str, seconds: float) -> None:
    log = run_dir / PIPELINE_LOG
    new = not log.is_file()
    with open(log, "a", newline="") as f:
        writer = csv.writer(f)
        if new:
            writer.writerow(["stage", "status", "seconds", "command"])
        writer.writerow([stage.name, status, f"{seconds:.1f}", stage.shell()])


def _start(source: str | Path, run_dir: Path, progress: bool) -> None:
    """Check the pipeline file and its stages, then create the run directory with its copy."""
    pipeline = load_pipeline(source)
    stages(pipeline, run_dir, progress)
    if run_dir.exists() and any(run_dir.iterdir()):
        what = "a pipeline run; resume it with --resume" if (run_dir / PIPELINE_COPY).exists() else "other files"
        raise ValueError(f"{run_dir} already holds {what}: a pipeline starts in a new or empty directory")
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / PIPELINE_COPY).write_text(Path(source).read_text())


def run_pipeline(source: str | Path | None, run_dir: str | Path, *, resume: bool = False, progress: bool = True,
                 launch: Callable[[Stage], int] = run_stage, echo: Callable[[str], None] = print) -> Path:
    """Run the pipeline file `source` into the new (or empty) directory `run_dir`, stage by
    stage, and return the path of its result. With `resume`, `source` is ignored: the run
    directory's own copy runs, from its first stage not logged as done (every stage after that
    one runs again too: it starts from the files of the stages before it). `progress`: the
    stages' progress bars. A stage that fails stops the run (RuntimeError saying how to go on);
    the stages before it keep their files. `launch` runs one stage and returns its exit status."""
    run_dir = Path(run_dir)
    copy = run_dir / PIPELINE_COPY
    if resume:
        if not copy.is_file():
            raise ValueError(f"{run_dir} is not a pipeline run directory (no {PIPELINE_COPY})")
    else:
        _start(source, run_dir, progress)
    pipeline = load_pipeline(copy)
    todo = stages(pipeline, run_dir, progress)
    logged = _logged(run_dir)
    done = {name for name, status in logged if status == "done"}
    attempted = {name for name, _ in logged}
    first = next((i for i, stage in enumerate(todo) if stage.name not in done), len(todo))
    for i, stage in enumerate(todo):
        if i < first:
            echo(f"[{i + 1}/{len(todo)}] {stage.name}: done before, kept")
            continue
        run = stage.resumed() if i == first and stage.name in attempted else stage
        echo(f"[{i + 1}/{len(todo)}] {stage.name}: {run.shell()}")
        t0 = time.perf_counter()
        try:
            status = launch(run)
        except KeyboardInterrupt:
            _log(run_dir, run, "interrupted", time.perf_counter() - t0)
            raise
        _log(run_dir, run, "done" if status == 0 else f"failed ({status})", time.perf_counter() - t0)
        if status != 0:
            raise RuntimeError(f"stage {stage.name} failed (exit status {status}); the stages before it are kept: "
                               f"go on from it with `python -m quadjax.train --resume {run_dir}`, which runs "
                               f"{copy} (to change a stage, edit it there)")
    _gather_logs(todo, run_dir, echo)
    result = _result(pipeline, run_dir)
    if not result.is_file():
        raise RuntimeError(f"every stage ran but the pipeline's result {result} is missing")
    return result


def _gather_logs(todo: list[Stage], run_dir: Path, echo: Callable[[str], None]) -> None:
    """The refinement stages' logs as one file, stage_logs.csv; a failure to merge them is
    reported, not raised: every stage's own log stays where it is."""
    logs = [(s.name.removeprefix("stage"), s.out() / "refine.csv") for s in todo if s.tool == "refine" and s.out()]
    logs = [(label, path) for label, path in logs if path.is_file()]
    if not logs:
        return
    try:
        echo(f"stage logs: {merge_logs(logs, run_dir / 'stage_logs.csv')}")
    except (OSError, ValueError) as err:
        echo(f"warning: the stages' logs were not gathered into one file ({err}); each is in its stage's folder")


def merge_logs(parts: Iterable[tuple[str, Path]], dest: str | Path) -> Path:
    """Write the CSV logs `parts` ((stage label, path) pairs, in order) as one CSV with the stage
    label in a first `stage` column, then every column any part has, in the order they first
    appear (a stage without a column, for example a refinement without fresh-failure flights,
    leaves it empty). Values are copied as text, unchanged."""
    columns: list[str] = []
    rows: list[dict[str, str]] = []
    for label, path in parts:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            columns += [c for c in reader.fieldnames or [] if c not in columns]
            rows += [{"stage": label, **row} for row in reader]
    if not rows and not columns:
        raise ValueError("no logs to merge")
    with open(dest, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["stage", *columns], restval="")
        writer.writeheader()
        writer.writerows(rows)
    return Path(dest)


def result_path(run_dir: str | Path) -> Path | None:
    """The path of a pipeline run directory's result (its policy to fly, which may not exist
    yet); None for a directory that is not a pipeline run."""
    copy = Path(run_dir) / PIPELINE_COPY
    return _result(load_pipeline(copy), Path(run_dir)) if copy.is_file() else None


def _result(pipeline: Mapping[str, Any], run_dir: Path) -> Path:
    """The pipeline's `result` in the run directory `run_dir`."""
    return Path(pipeline["result"].replace("{out}", str(run_dir)))


def pipeline_presets() -> list[str]:
    """The presets made by a pipeline (those of `list_presets` with a train/pipelines/ file)."""
    return [name for name in list_presets() if pipeline_file(name) is not None]
