"""Pipeline presets (`quadjax.runs.pipeline`): the robust preset's thirty commands are valid
commands of their tools, and a pipeline runs its stages in order, stops at a failure or an
interrupt with the finished stages kept, and resumes from the first unfinished one."""

import csv
import importlib
import shutil
from pathlib import Path

import numpy as np
import pytest

from quadjax.agents.config import load_preset
from quadjax.agents.distill import DistillConfig
from quadjax.cli import train as train_cli
from quadjax.cli._tyro import parse_config, parse_options
from quadjax.policy.runtime import Policy
from quadjax.runs.loading import load_policy
from quadjax.runs.pipeline import (
    PIPELINE_LOG,
    Stage,
    load_pipeline,
    merge_logs,
    pipeline_file,
    pipeline_presets,
    run_pipeline,
    stages,
)

TINY = """
result = "{out}/second/refine_last_policy.npz"

[sets.shared]
"refine.lr" = "1e-4"
"refine.chunk" = "10"

[vehicles]
light = "mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5"
pair = ["light", "mass1"]

[[stage]]
name = "first"
tool = "distill"
args = { teacher = "baseline", preset = "robust", out = "{out}/first" }

[[stage]]
name = "second"
tool = "refine"
args = { policy = "{out}/first/distilled_policy.npz", preset = "robust", iterations = "20", out = "{out}/second" }
sets = ["shared"]
set = { "refine.lr" = "5e-5", "vehicle.focus" = ["pair", "light"] }
"""


def _log(run_dir: Path) -> list[tuple[str, str]]:
    with open(run_dir / PIPELINE_LOG, newline="") as f:
        return [(row["stage"], row["status"]) for row in csv.DictReader(f)]


@pytest.mark.parametrize("preset", ["robust", "tracking"])
def test_every_stage_of_a_pipeline_preset_is_a_valid_command_of_its_tool(tmp_path, preset):
    """Each command parses with its tool's own parsers (every flag a field of the task config or
    the tool's options, every value of its field's type, the config valid), each stage starts
    from a file a stage before it writes, and the last one writes the pipeline's result."""
    source = pipeline_file(preset)
    assert source is not None and source.parent.name == "pipelines"
    assert preset in pipeline_presets()
    todo = stages(load_pipeline(source), tmp_path)
    written: list[Path] = []
    for stage in todo:
        module = importlib.import_module(f"quadjax.cli.{stage.tool}")
        args, rest = module.build_parser().parse_known_args(list(stage.argv))
        assert stage.out() == tmp_path / stage.name
        if stage.tool == "train":
            assert train_cli.pipeline_source(args) is None, "a train stage trains; it does not run a pipeline"
            config = parse_config(train_cli.load_start(args), rest, module.PROG, "")
            assert config.refine.iterations == 0
            written += [stage.out() / "best_policy.npz", stage.out() / "policy.npz"]
        elif stage.tool == "distill":
            _, options = parse_options(load_preset(args.preset), rest, module.PROG, "", module.GROUPS,
                                       {"distill": DistillConfig()})
            assert options["distill"].iterations >= 1000
            written.append(stage.out() / "distilled_policy.npz")
        else:
            config = parse_config(load_preset(args.preset), rest, module.PROG, "", module.GROUPS)
            assert config.refine.horizon in (300, 1000) and args.iterations >= 30
            assert Path(args.policy) in written, f"{stage.name} starts from {args.policy}"
            written += [stage.out() / "refined_policy.npz", stage.out() / "refine_last_policy.npz"]
    assert Path(load_pipeline(source)["result"].replace("{out}", str(tmp_path))) in written[-2:]


def test_the_pipeline_presets_are_the_measured_commands(tmp_path):
    """robust: the thirty commands that made robust.npz; tracking: the SAC and refinement of
    experiments/tracking/pipeline_run, with the tracking preset's SAC recipe."""
    robust = stages(load_pipeline(pipeline_file("robust")), tmp_path)
    assert [s.name for s in robust] == ["distill", *(f"stage{i}" for i in range(1, 30))]
    assert robust[0].argv[:2] == ("--teacher", "baseline")
    sac, refine = stages(load_pipeline(pipeline_file("tracking")), tmp_path)
    args, rest = train_cli.build_parser().parse_known_args(list(sac.argv))
    config = parse_config(train_cli.load_start(args), rest, train_cli.PROG, "")
    assert config.task.trajectories == ("hover", "random", "random", "random")  # tracking_sac.npz's task
    assert config.eval.trajectory == "random" and config.run.total_steps == 52000
    assert config.sac == load_preset("tracking").sac and config.run.name == "tracking"
    assert config.sac.critic_layer_norm and config.sac.n_step == 3 and config.sac.init_alpha == 0.005
    assert refine.tool == "refine" and refine.argv[refine.argv.index("--iterations") + 1] == "800"


def test_a_pipeline_expands_its_sets_and_vehicle_names_in_order(tmp_path):
    source = tmp_path / "tiny.toml"
    source.write_text(TINY)
    first, second = stages(load_pipeline(source), tmp_path / "run", progress=False)
    assert first.argv == ("--teacher", "baseline", "--preset", "robust", "--out", str(tmp_path / "run/first"))
    light = "mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5"
    assert second.argv == ("--policy", str(tmp_path / "run/first/distilled_policy.npz"), "--preset", "robust",
                           "--iterations", "20", "--out", str(tmp_path / "run/second"),
                           "--refine.lr", "5e-5", "--refine.chunk", "10", "--vehicle.focus", light, "mass1", light,
                           "--no-progress")
    assert second.shell().startswith("python -m quadjax refine --policy ")


def test_a_pipeline_stops_at_a_failed_or_interrupted_stage_and_resumes_from_it(tmp_path):
    """The finished stages' files and log rows are kept; `--resume` (resume=True) runs the run
    directory's own copy of the file from the first stage not logged as done."""
    source, run_dir = tmp_path / "tiny.toml", tmp_path / "run"
    source.write_text(TINY)
    ran: list[str] = []

    def launch(outcome):
        def run(stage):
            ran.append(stage.name)
            result = outcome(stage)
            if result == 0:
                out = Path(stage.argv[stage.argv.index("--out") + 1])
                out.mkdir(parents=True, exist_ok=True)
                name = "distilled_policy.npz" if stage.tool == "distill" else "refine_last_policy.npz"
                (out / name).write_text("x")
                if stage.tool == "refine":
                    (out / "refine.csv").write_text("iteration,loss\n0,1.5\n10,1.25\n")
            return result
        return run

    with pytest.raises(RuntimeError, match="stage second failed .* --resume"):
        run_pipeline(source, run_dir, launch=launch(lambda s: 3 if s.name == "second" else 0), echo=lambda _: None)
    assert ran == ["first", "second"] and _log(run_dir) == [("first", "done"), ("second", "failed (3)")]
    assert (run_dir / "first" / "distilled_policy.npz").exists() and (run_dir / "pipeline.toml").read_text() == TINY

    def interrupt(stage):
        raise KeyboardInterrupt

    source.write_text("this file is not read on a resume")
    with pytest.raises(KeyboardInterrupt):
        run_pipeline(None, run_dir, resume=True, launch=launch(interrupt), echo=lambda _: None)
    assert _log(run_dir)[-1] == ("second", "interrupted")

    ran.clear()
    result = run_pipeline(None, run_dir, resume=True, launch=launch(lambda s: 0), echo=lambda _: None)
    assert ran == ["second"] and result == run_dir / "second" / "refine_last_policy.npz"
    assert _log(run_dir)[-1] == ("second", "done")
    with open(run_dir / "stage_logs.csv", newline="") as f:
        assert list(csv.reader(f)) == [["stage", "iteration", "loss"], ["second", "0", "1.5"], ["second", "10", "1.25"]]
    source.write_text(TINY)
    with pytest.raises(ValueError, match="already holds a pipeline run"):
        run_pipeline(source, run_dir, launch=launch(lambda s: 0))


@pytest.mark.parametrize("bad, named", [
    ('result = "{out}/x.npz"\n[[stage]]\nname = "a"\ntool = "trian"\n', "tool 'trian' is not one of"),
    ('result = "{out}/x.npz"\n[[stage]]\nname = "a"\ntool = "refine"\nsets = ["nope"]\n', r"no \[sets.nope\]"),
    ('[[stage]]\nname = "a"\ntool = "refine"\n', "`result`"),
    ('result = "x"\nstages = 3\n[[stage]]\nname = "a"\ntool = "refine"\n', r"unknown key\(s\) \['stages'\]"),
    ('result = "x"\n[[stage]]\nname = "a"\ntool = "refine"\n[[stage]]\nname = "a"\ntool = "refine"\n', "two stages"),
    ('result = "x"\n[[stage]]\nname = "a"\ntool = "refine"\nset = { "vehicle.corner_high" = [0.2, 0.8] }\n',
     r"stage a: set: vehicle.corner_high = \[0.2, 0.8\]: write values as strings"),
    ('result = "x"\n[[stage]]\nname = "a"\ntool = "refine"\nsets = "common"\n', "sets must be an array"),
    ('result = "x"\n[[stage]]\nname = "a"\ntool = "refine"\nargs = { iterations = 3 }\n', "args must be a table"),
    ('result = "x"\n[[stage]]\nname = "a"\ntool = "refine"\nset = { "vehicle.focus" = ["@b"] }\n',
     "stage a: vehicle.focus: @b: no stage before this one"),
    ('result = "x"\n[sets.common]\n"eval.envs" = "8"\n[[stage]]\nname = "a"\ntool = "refine"\nsets = ["common"]\n',
     r"stage a: eval\.envs is now eval\.seeds"),
])
def test_a_bad_pipeline_file_is_an_error_that_names_the_problem(tmp_path, capsys, bad, named):
    path = tmp_path / "bad.toml"
    path.write_text(bad)
    with pytest.raises(ValueError, match=named):
        load_pipeline(path)
    # the training command takes a file with stages as a pipeline, and refuses it, writing nothing
    assert train_cli.main(["--config", str(path), "--run-dir", str(tmp_path / "run")]) == 2
    assert "error: pipeline " in capsys.readouterr().err and not (tmp_path / "run").exists()


def test_the_train_command_runs_a_pipeline_preset_and_refuses_overrides(tmp_path, capsys):
    assert train_cli.main(["--preset", "robust", "--run-dir", str(tmp_path / "r"), "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 30 and lines[0].startswith("distill: python -m quadjax distill --teacher baseline")
    assert f"--out {tmp_path / 'r' / 'stage29'}" in lines[-1]
    assert train_cli.main(["--preset", "robust", "--run.seed", "1"]) == 2
    assert "takes no field overrides (--run.seed 1)" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    # a training preset is not a pipeline: --dry-run prints its resolved config
    assert train_cli.main(["--preset", "quick", "--run.seed", "4", "--dry-run"]) == 0
    assert '"seed": 4' in capsys.readouterr().out


def test_the_stage_logs_merge_on_the_union_of_their_columns(tmp_path):
    """A refinement without fresh-failure flights logs no transient column: the merged file
    leaves that stage's cells empty."""
    (tmp_path / "a.csv").write_text("iteration,loss,transient_squared_error\n0,1.5,0.25\n")
    (tmp_path / "b.csv").write_text("iteration,loss\n0,1.0\n10,0.5\n")
    merge_logs([("1", tmp_path / "a.csv"), ("2", tmp_path / "b.csv")], tmp_path / "all.csv")
    with open(tmp_path / "all.csv", newline="") as f:
        assert list(csv.reader(f)) == [["stage", "iteration", "loss", "transient_squared_error"],
                                       ["1", "0", "1.5", "0.25"], ["2", "0", "1.0", ""], ["2", "10", "0.5", ""]]


def test_a_pipeline_starts_only_in_a_new_or_empty_directory(tmp_path):
    source, busy = tmp_path / "tiny.toml", tmp_path / "busy"
    source.write_text(TINY)
    busy.mkdir()
    (busy / "config.json").write_text("{}")  # a training run's directory, say
    with pytest.raises(ValueError, match="already holds other files"):
        run_pipeline(source, busy, launch=lambda stage: 0)
    assert sorted(p.name for p in busy.iterdir()) == ["config.json"]


def test_a_train_stage_that_stopped_part_way_resumes_its_own_run(tmp_path):
    stage = Stage("sac", "train", ("--preset", "quick", "--run-dir", str(tmp_path / "sac"), "--no-progress"))
    assert stage.out() == tmp_path / "sac" and stage.resumed() == stage  # nothing there yet: it starts
    (tmp_path / "sac").mkdir()
    (tmp_path / "sac" / "config.json").write_text("{}")
    assert stage.resumed().argv == ("--resume", str(tmp_path / "sac"), "--no-progress")
    refine = Stage("r", "refine", ("--policy", "p.npz", "--out", str(tmp_path / "sac")))
    assert refine.resumed() == refine  # a refinement starts over


def test_the_train_command_resumes_a_pipeline_run_and_reports_a_failed_stage(tmp_path, capsys):
    """`--resume` of a pipeline run directory goes on with its stages: here all are done, so it
    runs none and prints the result; a stage that fails ends the command with status 1."""
    source, run_dir = tmp_path / "tiny.toml", tmp_path / "run"
    source.write_text(TINY)

    def finish(stage):
        out = stage.out()
        out.mkdir(parents=True, exist_ok=True)
        (out / ("distilled_policy.npz" if stage.tool == "distill" else "refine_last_policy.npz")).write_text("x")
        return 0

    run_pipeline(source, run_dir, launch=finish, echo=lambda _: None)
    assert train_cli.main(["--resume", str(run_dir)]) == 0
    out = capsys.readouterr().out
    assert "[2/2] second: done before, kept" in out and f"policy to fly: {run_dir / 'second'}" in out
    # a real stage that fails: the refinement of a policy file that is not there
    broken = tmp_path / "broken.toml"
    broken.write_text('result = "{out}/second/refine_last_policy.npz"\n[[stage]]\nname = "second"\ntool = "refine"\n'
                      'args = { policy = "{out}/missing.npz", preset = "robust", out = "{out}/second" }\n')
    assert train_cli.main(["--config", str(broken), "--run-dir", str(tmp_path / "b"), "--no-progress"]) == 1
    assert "stage second failed (exit status 2)" in capsys.readouterr().err
    assert _log(tmp_path / "b") == [("second", "failed (2)")]


def test_a_pipeline_run_directory_loads_as_its_result(tmp_path):
    """`load_policy(RUN_DIR)` (what `python -m quadjax.eval --policy RUN_DIR` reads) of a pipeline
    run is its result; before the result exists, the error says so and how to go on."""
    source, run_dir = tmp_path / "tiny.toml", tmp_path / "run"
    source.write_text(TINY)
    shipped = Path(__file__).resolve().parents[1] / "policies" / "paper_hover.npz"

    def finish(stage):
        stage.out().mkdir(parents=True, exist_ok=True)
        if stage.tool == "refine":
            shutil.copy(shipped, stage.out() / "refine_last_policy.npz")
        return 0

    with pytest.raises(RuntimeError):  # the refinement fails before it writes its result
        run_pipeline(source, run_dir, launch=lambda s: finish(s) if s.tool == "distill" else 5, echo=lambda _: None)
    with pytest.raises(ValueError, match="pipeline run whose result .* is not there yet .* --resume"):
        load_policy(run_dir)
    run_pipeline(None, run_dir, resume=True, launch=finish, echo=lambda _: None)
    policy, source_name = load_policy(run_dir)
    assert source_name == str(run_dir / "second" / "refine_last_policy.npz")
    np.testing.assert_array_equal(policy.weights[0], Policy.load(shipped).weights[0])
