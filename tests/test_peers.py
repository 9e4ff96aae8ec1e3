"""Plumbing of benchmarks/peers.py with a tiny budget: each trainer's process starts, trains,
exports its actor into a quadjax.inference.Policy, runs the hover check and reports; the
throughput table and the report render. The figures mean nothing at this size. The Brax run
is also the suite's test that Brax's SAC trains on the env through quadjax's training
wrapper (finite losses, and its exported actor acts as Brax's own policy)."""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def peers():
    sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location("peers", BENCH / "peers.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _args(**kw):
    base = dict(budget_minutes=0.01, seeds=2, check_duration_s=0.5, check_every_s=0.0, tiny=True,
                sizes=(1, 4), throughput_seconds=0.02)
    return argparse.Namespace(**{**base, **kw})


def _run(peers, name, tmp_path):
    a = _args()
    result = peers.run_trainer(name, a.budget_minutes * 60, a.check_every_s, a.seeds, a.check_duration_s, True,
                               tmp_path)
    assert result["returncode"] == 0, Path(result["log"]).read_text()[-3000:]
    assert result["checks"], "at least one hover check ran"
    check = result["checks"][0]
    assert check["env_steps"] >= 1 and check["check_s"] > 0 and check["crashes"] in (0, 1, 2)
    assert result["final"]["settings"] and result["peak_rss_mb"] > 50
    return result


# One per trainer: quadjax's own and Brax's (a core dependency) always run; SB3 and SBX are the
# optional [bench] extras.
@pytest.mark.parametrize("name", ["quadjax", "brax", "sbx", "sb3"])
def test_trainer_plumbing(peers, name, tmp_path):
    if name == "sbx":
        pytest.importorskip("sbx")
    if name == "sb3":
        pytest.importorskip("stable_baselines3")
        pytest.importorskip("torch")
    result = _run(peers, name, tmp_path)
    if name == "brax":  # Brax's own SAC trained on the env (with quadjax's training wrapper): its last figures
        brax = result["final"]["brax_metrics"]
        assert set(brax) == {"training/critic_loss", "training/actor_loss", "training/alpha", "eval/episode_reward"}
        assert all(math.isfinite(v) for v in brax.values()), brax
        assert brax["eval/episode_reward"] < 0, "every reward is negative"
    text = peers._report(_args(), [result], None, (0.0,), (0.0,), 1.0)
    assert peers.LABELS[name] in text and "Plumbing run" in text


def test_throughput_and_report(peers):
    tp = peers.throughput((1,), 0.02, mjx=False, scan_steps=40)  # plumbing: one batch size, short scans
    tp["substeps"] = 2
    for key in ("numpy", "mujoco", "gym"):
        assert tp[key] > 0 and math.isfinite(tp[key]), key
    assert set(tp["quadjax"]) == set(tp["gym_vector"]) == {1}
    assert "skipped" in tp["mjx_error"]
    fake = dict(trainer="quadjax", returncode=0, checks=[dict(train_s=10.0, env_steps=100, updates=10, check_s=1.0,
                                                              crashes=0, rmse_mean=0.05, rmse_worst=0.08,
                                                              passed=True)],
                final=dict(env_steps_s=10.0, updates_s=1.0), peak_rss_mb=100.0)
    fake["passed"] = fake["best"] = fake["checks"][0]
    slow = {**fake, "trainer": "sb3", "passed": None, "final": dict(env_steps_s=1.0, updates_s=0.5),
            "checks": [{**fake["checks"][0], "passed": False, "rmse_worst": 0.5}]}
    slow["best"] = slow["checks"][0]
    text = peers._report(_args(budget_minutes=1.0, sizes=(1,)), [fake, slow], tp, (0.0,), (0.0,), 1.0)
    assert "| simulator | N = 1 |\n|---|---|\n" in text
    # the table's batch columns, from the measured single-vehicle figures and made-up batch ones
    batched = {**tp, "quadjax": {1: tp["quadjax"][1], 4: 4 * tp["quadjax"][1]},
               "gym_vector": {1: tp["gym_vector"][1], 4: 2 * tp["gym_vector"][1]}}
    wide = peers._report(_args(budget_minutes=1.0, sizes=(1, 4)), [fake], batched, (0.0,), (0.0,), 1.0)
    assert "| simulator | N = 1 | N = 4 |\n|---|---|---|\n" in wide and "quadjax at N = 4 over" in wide
    assert "**10**" in text and "not within 1 min" in text and "MuJoCo `mj_step`" in text
    assert "SB3 at least 6.0x (target 50x: undetermined)" in text
