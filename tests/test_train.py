"""Trainer: config errors, resume after SIGKILL, NaN stop, warm start, populations, CLI (several
devices and processes: test_distributed.py)."""

import csv
import dataclasses
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest
import tqdm.auto
import tqdm.std

from quadjax.agents.config import TrainConfig, list_presets, load_preset
from quadjax.agents.sac.trainer import SACSettings, _built_trainer, make_trainer, program_config
from quadjax.cli.train import main
from quadjax.policy.runtime import Policy
from quadjax.runs import training
from quadjax.runs.background import BackgroundWriter, host_snapshot
from quadjax.runs.checkpoint import CheckpointError, load_checkpoint, save_checkpoint, warm_start
from quadjax.runs.distributed import to_devices
from quadjax.runs.training import TrainingDiverged, progress_bar_class, refine_run, train

TINY = {"sac.num_envs": 8, "sac.buffer_size": 8 * 100, "run.chunk_steps": 20, "sac.updates_per_step": 2,
        "sac.batch_size": 16, "sac.learning_starts": 10, "run.total_steps": 80, "run.checkpoint_every": 1,
        "eval.every": 2, "eval.seeds": 2, "sac.actor_hidden": (16, 16), "sac.critic_hidden": (16, 16, 16),
        "task.episode_length": 30, "run.tensorboard": False, "eval.duration": 6.0, "refine.iterations": 0,
        "run.num_seeds": 1, "run.cpu_devices": 1}  # one seed on one device (the preset trains two, a core each)


def cli_args(overrides: dict) -> list[str]:
    """Dotted overrides as the training command's flags (`--sac.num-envs 8`, `--run.no-tensorboard`)."""
    args = []
    for key, value in overrides.items():
        group, name = key.split(".")
        flag = f"--{group}.{name.replace('_', '-')}"
        if isinstance(value, bool):
            args.append(flag if value else f"--{group}.no-{name.replace('_', '-')}")
        elif isinstance(value, tuple):
            args += [flag, *map(str, value)]
        else:
            args += [flag, str(value)]
    return args


TINY_ARGS = cli_args(TINY)
REWARD_COLUMNS = ["reward_distance", "reward_smoothness", "reward_crash"]
"""The reward's terms in metrics.csv: each one's mean per step of the chunk."""
DETERMINISTIC_COLUMNS = ["chunk", "env_steps", "updates", "episode_return", "crashes", "alpha", "q_loss",
                         "actor_loss", "eval_return", "step_reward", *REWARD_COLUMNS]


def tiny_config(**changes) -> TrainConfig:
    """The tiny run with dotted overrides (`tiny_config(**{"sac.actor_average": 0.9})`)."""
    return load_preset("paper_hover").with_overrides({**TINY, **changes})


def rows(run_dir: Path) -> list[dict]:
    with (run_dir / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


def test_presets_load_and_validate():
    assert {"paper_hover", "tracking"} <= set(list_presets())
    for name in list_presets():
        load_preset(name).validate()


@pytest.mark.parametrize("changes, field", [
    ({"sac.num_envs": 0}, "sac.num_envs"),
    ({"sac.buffer_size": 1000, "sac.num_envs": 256}, "sac.buffer_size"),
    ({"sac.gamma": 1.0}, "sac.gamma"),
    ({"vehicle.preset": "heavy"}, "vehicle.preset"),
    ({"task.failed_rotors": (5,)}, "task.failed_rotors"),
    ({"task.trajectories": ("loop",)}, "trajectory"),
    ({"task.crash_penalty_steps": 50}, "task.crash_penalty_steps"),
    ({"sac.gamma": 0.995}, "task.crash_penalty_steps"),
])
def test_invalid_config_fails_before_compiling(changes, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        tiny_config(**changes).validate()


@pytest.mark.parametrize("path, value, message", [
    ("run.total_steps", 0, "run.total_steps must be an integer >= 1, got 0"),
    ("run.tensorboard", "yes", "run.tensorboard must be true or false"),
    ("vehicle.corner_fraction", 0.5, "vehicle.corner_fraction needs vehicle.randomize = true"),
    ("sac.num_envs", 0, "sac.num_envs must be an integer >= 1, got 0"),
    ("sac.tau", 0.0, "sac.tau must be in (0, 1]"),
    ("refine.envs", 0, "refine.envs must be an integer >= 1, got 0"),
    ("refine.lr", -1.0, "refine.lr must be finite and > 0"),
    ("eval.trajectory", "loop", "eval.trajectory must be one of"),
    ("eval.duration", 4.0, "eval.duration must be > 5 (s)"),
    ("eval.confirm", -1, "eval.confirm must be an integer >= 0, got -1"),
    ("run.population_split", "seeds", "run.population_split must be one of ('envs', 'members')"),
    ("task.episode_length", None, "task.episode_length must be an integer >= 1 for training"),
])
def test_each_sub_config_names_its_field(path, value, message):
    group, name = path.split(".")
    sub = getattr(TrainConfig(), group)
    with pytest.raises(ValueError) as err:
        bad = TrainConfig().replace(**{path: value})
        getattr(bad, group).validate() if group != "task" else bad.validate()
    assert message in str(err.value)
    assert getattr(TrainConfig(), group) == sub  # the defaults are untouched (frozen)


def test_a_population_split_by_members_needs_whole_members_per_device():
    pair = tiny_config(**{"run.num_seeds": 3, "run.population_split": "members", "sac.num_envs": 9,
                          "sac.buffer_size": 9 * 100})
    with pytest.raises(ValueError, match="run.num_seeds must be a multiple of the 2 devices"):
        pair.validate(num_devices=2)
    pair.validate(num_devices=3)  # whole members per device: their envs are not split
    with pytest.raises(ValueError, match="sac.num_envs must be divisible by the 2 devices"):
        pair.replace(**{"run.population_split": "envs"}).validate(num_devices=2)


def test_a_population_split_by_members_trains_in_one_process(monkeypatch, capsys):
    pair = tiny_config(**{"run.num_seeds": 2, "run.population_split": "members"})
    with pytest.raises(ValueError, match="run.population_split = 'members' trains in one process"):
        pair.validate(num_processes=2)
    # The command says so before it connects to the other processes (nothing listens at this address).
    assert main(["--num-processes", "2", "--process-id", "0", "--coordinator", "127.0.0.1:9", "--dry-run"]) == 2
    assert "trains in one process; with several processes train one seed" in capsys.readouterr().err
    assert main(["--num-processes", "2", "--process-id", "0", "--coordinator", "127.0.0.1:9", "--run.num-seeds", "1",
                 "--run.cpu-devices", "1", "--dry-run"]) == 0
    monkeypatch.setattr(jax, "process_count", lambda: 2)
    with pytest.raises(ValueError, match="run.population_split = 'members' trains in one process"):
        make_trainer(pair)


def test_task_is_the_env_config_with_the_training_defaults():
    from quadjax.task.env import EnvConfig

    config = TrainConfig()
    assert isinstance(config.task, EnvConfig) and config.task.tilt_deg == (0.0, 8.0)
    assert config.task.crash_penalty_steps == 100  # = ceil(1 / (1 - sac.gamma)), the old default
    reward = config.replace(**{"task.reward_distance_weight": 5.0, "task.reward_smoothness_divisor": 20.0,
                               "task.crash_distance": 2.0}).validate()
    assert (reward.task.reward_distance_weight, reward.task.reward_smoothness_divisor,
            reward.task.crash_distance) == (5.0, 20.0, 2.0)
    with pytest.raises(ValueError, match="task.wind_range must satisfy"):
        config.replace(**{"task.wind_range": (3.0, 1.0)})
    with pytest.raises(ValueError, match="unknown TrainConfig field 'num_envs'; it is now 'sac.num_envs'"):
        config.replace(num_envs=8)


def test_old_flat_config_json_reads_into_the_same_nested_config(tmp_path):
    """A run made before the split wrote a flat config.json; it reads (resume, load_policy) as the
    nested config of the same run, crash_penalty_steps None meaning ceil(1 / (1 - gamma))."""
    import json

    root = Path(__file__).resolve().parents[1]
    flat = json.loads((root / "experiments" / "tracking" / "tracking.config.json").read_text())
    assert flat["crash_penalty_steps"] is None and "num_envs" in flat
    config = TrainConfig.load(root / "experiments" / "tracking" / "tracking.config.json")
    assert config.task.crash_penalty_steps == 100
    from quadjax.task.env import EnvConfig

    # the env that the old flat config's env_config() built
    assert config.task == EnvConfig(**{k: tuple(flat[k]) if isinstance(flat[k], list) else flat[k] for k in
                                       ("failed_rotors", "trajectories", "wind_range", "episode_length", "tilt_deg",
                                        "body_rate_max", "velocity_max", "reward_distance_scale")},
                                    crash_penalty_steps=100)
    # every old flat field lands on its dotted path
    from quadjax.agents.config import LEGACY_FIELDS

    for old, path in LEGACY_FIELDS.items():
        if old in flat and old != "crash_penalty_steps":
            group, name = path.split(".")
            got = getattr(getattr(config, group), name)
            assert got == (tuple(flat[old]) if isinstance(flat[old], list) else flat[old]), old
    (tmp_path / "bad.json").write_text(json.dumps({**flat, "learning_rate": 1.0}))
    with pytest.raises(ValueError, match="unknown field.*learning_rate"):
        TrainConfig.load(tmp_path / "bad.json")
    (tmp_path / "nested.json").write_text(json.dumps({"sac": {"learning_rate": 1.0}}))
    with pytest.raises(ValueError, match="unknown TrainConfig field 'sac.learning_rate'"):
        TrainConfig.load(tmp_path / "nested.json")
    # a nested config with a group it does not know is not taken for a flat one
    for values in ({"sac": {}, "bogus": 1}, {"bogus": {"num_envs": 8}}):
        (tmp_path / "group.json").write_text(json.dumps(values))
        with pytest.raises(ValueError, match=r"unknown group\(s\) \['bogus'\]; a config is nested by concern"):
            TrainConfig.load(tmp_path / "group.json")
    (tmp_path / "mixed.json").write_text(json.dumps({"sac": {}, "num_envs": 8}))
    with pytest.raises(ValueError, match=r"old flat names among the groups: \{'num_envs': 'sac.num_envs'\}"):
        TrainConfig.load(tmp_path / "mixed.json")



def test_renamed_fields_read_by_their_old_names_and_point_overrides_to_the_new(tmp_path, capsys):
    """eval.envs / eval.seconds became eval.seeds / eval.duration (quadjax.eval's names): a saved
    config.json or preset file with the old names reads as the same config; an override or a
    command-line flag by an old name is refused with the new name; both names at once are refused."""
    import json

    from quadjax.agents.config import RENAMED_FIELDS
    from quadjax.cli._tyro import refuse_renamed

    assert RENAMED_FIELDS == {"eval.envs": "eval.seeds", "eval.seconds": "eval.duration"}
    config = load_preset("quick").replace(**{"eval.seeds": 8, "eval.duration": 12.0})
    old = config.to_dict()
    old["eval"]["envs"], old["eval"]["seconds"] = old["eval"].pop("seeds"), old["eval"].pop("duration")
    (tmp_path / "config.json").write_text(json.dumps(old))
    assert TrainConfig.load(tmp_path / "config.json") == config
    (tmp_path / "old.toml").write_text("[eval]\nenvs = 8\nseconds = 12.0\n")
    assert main(["--config", str(tmp_path / "old.toml"), "--dry-run"]) == 0
    shown = json.loads(capsys.readouterr().out)["eval"]
    assert (shown["seeds"], shown["duration"]) == (8, 12.0) and "envs" not in shown
    (tmp_path / "both.json").write_text(json.dumps({"eval": {"envs": 8, "seeds": 8}}))
    with pytest.raises(ValueError, match=r"eval\.seeds is given twice \(once by its old name\)"):
        TrainConfig.load(tmp_path / "both.json")
    with pytest.raises(ValueError, match=r"unknown TrainConfig field 'eval\.envs'; it is now 'eval\.seeds'"):
        config.replace(**{"eval.envs": 8})
    for flag, new in (("--eval.envs", "--eval.seeds"), ("--eval.seconds=12", "--eval.duration")):
        with pytest.raises(ValueError, match=rf"^{flag.split('=')[0]} is now {new}$"):
            refuse_renamed(["--run.seed", "1", flag])
    assert main(["--eval.envs", "8", "--dry-run"]) == 2
    assert "error: --eval.envs is now --eval.seeds" in capsys.readouterr().err


def test_saved_config_round_trips_through_the_cli(tmp_path, monkeypatch):
    import quadjax.cli.train as cli

    config = tiny_config(**{"run.seed": 5, "task.failed_rotors": (1, 3), "vehicle.randomize": True,
                            "vehicle.corner_fraction": 0.5, "vehicle.corner_high": (0.0, 1.0, 0.5, 0.5, 0.5, 0.5)})
    config.save(tmp_path / "config.json")
    assert TrainConfig.load(tmp_path / "config.json") == config
    got = {}
    monkeypatch.setattr(cli, "train", lambda config, run_dir, progress: got.update(config=config) or tmp_path)
    assert main(["--config", str(tmp_path / "config.json"), "--no-progress"]) == 0
    assert got["config"] == config
    assert main(["--config", str(tmp_path / "config.json"), "--sac.num-envs", "16", "--run.no-policy-snapshots",
                 "--task.failed-rotors", "2", "4", "--sac.grad-clip", "1.5"]) == 0
    assert got["config"] == config.replace(**{"sac.num_envs": 16, "run.policy_snapshots": False,
                                              "task.failed_rotors": (2, 4), "sac.grad_clip": 1.5})


def test_the_command_checks_its_policy_on_other_starts(tmp_path):
    """The command's last word on a hover run: the SPEC hover check of the policy to fly (here the
    shipped paper_hover policy as a run's best), written to hover_check.json; none for a run
    evaluated on other goals, or before there is a policy."""
    from quadjax.cli.train import held_out_check

    run = tmp_path / "run"
    run.mkdir()
    assert held_out_check(run) is None  # no config.json, no policy
    tiny_config().save(run / "config.json")
    assert held_out_check(run) is None  # no policy yet
    (run / "best_policy.npz").write_bytes(Path("policies/paper_hover.npz").read_bytes())
    line = held_out_check(run, seeds=2, duration_s=6.0)
    record = json.loads((run / "hover_check.json").read_text())
    assert record["policy"] == "best_policy.npz" and record["seeds"] == 2 and record["crashes"] == 0
    assert record["passed"] == (record["rmse_worst"] <= 0.1) and record["threshold"] == 0.1
    assert line.startswith("hover check of best_policy.npz (2 SPEC starts, 6 s") and "passes" in line
    tiny_config(**{"eval.trajectory": "circle_xy"}).save(run / "config.json")
    assert held_out_check(run) is None


def test_the_command_says_which_refinement_iterate_the_refined_policy_is(tmp_path):
    """A refined_policy.npz may hold the refinement's starting policy (it passed the first evaluation):
    the command's closing lines say so rather than call it refined without a word."""
    from quadjax.cli.train import refined_note

    assert refined_note(Path("policies/paper_hover.npz")) == " (iteration 1400)"
    arrays = dict(np.load("policies/paper_hover.npz"))
    arrays["meta_refine_iterations"] = np.asarray(0)
    np.savez(tmp_path / "refined_policy.npz", **arrays)
    assert refined_note(tmp_path / "refined_policy.npz").startswith(" (iteration 0: the policy the refinement started")
    (tmp_path / "bad.npz").write_bytes(b"not a policy")
    assert refined_note(tmp_path / "bad.npz") == ""


def test_cli_reports_unknown_preset_and_bad_values(tmp_path, capsys):
    assert main(["--preset", "nope"]) == 2
    assert "unknown preset 'nope'" in capsys.readouterr().err
    (tmp_path / "mine.toml").write_text('[sac]\nnum_envs = "many"\n')
    with warnings.catch_warnings(record=True) as caught:  # the error names the field; no tyro warning before it
        warnings.simplefilter("always")
        assert main(["--config", str(tmp_path / "mine.toml"), "--dry-run"]) == 2
        assert main(["--config", str(tmp_path / "mine.toml"), "--sac.num-envs", "8", "--dry-run"]) == 0
    assert not [w for w in caught if "tyro" in w.filename], [str(w.message) for w in caught]
    assert "error: sac.num_envs must be an integer >= 1, got 'many'" in capsys.readouterr().err
    # a file is checked with the command line's overrides on it: they may mend a rule across its fields
    (tmp_path / "long.toml").write_text("[sac]\ngamma = 0.999\n")
    assert main(["--config", str(tmp_path / "long.toml"), "--dry-run"]) == 2
    assert "task.crash_penalty_steps must be >= " in capsys.readouterr().err
    assert main(["--config", str(tmp_path / "long.toml"), "--task.crash-penalty-steps", "1000", "--dry-run"]) == 0
    assert main(["--sac.num-envs", "0"]) == 2
    assert "error: sac.num_envs must be an integer >= 1, got 0" in capsys.readouterr().err
    for args, message in ((["--sac.num-envs", "many"], "--sac.num-envs"),
                          (["--task.tilt-deg", "5"], "--task.tilt-deg"),
                          (["--sac.learning-rate", "1"], "--sac.learning-rate")):
        with pytest.raises(SystemExit) as exit_info:
            main(args)
        assert exit_info.value.code == 2 and message in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown TrainConfig field"):
        tiny_config(**{"sac.learning_rate": 1.0})
    with pytest.raises(ValueError, match=r"task\.tilt_deg must be a .low, high. pair"):
        tiny_config(**{"task.tilt_deg": (5.0,)}).validate()


def test_cli_reports_a_bad_warm_start_or_resume(tmp_path, capsys):
    assert main(["--run.init-from", str(tmp_path / "nowhere"), *TINY_ARGS]) == 2
    assert "no checkpoint at" in capsys.readouterr().err
    # a dry run makes the checks the run would make before it starts: the warm start's file, the devices
    assert main(["--run.init-from", str(tmp_path / "nowhere"), "--run.num-seeds", "1", "--dry-run"]) == 2
    assert f"run.init_from: no checkpoint at {tmp_path / 'nowhere'}" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()  # a directory that is no training run (a pipeline run's top, say)
    assert main(["--run.init-from", str(tmp_path / "empty"), "--run.num-seeds", "1", "--dry-run"]) == 2
    assert "holds neither best_networks.msgpack nor checkpoint.msgpack" in capsys.readouterr().err
    assert main(["--run.num-seeds", "3", "--run.cpu-devices", "2", "--dry-run"]) == 2
    assert "run.num_seeds must be a multiple of the 2 devices" in capsys.readouterr().err
    assert main(["--run.num-seeds", "4", "--run.cpu-devices", "2", "--dry-run"]) == 0
    run = tmp_path / "run"
    run.mkdir()
    tiny_config().save(run / "config.json")
    (run / "checkpoint.msgpack").write_bytes(np.random.default_rng(0).bytes(256))
    assert main(["--resume", str(run), "--no-progress"]) == 2
    assert "is corrupt or does not match" in capsys.readouterr().err
    assert main(["--resume", str(run), "--sac.num-envs", "16"]) == 2
    assert "--resume continues the run on its saved config" in capsys.readouterr().err
    assert main(["--resume", str(tmp_path / "nowhere")]) == 2
    assert "not a quadjax run directory" in capsys.readouterr().err


def _help(capsys, args: list[str]) -> str:
    """The help text of `main(args)`, its box drawing and line breaks removed."""
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 0
    return " ".join(capsys.readouterr().out.translate({ord(c): " " for c in "│╭╮╰╯─"}).split())


def test_help_shows_the_default_presets_values(capsys):
    text = _help(capsys, ["--help"])
    assert text.startswith("usage: python -m quadjax.train")
    # each field with its type, its docstring and the chosen preset's value (the class default is 27000)
    assert "--run.total-steps INT Vectorised env steps in the run" in text
    assert "(default: 40000)" in text.split("--run.total-steps")[1].split("--run.chunk-steps")[0]
    assert "--sac.grad-clip {None}|FLOAT" in text and "--run.tensorboard, --run.no-tensorboard" in text
    assert "--task.failed-rotors [INT [INT ...]]" in text and "--preset PRESET" in text
    # the tracking task's own config (the tracking preset is a pipeline, whose --help lists its stages)
    tracking = _help(capsys, ["--config", str(Path(__file__).resolve().parents[1] / "train" / "tracking.toml"),
                              "--help"])
    assert "(default: 60000)" in tracking.split("--run.total-steps")[1].split("--run.chunk-steps")[0]
    assert "(default: hover random curve curve)" in tracking
    # mujoco.mjx's notice that the optional Warp backend is missing must not open the output
    out = subprocess.run([sys.executable, "-m", "quadjax.cli.train", "--help"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and out.stdout.startswith("usage: python -m quadjax.train"), out.stdout[:200]


def test_resume_after_sigkill_equals_uninterrupted_run(tmp_path, monkeypatch):
    """Kill a CLI run with SIGKILL after its second chunk, resume it, and get
    exactly the run that was never interrupted (same seed, same config). The resume only
    traces `init` (its shapes, through `jax.eval_shape`): it never runs it."""
    whole = train(tiny_config(), run_dir=tmp_path / "whole", progress=False)

    killed = tmp_path / "killed"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "quadjax.cli.train", "--no-progress", "--no-check", "--run-dir",
                             str(killed), *TINY_ARGS], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 240
        while time.time() < deadline and proc.poll() is None:
            if (killed / "metrics.csv").exists() and len(rows(killed)) >= 2:
                break
            time.sleep(0.01)
        assert proc.poll() is None, f"the run ended before it could be killed: {proc.stderr.read().decode()}"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    done_before = len(rows(killed))
    assert 2 <= done_before < 4

    ran = []

    def guarded_trainer(config, *args, **kwargs):
        """The trainer, whose `init` reports each time it runs (a host callback runs only when the
        program does, not when its shapes are traced); with `init`'s shardings, so that the restored
        state is the one the chunk was compiled for."""
        trainer = make_trainer(config, *args, **kwargs)
        shardings = jax.tree.map(lambda x: x.sharding, jax.eval_shape(trainer.init, trainer.initial_key()))

        def init(key):
            jax.debug.callback(lambda: ran.append("init"))
            return trainer.init(key)
        return dataclasses.replace(trainer, init=jax.jit(init, out_shardings=shardings))

    monkeypatch.setattr(training, "make_trainer", guarded_trainer)
    train(run_dir=killed, resume=True, progress=False)
    monkeypatch.undo()
    assert not ran, "the resume ran init for a state it throws away"
    got, want = rows(killed), rows(whole)
    assert [r["chunk"] for r in got] == ["0", "1", "2", "3"]  # nothing lost, nothing duplicated
    for g, w in zip(got, want, strict=True):
        assert {k: g[k] for k in DETERMINISTIC_COLUMNS} == {k: w[k] for k in DETERMINISTIC_COLUMNS}
    for w in want:  # the logged terms of the reward add up to it
        total = sum(float(w[k]) for k in REWARD_COLUMNS)
        assert total == pytest.approx(float(w["step_reward"]), rel=1e-5, abs=1e-6), w
    assert any(float(w["reward_distance"]) < 0 and float(w["reward_smoothness"]) < 0 for w in want)
    a, b = Policy.load(whole / "policy.npz"), Policy.load(killed / "policy.npz")
    for wa, wb in zip(a.weights, b.weights, strict=True):
        np.testing.assert_array_equal(wa, wb)


def test_a_restored_state_has_the_fresh_states_types_so_resuming_compiles_nothing_new(tmp_path):
    """A fresh state, the same state saved and restored, and the state a chunk hands back must
    all have the same avals (shape, dtype, weak type) and shardings: the chunk program is keyed
    on them. The vehicle parameters, Python floats, used to come out of `init` weakly typed (a
    resumed run compiled a second chunk), and on one device the chunk's output used to lose
    `init`'s sharding of the envs (a second signature at every run's second call). A resume
    restores through `init`'s shapes (`jax.eval_shape`, as `train` does: nothing compiled or
    run), and so does a restore into a state."""
    trainer = make_trainer(tiny_config())
    state = trainer.init(trainer.initial_key())
    save_checkpoint(tmp_path / "checkpoint.msgpack", state, 1)
    kinds = lambda tree: [(jax.typeof(x), x.sharding) for x in jax.tree.leaves(tree)]  # noqa: E731
    fresh = kinds(state)
    for like in (jax.eval_shape(trainer.init, trainer.initial_key()), state):
        restored = to_devices(load_checkpoint(tmp_path / "checkpoint.msgpack", like)[0], like)
        assert kinds(restored) == fresh
    assert not any(jax.typeof(x).weak_type for x in jax.tree.leaves(state))
    assert kinds(trainer.chunk(state)[0]) == fresh  # (the chunk donates `state`: its kinds were read first)


def test_the_progress_bar_is_text_where_a_notebook_bar_could_not_draw(monkeypatch):
    """Without ipywidgets tqdm's notebook bar warns "IProgress not found" and prints lines: a run
    then draws the text bar; with ipywidgets, tqdm.auto's choice (the notebook bar in Jupyter)."""
    real = importlib.util.find_spec
    for present, bar in ((False, tqdm.std.tqdm), (True, tqdm.auto.tqdm)):
        def find_spec(name, *args, present=present):
            if name == "ipywidgets":
                return real("tqdm") if present else None  # any spec stands for "installed"
            return real(name, *args)

        monkeypatch.setattr(importlib.util, "find_spec", find_spec)
        assert progress_bar_class() is bar


def test_nan_stops_training_and_keeps_last_good_checkpoint(tmp_path):
    # Updates start in chunk 1; a huge critic learning rate blows the parameters up there.
    config = tiny_config(**{"sac.learning_starts": 20, "sac.critic_lr": 1e30, "sac.actor_lr": 1e30})
    with pytest.raises(TrainingDiverged, match=r"non-finite .* at gradient update \d+ \(chunk 1"):
        train(config, run_dir=tmp_path / "run", progress=False)

    template = make_trainer(config).init(jax.random.PRNGKey(0))
    state, next_chunk = load_checkpoint(tmp_path / "run" / "checkpoint.msgpack", template)
    assert next_chunk == 1
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(state.replicated.critic))
    Policy.load(tmp_path / "run" / "policy.npz")  # the exported policy of the good state is intact


def test_warm_start_copies_networks_and_rejects_other_widths(tmp_path):
    source = train(tiny_config(**{"run.total_steps": 40}), run_dir=tmp_path / "source", progress=False)
    # A run directory gives its best evaluation's networks (best_networks.msgpack, as best_policy.npz).
    saved = Policy.load(source / "best_policy.npz")

    run = train(tiny_config(**{"run.total_steps": 20, "run.init_from": str(source), "sac.learning_starts": 100}),
                run_dir=tmp_path / "warm", progress=False)
    # No updates happened in the warm run (learning_starts > its length), so it exports the source's best policy.
    for a, b in zip(saved.weights, Policy.load(run / "policy.npz").weights, strict=True):
        np.testing.assert_array_equal(a, b)

    trainer = make_trainer(tiny_config(**{"run.total_steps": 20}))
    fresh = trainer.init(jax.random.PRNGKey(0))
    warm = warm_start(fresh, source / "checkpoint.msgpack")
    assert int(warm.replicated.updates) == 0 and int(warm.replicated.env_steps) == 0  # counters stay fresh
    assert not np.array_equal(np.asarray(fresh.replicated.critic["params"]["Dense_0"]["kernel"]),
                              np.asarray(warm.replicated.critic["params"]["Dense_0"]["kernel"]))
    wide = make_trainer(tiny_config(**{"sac.actor_hidden": (32, 16)})).init(jax.random.PRNGKey(0))
    with pytest.raises(CheckpointError, match="actor.*shape"):
        warm_start(wide, source)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        warm_start(fresh, tmp_path / "missing")


def test_runs_that_differ_only_in_sac_settings_and_bookkeeping_share_one_trainer():
    """Learning rates, the warm-up, the actor average and a warm start are values of the chunk
    (`SACSettings`), not constants, and the run's bookkeeping, evaluation schedule and refinement
    build no program: such configs get the functions one trainer traced (`program_config`), with
    their own config and settings. Built from its own config alone, such a trainer lowers to the
    same programs (the divergence test below shows the values are used: a huge learning rate
    blows up)."""
    base = make_trainer(tiny_config())
    changed = tiny_config(**{"sac.actor_lr": 3e-4, "sac.critic_lr": 1e30, "sac.alpha_lr": 0.1,
                             "sac.learning_starts": 100, "sac.actor_average": 0.9,
                             "run.init_from": "policies/tracking.networks.msgpack", "run.seed": 5,
                             "run.total_steps": 400, "run.checkpoint_every": 3, "eval.every": 1, "eval.confirm": 3,
                             "eval.stop_on_pass": True, "eval.pass_rmse": 0.2, "refine.iterations": 7})
    other = make_trainer(changed)
    assert other.config == changed and other.settings == SACSettings.of(changed)
    assert all(a != b for a, b in zip(base.settings, other.settings, strict=True))
    assert (other.jit_chunk, other.init, other.evaluate) == (base.jit_chunk, base.init, base.evaluate)
    own = _built_trainer.__wrapped__(changed, tuple(jax.devices()))  # not from program_config(changed)
    state = jax.eval_shape(base.init, base.initial_key())
    key = jax.ShapeDtypeStruct((2,), np.uint32)
    assert own.init.lower(key).as_text() == base.init.lower(key).as_text()
    programs = [t.jit_chunk.lower(state, other.settings.on_mesh(t.mesh)).as_text() for t in (base, own)]
    assert programs[0] == programs[1]
    params = base.policy_params(state)
    assert own.evaluate.lower(params, key).as_text() == base.evaluate.lower(params, key).as_text()
    # A constant of the programs is a new trainer; so is the run's length when the learning rates
    # decay over it.
    assert make_trainer(tiny_config(**{"sac.gamma": 0.9})).jit_chunk is not base.jit_chunk
    decaying = tiny_config(**{"sac.lr_end_fraction": 0.5})
    assert program_config(decaying.with_overrides({"run.total_steps": 400})) != program_config(decaying)
    assert program_config(decaying.with_overrides({"eval.every": 1})) == program_config(decaying)


def test_the_refinements_evaluations_run_the_evaluator_that_sacs_compiled(tmp_path):
    """SAC evaluates its actor as the chunk leaves it (replicated over the trainer's devices); the
    refinement starts from an actor read back from a file (host arrays): placed like SAC's, it runs
    the same compiled evaluator, not a second one."""
    trainer = make_trainer(tiny_config())
    state = trainer.init(trainer.initial_key())
    trainer.evaluate(trainer.policy_params(state), jax.random.PRNGKey(0))  # as a SAC evaluation does
    programs = trainer.evaluate._cache_size()  # (other tests' trainers of this config share the evaluator)
    refine_run(trainer, tmp_path, jax.device_get(trainer.policy_params(state)), progress=False, iterations=0)
    assert (tmp_path / "refined_policy.npz").is_file()
    assert trainer.evaluate._cache_size() == programs


def test_actor_average_is_what_gets_exported(tmp_path):
    config = tiny_config(**{"sac.actor_average": 0.9})
    trainer = make_trainer(config)
    state = trainer.init(jax.random.PRNGKey(0))
    for _ in range(2):
        state, _ = trainer.chunk(state)
    live = jax.tree_util.tree_leaves(state.replicated.actor)
    average = jax.tree_util.tree_leaves(trainer.policy_params(state))
    assert any(not np.allclose(a, b) for a, b in zip(live, average, strict=True))  # lags the live actor
    run = train(config, run_dir=tmp_path / "run", progress=False, stop_after_chunks=2)
    # The same two chunks in train(): policy.npz holds the average, not the live actor.
    exported = Policy.load(run / "policy.npz").weights
    assert np.allclose(exported[0], np.asarray(state.replicated.actor_average["params"]["Dense_0"]["kernel"]))
    assert not np.allclose(exported[0], np.asarray(state.replicated.actor["params"]["Dense_0"]["kernel"]))


def test_best_policy_rule_fewest_crashes_then_lower_worst_rmse_then_return():
    from quadjax.runs.training import _is_better

    def row(crashes, worst, ret=-100.0):
        return {"eval_crashes": str(crashes), "eval_rmse_worst": str(worst), "eval_return": str(ret)}

    assert _is_better(row(0, 0.3), None) and _is_better(row(3, float("inf")), None)  # the first evaluation
    assert not _is_better({"eval_crashes": "", "eval_rmse_worst": "", "eval_return": ""}, None)  # no evaluation
    assert _is_better(row(0, 0.2), row(0, 0.3)) and not _is_better(row(0, 0.3), row(0, 0.2))
    assert _is_better(row(0, 0.9), row(1, float("inf")))                 # fewer crashes beat a lower rmse
    assert not _is_better(row(2, float("inf")), row(1, float("inf")))
    assert _is_better(row(1, float("inf"), -50.0), row(1, float("inf"), -60.0))  # tie: the higher return
    assert not _is_better(row(0, 0.2), row(0, 0.2))


def test_pooled_evaluations_are_one_evaluation_of_all_their_starts():
    from quadjax.runs.training import pool_evaluations

    a = {"eval_return": -10.0, "eval_crashes": 0.0, "eval_rmse_mean": 0.1, "eval_rmse_worst": 0.2}
    b = {"eval_return": -30.0, "eval_crashes": 2.0, "eval_rmse_mean": float("inf"), "eval_rmse_worst": float("inf")}
    c = {"eval_return": -20.0, "eval_crashes": 0.0, "eval_rmse_mean": 0.3, "eval_rmse_worst": 0.4}
    assert pool_evaluations([a, c]) == {"eval_return": -15.0, "eval_crashes": 0.0, "eval_rmse_mean": 0.2,
                                        "eval_rmse_worst": 0.4}
    assert pool_evaluations([a, b, c]) == {"eval_return": -20.0, "eval_crashes": 2.0, "eval_rmse_mean": float("inf"),
                                           "eval_rmse_worst": float("inf")}


def test_confirm_flies_a_passing_evaluation_again_on_new_starts_and_pools_them():
    from quadjax.runs.training import _confirm

    keys = []

    def evaluate(key):
        keys.append(np.asarray(key))
        return {"eval_return": -5.0, "eval_crashes": 0.0, "eval_rmse_mean": 0.05, "eval_rmse_worst": 0.5}

    config = tiny_config(**{"eval.stop_on_pass": True, "eval.confirm": 2, "eval.pass_rmse": 0.3})
    key = jax.random.PRNGKey(7)
    passing = {"chunk": 3, "eval_return": -1.0, "eval_crashes": 0.0, "eval_rmse_mean": 0.02,
               "eval_rmse_worst": 0.1, "eval_member": 1}
    row = dict(passing)
    _confirm(evaluate, key, row, config)
    # Two more sets of starts, drawn from keys other than the first evaluation's and each other's.
    assert len(keys) == 2 and not np.array_equal(keys[0], keys[1])
    assert not any(np.array_equal(k, np.asarray(key)) for k in keys)
    assert row == {**passing, "eval_return": -11 / 3, "eval_crashes": 0.0, "eval_rmse_mean": 0.04,
                   "eval_rmse_worst": 0.5, "eval_starts": 6}  # pooled: it no longer passes at 0.3 m
    # A failing evaluation, or no stop on pass, or no confirm: nothing more is flown.
    for changes, start in (({}, {**passing, "eval_crashes": 1.0, "eval_rmse_worst": float("inf")}),
                           ({"eval.stop_on_pass": False}, passing), ({"eval.confirm": 0}, passing)):
        keys.clear()
        row = dict(start)
        _confirm(evaluate, key, row, tiny_config(**{"eval.stop_on_pass": True, "eval.confirm": 2,
                                                    "eval.pass_rmse": 0.3, **changes}))
        assert keys == [] and row == {**start, "eval_starts": 2}


def test_stop_on_pass_ends_sac_and_refinement_at_their_first_passing_evaluation(tmp_path, capsys):
    """A policy that already flies (the shipped tracking SAC networks, no updates in this run) passes
    the first evaluation and its second look (eval.confirm) on new starts: SAC stops there, says so
    under its progress bar, and the refinement keeps the starting policy."""
    config = tiny_config(**{"run.init_from": "policies/tracking.networks.msgpack", "sac.learning_starts": 1000,
                            "sac.actor_hidden": (64, 64), "sac.critic_hidden": (64, 64, 64),
                            "sac.critic_layer_norm": False, "eval.stop_on_pass": True, "eval.pass_rmse": 0.5,
                            "eval.confirm": 2, "refine.iterations": 50})
    run = train(config, run_dir=tmp_path / "run", progress=True)
    assert "paper_hover: passed at 0 updates (no crash, worst-seed rmse" in capsys.readouterr().err
    logged = rows(run)
    assert [r["chunk"] for r in logged] == ["0", "1"]  # of 4: the evaluation after chunk 1 passed
    assert float(logged[-1]["eval_crashes"]) == 0 and float(logged[-1]["eval_rmse_worst"]) <= 0.5
    assert logged[-1]["eval_starts"] == "6"  # 2 starts, then 2 x 2 more
    with (run / "refine.csv").open() as f:
        refined = list(csv.DictReader(f))
    assert [r["iteration"] for r in refined] == ["0"]  # the starting policy passed: no refinement step
    assert refined[0]["eval_starts"] == "6"
    for a, b in zip(Policy.load(run / "best_policy.npz").weights, Policy.load(run / "refined_policy.npz").weights,
                    strict=True):
        np.testing.assert_array_equal(a, b)
    # Resumed, the run knows SAC is done and does not train on.
    train(run_dir=run, resume=True, progress=False)
    assert [r["chunk"] for r in rows(run)] == ["0", "1"]


def test_population_keeps_the_best_member_by_evaluation(tmp_path):
    config = tiny_config(**{"run.num_seeds": 2, "run.total_steps": 40})
    run = train(config, run_dir=tmp_path / "run", progress=False)
    with (run / "population.csv").open() as f:
        members = list(csv.DictReader(f))
    assert [(m["member"], m["seed"]) for m in members] == [("0", "0"), ("1", "1")]
    key = lambda m: (float(m["eval_crashes"]), float(m["eval_rmse_worst"]), -float(m["eval_return"]))
    best = min(members, key=key)
    logged = rows(run)[-1]
    assert logged["eval_member"] == best["member"] and logged["eval_return"] == best["eval_return"]
    assert members[0]["eval_return"] != members[1]["eval_return"]  # two different learners
    # best_policy.npz is that member's exported actor, seeded run.seed + member.
    trainer = make_trainer(config)
    state, _ = load_checkpoint(run / "checkpoint.msgpack", trainer.init(trainer.initial_key()))
    actor = trainer.member(trainer.policy_params(state), int(best["member"]))
    exported = Policy.load(run / "best_policy.npz")
    np.testing.assert_array_equal(exported.weights[0], np.asarray(actor["params"]["Dense_0"]["kernel"]))
    assert exported.metadata["meta_seed"] == int(best["seed"])
    assert exported.metadata["meta_failed_rotors"] == "1"  # the task it was trained on (paper_hover: rotor 1)
    assert jax.tree_util.tree_leaves(state.replicated.actor)[0].shape[0] == 2  # one learner per member
    # One seed warm-starts from the population's run directory: its best member's networks.
    single = make_trainer(tiny_config())
    warm = warm_start(single.init(single.initial_key()), run)
    kernel = single.policy_params(warm)["params"]["Dense_0"]["kernel"]
    np.testing.assert_array_equal(exported.weights[0], np.asarray(kernel))
    with pytest.raises(CheckpointError, match=r"has an array of shape \(2, [\d, ]+\) where this config needs .* "
                                              r"\(a population of 2 learners: warm-start from one, the run's best_"):
        warm_start(single.init(single.initial_key()), run / "checkpoint.msgpack")  # the whole population


def test_an_exported_policy_says_which_rotor_failures_it_was_trained_on():
    assert load_preset("robust").policy_metadata()["failed_rotors"] == "1,2,3,4"
    assert tiny_config(**{"task.failed_rotors": ()}).policy_metadata() == {
        "train_preset": "paper_hover", "seed": 0, "failed_rotors": "none"}


def test_background_writer_runs_one_job_at_a_time_and_raises_a_failed_one():
    """The training loop's file writes: in order, the next waits for the last, none fails silently."""
    done = []
    with BackgroundWriter() as writer:
        writer.submit(lambda: (time.sleep(0.2), done.append(1)))
        writer.submit(done.append, 2)  # starts only once the first is done
    assert done == [1, 2]  # leaving the block waited for the last job
    writer = BackgroundWriter()
    writer.submit(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        writer.submit(done.append, 3)  # the failed job's error comes out, and the next job does not run
    writer.close()
    assert done == [1, 2]


def test_host_snapshot_owns_its_arrays():
    """A checkpoint written in the background reads copies, not buffers the next chunk overwrites."""
    source = {"buffer": np.zeros(4, np.float32), "count": np.asarray(3)}
    snapshot = host_snapshot(source)
    source["buffer"][0] = 1.0
    assert snapshot["buffer"][0] == 0.0 and not np.shares_memory(snapshot["buffer"], source["buffer"])
