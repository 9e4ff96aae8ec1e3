"""Data parallelism: two XLA CPU devices in one process, and two processes (jax.distributed, gloo)
against one process with two devices, with a SIGKILL and resume. Apart from test_train.py so
that the suite's two workers can run them beside its other training tests."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from test_train import DETERMINISTIC_COLUMNS, TINY, TINY_ARGS, rows, tiny_config

from quadjax.agents.sac.trainer import make_trainer
from quadjax.policy.runtime import Policy
from quadjax.runs.distributed import use_cpu_devices


@pytest.fixture(scope="module")
def one_process(tmp_path_factory) -> tuple[Path, str]:
    """(run directory, stdout) of one process with two CPU devices: the training command with
    `--run.cpu-devices 2` (the two-process run's reference), then, in the same process, a
    look inside the sharded trainer state, a population split by members (its learners saved
    to members.npz), and that population trained by `train()`. One process for all:
    each costs an import and a trainer's compile."""
    root = tmp_path_factory.mktemp("one_process")
    run = root / "one"
    code = f"""
import jax, numpy as np
from quadjax.cli.train import main
assert main({["--no-progress", "--no-check", "--run-dir", str(run), *TINY_ARGS, "--run.cpu-devices", "2"]!r}) == 0
assert jax.device_count() == 2                            # the option split the CPU before JAX started
from quadjax.agents.config import TrainConfig, load_preset
from quadjax.agents.sac.trainer import make_trainer
# The command's own config, so that make_trainer hands back the trainer it traced (no second trace).
cfg = load_preset("paper_hover").with_overrides({{**{TINY!r}, "run.cpu_devices": 2}})
assert cfg == TrainConfig.load({str(run / "config.json")!r})
tr = make_trainer(cfg)
state = tr.init(jax.random.PRNGKey(0))
for _ in range(2):
    state, m = tr.chunk(state)
assert state.local.buffer.data.obs.shape[0] == 2          # one buffer shard per device
assert len(state.local.env_state.obs.sharding.device_set) == 2
assert np.isfinite(float(m["q_loss"])) and int(m["first_bad_update"]) == -1
shards = [np.asarray(s.data) for s in state.replicated.actor["params"]["mean"]["kernel"].addressable_shards]
assert len(shards) == 2 and np.array_equal(shards[0], shards[1])   # replicas stay identical
print("ok", int(state.replicated.updates))

# A population of two split by members: one learner per device (each member's learner is saved for
# the test to compare with its seed trained alone).
# Its config is the one train() runs below (40 steps, an evaluation every chunk): one trace for both.
pop_cfg = cfg.with_overrides({{"run.num_seeds": 2, "run.population_split": "members", "run.total_steps": 40,
                              "eval.every": 1}})
pop = make_trainer(pop_cfg)
pstate = pop.init(pop.initial_key())
for _ in range(2):
    pstate, pm = pop.chunk(pstate)
kernel = pstate.replicated.actor["params"]["mean"]["kernel"]
assert {{s.device for s in kernel.addressable_shards}} == set(jax.devices())
assert kernel.addressable_shards[0].data.shape[0] == 1
figures = pop.evaluate_members(pop.policy_params(pstate), jax.random.PRNGKey(3))
assert figures["eval_crashes"].shape == (2,) and len(figures["eval_crashes"].sharding.device_set) == 2
# Each member's learner, for the test to compare with its seed trained alone (in the test's own process:
# one device, the trainer tests' tiny programs).
members = {{f"{{m}}_{{i}}": leaf for m in (0, 1)
           for i, leaf in enumerate(jax.tree_util.tree_leaves(jax.device_get(pop.member(pstate.replicated, m))))}}
np.savez("members.npz", q_loss=np.asarray(pm["q_loss"]), **members)
print("members ok")

# That population through the training loop, as the default preset runs it (its evaluations, best
# member's export and checkpoints from the two devices; a refinement after it would cost a minute of
# compiling here: left out).
import csv
from pathlib import Path
from quadjax.inference import Policy
from quadjax.runs.training import train
prun = train(pop_cfg, run_dir=Path("population"), progress=False)
with open(prun / "population.csv") as f:
    logged = sorted({{(r["chunk"], r["seed"]) for r in csv.DictReader(f)}})
assert logged == [("0", "0"), ("0", "1"), ("1", "0"), ("1", "1")], logged  # both members, every evaluation
best = Policy.load(prun / "best_policy.npz")
assert int(best.metadata["meta_seed"]) in (0, 1)
print("population trained ok")

# The refinement after a population flies its evaluations through the population's compiled
# evaluator (every member flying the refined actor; member 0's figures): no one-learner evaluator.
from quadjax.runs.training import refine_run
params = pop.policy_params(pstate)
programs = pop.evaluate_members._cache_size()
refine_run(pop, prun, jax.device_get(pop.member(params, 0)), progress=False, iterations=0,
           population_shardings=jax.tree.map(lambda x: x.sharding, params))
assert pop.evaluate_members._cache_size() == programs and pop.evaluate._cache_size() == 0
with open(prun / "refine.csv") as f:
    start = next(csv.DictReader(f))
want = pop.evaluate_members(params, jax.random.PRNGKey(cfg.run.seed + 2_000_003))  # refine_run's seeds
assert float(start["eval_return"]) == float(want["eval_return"][0]), (start, want)
print("population refinement evaluator ok")
"""
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "JAX_PLATFORMS": "cpu"},
                         capture_output=True, text=True, timeout=480, cwd=root)
    assert out.returncode == 0, out.stderr[-3000:]
    return run, out.stdout


def test_two_cpu_devices_shard_envs_and_batch(one_process):
    assert "ok 60" in one_process[1]


def test_a_population_split_by_members_trains_each_seed_on_its_own_device(one_process):
    """A population of two split by members (one learner per device) trains each seed as that seed
    trained alone on one device does (to float32 rounding: vmap may group a reduction otherwise),
    and not as the other seed does."""
    assert "members ok" in one_process[1]
    saved = np.load(one_process[0].parent / "members.npz")
    single = make_trainer(tiny_config())  # seed s alone: init from PRNGKey(s), as run.seed = s does
    alone = []
    for seed in (0, 1):
        state = single.init(jax.random.PRNGKey(seed))
        for _ in range(2):
            state, metrics = single.chunk(state)
        alone.append(jax.tree_util.tree_leaves(jax.device_get(state.replicated)))
        np.testing.assert_allclose(float(saved["q_loss"][seed]), float(metrics["q_loss"]), rtol=1e-5)
    for member in (0, 1):
        got = [saved[f"{member}_{i}"] for i in range(len(alone[member]))]
        assert f"{member}_{len(got)}" not in saved  # as many leaves as the learner alone has
        for a, b in zip(got, alone[member], strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
        other = alone[1 - member]
        assert max(np.max(np.abs(a - b)) for a, b in zip(got[:4], other[:4])) > 1e-2  # the other seed's learner differs


def test_a_population_split_by_members_trains_through_the_training_loop(one_process):
    """The default preset's path: train() evaluates both members, exports the best one, checkpoints."""
    assert "population trained ok" in one_process[1]


def test_the_refinement_after_a_population_reuses_its_compiled_evaluator(one_process):
    assert "population refinement evaluator ok" in one_process[1]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _two_processes(args: list[str], log_dir: Path) -> list[subprocess.Popen]:
    """The training command as processes 0 and 1 of one jax.distributed run (gloo on CPU)."""
    coordinator = f"127.0.0.1:{_free_port()}"
    # One CPU device each (the suite's XLA flags kept: a run compiled at another optimisation
    # level would not be bit-identical to the one-process run).
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONUNBUFFERED": "1"}
    return [subprocess.Popen([sys.executable, "-m", "quadjax.cli.train", "--no-progress", "--no-check", *args,
                              "--coordinator", coordinator, "--num-processes", "2", "--process-id", str(i)], env=env,
                             stdout=subprocess.DEVNULL, stderr=(log_dir / f"process{i}.log").open("w"))
            for i in (1, 0)]


def test_two_processes_equal_one_process_with_two_devices_and_resume_after_sigkill(one_process, tmp_path):
    """jax.distributed data parallelism: two CPU processes train the same run as one process with
    two devices; one process SIGKILLed mid-run, then both resumed, loses nothing."""
    one = one_process[0]  # two devices through the command's own option (run.cpu_devices), kept in config.json
    assert json.loads((one / "config.json").read_text())["run"]["cpu_devices"] == 2

    two = tmp_path / "two"
    procs = _two_processes(["--run-dir", str(two), *TINY_ARGS], tmp_path)
    try:
        deadline = time.time() + 480
        while time.time() < deadline and all(p.poll() is None for p in procs):
            if (two / "metrics.csv").exists() and len(rows(two)) >= 2:
                break
            time.sleep(0.01)
        assert all(p.poll() is None for p in procs), (tmp_path / "process0.log").read_text()[-3000:]
        procs[0].send_signal(signal.SIGKILL)  # process 1 dies mid-run; process 0 is left waiting on it
    finally:
        for p in procs:
            p.kill()
            p.wait(timeout=30)
    assert 2 <= len(rows(two)) < 4

    procs = _two_processes(["--resume", str(two)], tmp_path)
    try:
        for p in procs:
            assert p.wait(timeout=300) == 0, (tmp_path / "process0.log").read_text()[-3000:]
    finally:
        for p in procs:
            p.kill()
    got, want = rows(two), rows(one)
    assert [r["chunk"] for r in got] == ["0", "1", "2", "3"]  # nothing lost, nothing duplicated
    for g, w in zip(got, want, strict=True):
        assert {k: g[k] for k in DETERMINISTIC_COLUMNS} == {k: w[k] for k in DETERMINISTIC_COLUMNS}
    for a, b in zip(Policy.load(one / "policy.npz").weights, Policy.load(two / "policy.npz").weights, strict=True):
        np.testing.assert_array_equal(a, b)


def test_cpu_devices_must_be_set_before_jax_starts():
    """run.cpu_devices splits the CPU only before JAX starts its backends; later it names the problem."""
    count = len(jax.devices("cpu"))  # this test process's JAX has started
    use_cpu_devices(count)  # what it has already: nothing to do
    use_cpu_devices(1)  # 1 leaves JAX's own choice alone
    with pytest.raises(ValueError, match=rf"run.cpu_devices = {count + 1}: JAX has already started"):
        use_cpu_devices(count + 1)
