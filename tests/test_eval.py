"""Evaluation: metrics on synthetic trajectories, run_cases consistency, the eval CLI and its errors."""

import json
import os
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest
from test_train import tiny_config

from quadjax.baseline import BaselineController
from quadjax.inference import Policy
from quadjax.rollout import evaluation
from quadjax.rollout.engine import HostPolicy, Rollout
from quadjax.rollout.evaluation import Case, hover_check, maneuver_metrics, numpy_controller, run_cases, run_maneuver

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "policies" / "paper_hover.npz"
DT = 0.01


def synthetic(errors: np.ndarray, yaw: np.ndarray, active: np.ndarray | None = None,
              crashed: np.ndarray | None = None, velocity: np.ndarray | None = None) -> Rollout:
    """A Rollout whose goal error along x is `errors` (T + 1, N); everything else trivial."""
    rows, n = errors.shape
    goal = np.zeros((rows, n, 3))
    goal[..., 0] = errors
    zeros = np.zeros((rows, n))
    rates = np.zeros((rows, n, 3))
    rates[..., 2] = yaw
    return Rollout(time=np.arange(rows) * DT, position=np.zeros((rows, n, 3)), goal=goal,
                   velocity=np.zeros((rows, n, 3)) if velocity is None else velocity,
                   quaternion=np.tile([1.0, 0, 0, 0], (rows, n, 1)), body_rates=rates, pwm=np.zeros((rows, n, 4)),
                   rotor_speed=np.zeros((rows, n, 4)), wind=np.zeros((rows, n, 3)), reward=zeros,
                   active=np.ones((rows, n)) if active is None else active,
                   crashed=zeros if crashed is None else crashed, failed_rotor=np.ones(n, np.int32))


def test_metrics_of_synthetic_hover_with_known_answers():
    rows = 4001
    i = np.arange(rows)                               # row i is t = i * 0.01 s
    err = np.zeros((rows, 3))
    err[:, 0] = 0.1                                   # constant: rmse 0.1, max 0.1
    err[:, 1] = np.where(i < 500, 2.5, 0.2)           # big before 5 s: ignored
    err[3900:, 1] = 0.5                               # the last 101 rows of the window at 0.5
    err[:, 2] = np.where(i < 1000, 0.0, 4.0)          # a crash at 10 s (error > 3 m)
    active = np.ones((rows, 3))
    active[1001:, 2] = 0.0
    crashed = np.zeros((rows, 3))
    crashed[1000:, 2] = 1.0
    yaw = np.stack([np.full(rows, 20.0), np.full(rows, -10.0), np.full(rows, 5.0)], axis=1)
    m = maneuver_metrics(synthetic(err, yaw, active, crashed), "hover")
    window = 3501  # rows 500..4000
    expected_rmse1 = np.sqrt((3400 * 0.2**2 + 101 * 0.5**2) / window)
    assert m["seeds"] == 3 and m["crashes"] == 1 and m["success_rate"] == pytest.approx(2 / 3)
    assert m["rmse_mean"] == np.inf and m["rmse_worst"] == np.inf
    assert m["rmse_mean_flown"] == pytest.approx((0.1 + expected_rmse1) / 2, rel=1e-5)
    assert m["rmse_worst_flown"] == pytest.approx(expected_rmse1, rel=1e-5)
    assert m["max_err_worst"] == pytest.approx(4.0)  # the crashed seed's error, in its window
    assert m["max_err_mean"] == pytest.approx((0.1 + 0.5 + 4.0) / 3)
    # ... and over the seeds that flew, as the report's table shows it beside their rmse
    assert m["max_err_worst_flown"] == pytest.approx(0.5) and m["max_err_mean_flown"] == pytest.approx(0.3)
    assert m["yaw_rate_mean"] == pytest.approx((20 + 10 + 5) / 3)



def test_a_crash_before_the_metric_window_counts_0_in_the_all_seed_max_err():
    """A seed that crashes at 3 s has no window rows: the all-seed max_err_mean takes its 0 (as the
    summarize_seeds docstring says), the figures over the seeds that flew leave it out."""
    rows = 4001
    i = np.arange(rows)
    err = np.zeros((rows, 2))
    err[:, 0] = 0.1
    err[:, 1] = np.where(i < 300, 0.0, 4.0)           # a crash at 3 s, before the window opens at 5 s
    active, crashed = np.ones((rows, 2)), np.zeros((rows, 2))
    active[301:, 1], crashed[300:, 1] = 0.0, 1.0
    m = maneuver_metrics(synthetic(err, np.zeros((rows, 2)), active, crashed), "hover")
    assert m["crashes"] == 1 and m["rmse_worst"] == np.inf
    assert m["max_err_mean"] == pytest.approx(0.05) and m["max_err_worst"] == pytest.approx(0.1)
    assert m["max_err_mean_flown"] == pytest.approx(0.1) and m["max_err_worst_flown"] == pytest.approx(0.1)

def test_metrics_of_synthetic_landing():
    rows = 4001
    i = np.arange(rows)
    err = np.where(i < 1200, 0.05, 0.3)[:, None].repeat(2, axis=1)
    err[2001:] = 9.0                                  # after the cut at 20 s: not part of the run
    active = np.ones((rows, 2))
    active[2001:] = 0.0                               # the run ends on the row at t = 20 s
    vel = np.zeros((rows, 2, 3))
    vel[2000, :, 2] = [0.4, 0.6]                      # vertical speed when the rotors are cut
    vel[2001:, :, 2] = 99.0
    m = maneuver_metrics(synthetic(err, np.zeros((rows, 2)), active, velocity=vel), "land")
    n = 1501  # rows 500..2000
    expected = np.sqrt((700 * 0.05**2 + 801 * 0.3**2) / n)
    assert m["crashes"] == 0
    assert m["rmse_mean"] == pytest.approx(expected, rel=1e-5)
    assert m["max_err_worst"] == pytest.approx(0.3)
    assert m["touchdown_speed_mean"] == pytest.approx(0.5)
    assert m["touchdown_speed_worst"] == pytest.approx(0.6)
    assert m["touchdown_horizontal_error_mean"] == pytest.approx(0.3)


def test_unknown_maneuver_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown maneuver 'loop'"):
        Case("loop")
    with pytest.raises(ValueError, match="unknown maneuver"):
        maneuver_metrics(synthetic(np.zeros((3, 1)), np.zeros((3, 1))), "loop")


def test_run_cases_streaming_metrics_match_the_recorded_trajectories():
    """The metrics accumulated inside the scan equal maneuver_metrics on the full record."""
    from quadjax.baseline import BaselineController

    cases = [Case("circle_xy", 1.0), Case("hover", mass_scale=1.1), Case("land")]
    run = run_cases(BaselineController(), cases, seeds=3, duration_s=21.0, record=3)
    assert run.record.position.shape == (2101, 9, 3)
    for c, case in enumerate(cases):
        rec = jax.tree.map(lambda a, c=c: a[:, c * 3:(c + 1) * 3] if a.ndim > 1 else a, run.record)
        expected = maneuver_metrics(rec.replace(failed_rotor=rec.failed_rotor[c * 3:(c + 1) * 3]), case.maneuver)
        for key, value in expected.items():
            assert run.metrics[c][key] == pytest.approx(value, rel=1e-4, abs=1e-6), (case.label, key)
    # Each case flies its own vehicle: the heavier one starts at its own hover speed.
    w0 = np.asarray(run.record.rotor_speed)[0]
    assert w0[3, 1] == pytest.approx(w0[0, 1] * np.sqrt(1.1), rel=1e-5)
    # The same seed starts from the same perturbation in every case.
    q0 = np.asarray(run.record.quaternion)[0]
    np.testing.assert_allclose(q0[0], q0[3])
    # Land ends at 20 s.
    assert np.asarray(run.record.active)[:, 6].sum() == 2001


# -- CLI --------------------------------------------------------------------------------------


def _policy_arrays() -> dict:
    with np.load(SHIPPED, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def _write(path: Path, arrays: dict) -> Path:
    np.savez(path, **arrays)
    return path


def test_cli_errors(tmp_path, capsys):
    from quadjax.cli.eval import main

    assert main(["--policy", str(tmp_path / "nope.npz")]) == 2
    assert "not found" in capsys.readouterr().err
    (tmp_path / "bad.npz").write_bytes(b"not a zip file")
    assert main(["--policy", str(tmp_path / "bad.npz")]) == 2
    assert "not a readable .npz" in capsys.readouterr().err
    arrays = _policy_arrays()
    assert main(["--policy", str(_write(tmp_path / "layout.npz", {**arrays, "obs_layout_version": np.int64(2)}))]) == 2
    assert "obs_layout_version 2" in capsys.readouterr().err
    strict = _write(tmp_path / "strict.npz", {**arrays, "preset": np.asarray("paper_strict")})
    assert main(["--policy", str(strict)]) == 2
    assert "preset 'paper_strict'" in capsys.readouterr().err
    truncated = {k: v for k, v in arrays.items() if k != "layer1_weight"}
    assert main(["--policy", str(_write(tmp_path / "trunc.npz", truncated))]) == 2
    assert "missing entry 'layer1_weight'" in capsys.readouterr().err
    assert main(["--policy", str(SHIPPED), "--maneuvers", "hover,loop"]) == 2
    assert "unknown maneuver 'loop'" in capsys.readouterr().err
    assert main(["--policy", str(tmp_path)]) == 2
    assert "not a training run" in capsys.readouterr().err
    (tmp_path / "x.txt").write_text("hello")
    assert main(["--policy", str(tmp_path / "x.txt")]) == 2
    assert "expected an exported policy" in capsys.readouterr().err
    # found before the suite runs, not after it
    assert main(["--policy", str(SHIPPED), "--out", str(tmp_path / "x.txt")]) == 2
    assert "is a file, not a directory" in capsys.readouterr().err
    assert main(["--policy", str(SHIPPED), "--readme", str(tmp_path / "missing.md")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["--policy", str(SHIPPED), "--readme", str(tmp_path / "x.txt")]) == 2
    assert "region to rewrite" in capsys.readouterr().err


def test_numpy_policies_share_one_compiled_flight_and_each_flies_its_own():
    """A flight with a NumPy policy (a host callback, which JAX's persistent cache never keeps) is
    compiled once per task and size: another policy flies the same program, with its own actions."""
    hover, robust = Policy.load(SHIPPED), Policy.load(ROOT / "policies" / "robust.npz")  # other widths too
    evaluation._numpy_maneuver_flight.cache_clear()
    first, other, again = (run_maneuver(p, "hover", 2, duration_s=3.0) for p in (hover, robust, hover))
    assert evaluation._numpy_maneuver_flight.cache_info()[:2] == (2, 1)  # (hits, misses)
    assert not np.array_equal(first.pwm, other.pwm)
    np.testing.assert_array_equal(first.pwm, again.pwm)
    evaluation._numpy_maneuver_flight.cache_clear()  # the program that flew hover first flies robust as a fresh one
    np.testing.assert_array_equal(run_maneuver(robust, "hover", 2, duration_s=3.0).pwm, other.pwm)

    evaluation._NUMPY_CASES_FLIGHTS.clear()
    cases = [Case("hover"), Case("circle_xy", 1.0)]
    runs = [run_cases(numpy_controller(p), cases, seeds=2, duration_s=3.0) for p in (hover, robust, hover)]
    assert len(evaluation._NUMPY_CASES_FLIGHTS) == 1 and runs[1].compile_seconds < runs[0].compile_seconds
    assert not np.array_equal(runs[0].record.pwm, runs[1].record.pwm)
    np.testing.assert_array_equal(runs[0].record.pwm, runs[2].record.pwm)
    # A loaded Policy given to run_cases as it is flies as its numpy_controller (the same program).
    np.testing.assert_array_equal(run_cases(hover, cases, seeds=2, duration_s=3.0).record.pwm, runs[0].record.pwm)
    assert len(evaluation._NUMPY_CASES_FLIGHTS) == 1
    with pytest.raises(RuntimeError, match="has no NumPy policy"):
        HostPolicy()(np.zeros((1, 22), np.float32))


def test_an_error_of_a_numpy_policy_mid_flight_comes_out_as_itself():
    """JAX wraps an exception of a host callback in a JaxRuntimeError: the flight raises the policy's own
    (the sizes of the test above: its compiled flight flies these)."""
    def broken(obs):
        raise ZeroDivisionError("policy bug")

    with pytest.raises(ZeroDivisionError, match="policy bug"):
        run_maneuver(broken, "hover", 2, duration_s=3.0)
    with pytest.raises(ValueError, match=r"gave actions of shape \(2, 3\) for observations of shape \(2, 22\)"):
        run_maneuver(lambda obs: np.zeros((len(obs), 3)), "hover", 2, duration_s=3.0)
    with pytest.raises(ZeroDivisionError, match="policy bug"):
        run_cases(broken, [Case("hover"), Case("circle_xy", 1.0)], seeds=2, duration_s=3.0)


def test_run_maneuver_names_bad_arguments():
    policy = Policy.load(SHIPPED)
    for kwargs, message in ((dict(seeds=0), "seeds must be an integer >= 1"),
                            (dict(seeds=1.5), "seeds must be an integer >= 1"),
                            (dict(failed_rotor=5), "failed_rotor must be 1..4"),
                            (dict(wind_level=-1.0), "wind_level must be finite and >= 0"),
                            (dict(wind_level=float("inf")), "wind_level must be finite and >= 0"),
                            (dict(duration_s=0.001), "duration_s must be finite and at least one control step"),
                            (dict(duration_s=float("inf")), "duration_s must be finite")):
        with pytest.raises(ValueError, match=message):
            run_maneuver(policy, "hover", **kwargs)
    # a 0-d array is a number: 3 s, the start and 300 steps (the shared flight's sizes, compiled above)
    assert run_maneuver(policy, "hover", 2, duration_s=np.asarray(3.0)).pwm.shape[0] == 301
    for duration in (0.001, float("inf"), float("nan"), "10"):
        with pytest.raises(ValueError, match="duration_s must be finite and at least one control step"):
            run_cases(numpy_controller(policy), [Case("hover")], seeds=1, duration_s=duration)
    with pytest.raises(ValueError, match=r"failed_rotor must be 1\.\.4 \(or 0: no failure\), got 5"):
        run_cases(numpy_controller(policy), [Case("hover")], seeds=1, failed_rotor=5)
    with pytest.raises(TypeError, match="Policy.load"):
        run_maneuver(str(SHIPPED), "hover")


def test_a_flight_that_ends_before_the_metric_window_has_no_metrics():
    """rmse is taken over t >= 5 s: a 3 s flight must not report a perfect 0 (nor pass the hover check).
    (The sizes of the tests above: their compiled flights fly these.)"""
    policy = Policy.load(SHIPPED)
    with pytest.warns(UserWarning, match="the flight ends at 3 s, before the metric window opens at 5 s"):
        check = hover_check(policy, seeds=2, duration_s=3.0)
    assert np.isnan(check["rmse_worst"]) and np.isnan(check["max_err_worst"]) and not check["passed"]
    run = run_cases(numpy_controller(policy), [Case("hover"), Case("circle_xy", 1.0)], seeds=2, duration_s=3.0)
    assert np.all(np.isnan(run.per_seed["rmse"])) and all(np.isnan(m["rmse_worst"]) for m in run.metrics)


def test_a_policy_or_a_controller_given_to_the_other_entry_point_is_named():
    """run_maneuver flies policies, run_cases controllers (and policies): a mix-up names the right one."""
    with pytest.raises(TypeError, match=r"BaselineController is a Controller .* run_cases\(controller"):
        run_maneuver(BaselineController(), "hover", 2)
    with pytest.raises(TypeError, match=r"cases must be Case objects .* got 'hover'"):
        run_cases(Policy.load(SHIPPED), ["hover"], 2)
    with pytest.raises(TypeError, match="controller must be a Controller or a NumPy policy, got str"):
        run_cases("policies/paper_hover.npz", [Case("hover")], 2)


def test_cli_end_to_end_with_readme(tmp_path, capsys):
    from quadjax.cli.eval import main
    from quadjax.report.tables import README_END, README_START

    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\nbefore\n\n## Results\n\n{README_START}\nold text\n{README_END}\n\nafter\n")
    out = tmp_path / "report"
    rc = main(["--policy", str(SHIPPED), "--out", str(out), "--seeds", "2", "--duration", "6",
               "--maneuvers", "hover,saddle", "--readme", str(readme)])
    assert rc == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["controllers"]) == {"policy", "baseline"}
    assert summary["main_cases"] == ["hover", "saddle", "hover_wind2", "saddle_wind2"]
    cases = {m["case"] for m in summary["controllers"]["baseline"]["metrics"]}
    assert {"hover_wind5", "hover_mass0.8", "hover_inertia1.2", "hover_kT0.9"} <= cases
    for name in ("hover.png", "saddle.png", "saddle_wind2.png", "robustness.png"):
        assert (out / name).stat().st_size > 1000
    report = (out / "report.md").read_text()
    assert "![hover](hover.png)" in report and "relaxed hover" in report
    text = readme.read_text()
    assert text.startswith("# title\n\nbefore\n\n## Results\n") and text.endswith(f"{README_END}\n\nafter\n")
    assert "old text" not in text and "report/report.md" in text
    m = {x["case"]: x for x in summary["controllers"]["policy"]["metrics"]}["hover"]
    assert f"| hover | {m['crashes']}/2 |" in text


def test_checkpoint_run_directory_gives_the_same_policy(tmp_path):
    """A training run directory without an exported policy is evaluated through its checkpoint's
    actor, exactly as its export; one with exported policies through its policy to fly (refined,
    else best, else latest: the one the training command names)."""
    from quadjax.agents.sac.trainer import make_trainer
    from quadjax.policy.export import export_policy
    from quadjax.runs.checkpoint import save_checkpoint
    from quadjax.runs.loading import load_policy

    # The trainer tests' tiny config (its init is then a program they compiled), with an observation
    # scaling of its own that the loaded policy must carry.
    config = tiny_config(**{"sac.obs_error_scale": 0.5})
    trainer = make_trainer(config)
    state = trainer.init(jax.random.PRNGKey(3))
    run = tmp_path / "run"
    run.mkdir()
    config.save(run / "config.json")
    save_checkpoint(run / "checkpoint.msgpack", state, 0)
    export_policy(tmp_path / "direct.npz", trainer.policy_params(state), trainer.obs_mean, trainer.obs_std,
                  action_scale=trainer.env.config.action_scale, w_max=900.0, u_hover=float(trainer.env.params.u_hover),
                  preset=config.vehicle.preset)
    policy, source = load_policy(run)
    direct = Policy.load(tmp_path / "direct.npz")
    obs = np.random.default_rng(0).normal(size=(16, 22)).astype(np.float32)
    np.testing.assert_array_equal(policy(obs), direct(obs))
    assert "checkpoint.msgpack" in source
    shutil.copy(run / "checkpoint.msgpack", tmp_path / "alone.msgpack")
    with pytest.raises(ValueError, match="no config.json"):
        load_policy(tmp_path / "alone.msgpack")
    (run / "checkpoint.msgpack").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="corrupt"):
        load_policy(run)

    # Exported policies: the policy to fly, whatever the checkpoint holds (garbage, here).
    for name in ("policy.npz", "best_policy.npz", "refined_policy.npz"):
        shutil.copy(tmp_path / "direct.npz", run / name)
        policy, source = load_policy(run)
        assert source == str(run / name)
        np.testing.assert_array_equal(policy(obs), direct(obs))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="not a training run"):
        load_policy(tmp_path / "empty")


def test_the_readme_results_region_is_the_one_generated_from_its_report():
    """Nothing in README.md's results region is typed by hand: regenerated from the stored
    eval/tracking/summary.json (in a copy beside the README, so its links resolve the same) it
    comes out unchanged."""
    from quadjax.report.tables import update_readme

    copy = ROOT / f".readme-check-{os.getpid()}.md"
    try:
        copy.write_text((ROOT / "README.md").read_text())
        update_readme(copy, ROOT / "eval" / "tracking")
        assert copy.read_text() == (ROOT / "README.md").read_text()
    finally:
        copy.unlink(missing_ok=True)
