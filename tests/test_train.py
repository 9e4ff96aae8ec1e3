"""Trainer: config errors, resume after SIGKILL, NaN stop, multi-device, CLI."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from quadjax.agents.config import TrainConfig, list_presets, load_preset
from quadjax.cli.train import main
from quadjax.policy.runtime import Policy
from quadjax.runs.checkpoint import load_checkpoint
from quadjax.runs.training import TrainingDiverged, train

TINY = dict(num_envs=8, buffer_size=8 * 100, chunk_steps=20, updates_per_step=2, batch_size=16,
            learning_starts=10, total_steps=80, checkpoint_every=1, eval_every=2, eval_envs=2,
            actor_hidden=(16, 16), critic_hidden=(16, 16, 16), episode_length=30, tensorboard=False,
            eval_seconds=6.0, refine_iterations=0)
TINY_ARGS = [f"--{k}={','.join(map(str, v)) if isinstance(v, tuple) else v}" for k, v in TINY.items()]
DETERMINISTIC_COLUMNS = ["chunk", "env_steps", "updates", "episode_return", "crashes", "alpha", "q_loss",
                         "actor_loss", "eval_return"]


def tiny_config(**changes) -> TrainConfig:
    return load_preset("paper_hover").replace(**{**TINY, **changes})


def rows(run_dir: Path) -> list[dict]:
    with (run_dir / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


def test_presets_load_and_validate():
    assert {"paper_hover", "tracking"} <= set(list_presets())
    for name in list_presets():
        load_preset(name).validate()


@pytest.mark.parametrize("changes, field", [
    ({"num_envs": 0}, "num_envs"),
    ({"buffer_size": 1000, "num_envs": 256}, "buffer_size"),
    ({"gamma": 1.0}, "gamma"),
    ({"param_preset": "heavy"}, "param_preset"),
    ({"failed_rotors": (5,)}, "failed_rotors"),
    ({"trajectories": ("loop",)}, "trajectory"),
])
def test_invalid_config_fails_before_compiling(changes, field):
    with pytest.raises(ValueError, match=field):
        tiny_config(**changes).validate()


def test_cli_reports_unknown_preset_and_bad_values(capsys):
    assert main(["--preset", "nope"]) == 2
    assert "unknown preset 'nope'" in capsys.readouterr().err
    assert main(["--num_envs", "0"]) == 2
    assert "num_envs" in capsys.readouterr().err
    for args, message in ((["--num_envs", "many"], "--num_envs expects int"),
                          (["--tilt_deg", "5"], "--tilt_deg expects 2 comma-separated values")):
        with pytest.raises(SystemExit) as exit_info:
            main(args)
        assert exit_info.value.code == 2 and message in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown TrainConfig field"):
        tiny_config(learning_rate=1.0)
    with pytest.raises(ValueError, match="tilt_deg must be a .low, high. pair"):
        tiny_config(tilt_deg=(5.0,)).validate()


def test_cli_reports_a_bad_warm_start_or_resume(tmp_path, capsys):
    assert main(["--init_from", str(tmp_path / "nowhere"), *TINY_ARGS]) == 2
    assert "no checkpoint at" in capsys.readouterr().err
    run = tmp_path / "run"
    run.mkdir()
    tiny_config().save(run / "config.json")
    (run / "checkpoint.msgpack").write_bytes(np.random.default_rng(0).bytes(256))
    assert main(["--resume", str(run), "--no_progress"]) == 2
    assert "is corrupt or does not match" in capsys.readouterr().err


def test_help_shows_the_default_presets_values(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"(paper_hover: {load_preset('paper_hover').num_envs};" in text
    # mujoco.mjx's notice that the optional Warp backend is missing must not open the output
    out = subprocess.run([sys.executable, "-m", "quadjax.cli.train", "--help"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and out.stdout.startswith("usage: python -m quadjax.train"), out.stdout[:200]


def test_resume_after_sigkill_equals_uninterrupted_run(tmp_path):
    """Kill a CLI run with SIGKILL after its second chunk, resume it, and get
    exactly the run that was never interrupted (same seed, same config)."""
    whole = train(tiny_config(), run_dir=tmp_path / "whole", progress=False)

    killed = tmp_path / "killed"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "quadjax.cli.train", "--no_progress", "--run_dir", str(killed),
                             *TINY_ARGS], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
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

    train(run_dir=killed, resume=True, progress=False)
    got, want = rows(killed), rows(whole)
    assert [r["chunk"] for r in got] == ["0", "1", "2", "3"]  # nothing lost, nothing duplicated
    for g, w in zip(got, want, strict=True):
        assert {k: g[k] for k in DETERMINISTIC_COLUMNS} == {k: w[k] for k in DETERMINISTIC_COLUMNS}
    a, b = Policy.load(whole / "policy.npz"), Policy.load(killed / "policy.npz")
    for wa, wb in zip(a.weights, b.weights, strict=True):
        np.testing.assert_array_equal(wa, wb)


def test_nan_stops_training_and_keeps_last_good_checkpoint(tmp_path):
    # Updates start in chunk 1; a huge critic learning rate blows the parameters up there.
    config = tiny_config(learning_starts=20, critic_lr=1e30, actor_lr=1e30)
    with pytest.raises(TrainingDiverged, match=r"non-finite .* at gradient update \d+ \(chunk 1"):
        train(config, run_dir=tmp_path / "run", progress=False)
    import jax

    from quadjax.agents.sac.trainer import make_trainer

    template = make_trainer(config).init(jax.random.PRNGKey(0))
    state, next_chunk = load_checkpoint(tmp_path / "run" / "checkpoint.msgpack", template)
    assert next_chunk == 1
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(state.replicated.critic))
    Policy.load(tmp_path / "run" / "policy.npz")  # the exported policy of the good state is intact


def test_two_cpu_devices_shard_envs_and_batch(tmp_path):
    code = f"""
import jax, numpy as np
from quadjax.agents.config import load_preset
from quadjax.agents.sac.trainer import make_trainer
assert jax.device_count() == 2
cfg = load_preset("paper_hover").replace(**{TINY!r})
tr = make_trainer(cfg)
state = tr.init(jax.random.PRNGKey(0))
for _ in range(2):
    state, m = tr.chunk(state)
assert state.local.buffer.data.obs.shape[0] == 2          # one buffer shard per device
assert len(state.local.env_state.obs.sharding.device_set) == 2
assert np.isfinite(float(m.q_loss)) and int(m.first_bad_update) == -1
shards = [np.asarray(s.data) for s in state.replicated.actor["params"]["mean"]["kernel"].addressable_shards]
assert len(shards) == 2 and np.array_equal(shards[0], shards[1])   # replicas stay identical
print("ok", int(state.replicated.updates))
"""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "ok 60" in out.stdout


def test_warm_start_copies_networks_and_rejects_other_widths(tmp_path):
    import jax

    from quadjax.agents.sac.trainer import make_trainer
    from quadjax.runs.checkpoint import CheckpointError, warm_start

    source = train(tiny_config(total_steps=40), run_dir=tmp_path / "source", progress=False)
    saved = Policy.load(source / "policy.npz")

    run = train(tiny_config(total_steps=20, init_from=str(source), learning_starts=100), run_dir=tmp_path / "warm",
                progress=False)
    # No updates happened in the warm run (learning_starts > its length), so it exports the source's policy.
    for a, b in zip(saved.weights, Policy.load(run / "policy.npz").weights, strict=True):
        np.testing.assert_array_equal(a, b)

    trainer = make_trainer(tiny_config(total_steps=20))
    fresh = trainer.init(jax.random.PRNGKey(0))
    warm = warm_start(fresh, source / "checkpoint.msgpack")
    assert int(warm.replicated.updates) == 0 and int(warm.replicated.env_steps) == 0  # counters stay fresh
    assert not np.array_equal(np.asarray(fresh.replicated.critic["params"]["Dense_0"]["kernel"]),
                              np.asarray(warm.replicated.critic["params"]["Dense_0"]["kernel"]))
    wide = make_trainer(tiny_config(actor_hidden=(32, 16))).init(jax.random.PRNGKey(0))
    with pytest.raises(CheckpointError, match="actor.*shape"):
        warm_start(wide, source)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        warm_start(fresh, tmp_path / "missing")


def test_actor_average_is_what_gets_exported(tmp_path):
    import jax

    from quadjax.agents.sac.trainer import make_trainer

    config = tiny_config(actor_average=0.9)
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
