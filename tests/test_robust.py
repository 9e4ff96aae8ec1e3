"""Robust task (issue 7): domain randomisation, failures mid-flight, chosen resets, scenarios."""

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.agents.config import load_preset
from quadjax.cli.scenarios import main
from quadjax.inference import Policy
from quadjax.report.scenarios import SCENARIOS, robust_targets, scenario_cases
from quadjax.rollout.evaluation import Case, numpy_controller, run_cases
from quadjax.sim.params import make_params
from quadjax.sim.randomization import (
    PARAM_SCALE_RANGES,
    UPSET_START,
    param_corners,
    parse_vehicle_label,
    randomize_params,
)
from quadjax.task.env import EnvConfig, QuadrotorEnv

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "policies" / "paper_hover.npz"


def _scales(vehicles, nominal) -> dict[str, np.ndarray]:
    out = {}
    for name in PARAM_SCALE_RANGES:
        got = np.stack(vehicles.inertia, -1) if name == "inertia" else np.asarray(getattr(vehicles, name))
        ref = np.asarray(nominal.inertia) if name == "inertia" else getattr(nominal, name)
        out[name] = got / ref
    return out


def test_randomize_params_stays_in_its_box_and_fills_it():
    nominal = make_params("paper")
    vehicles = jax.vmap(randomize_params, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(0), 2000), nominal)
    for name, scale in _scales(vehicles, nominal).items():
        lo, hi = PARAM_SCALE_RANGES[name]
        if name == "inertia":  # one factor for the three axes
            np.testing.assert_allclose(scale[:, 0], scale[:, 2], rtol=1e-6)
            scale = scale[:, 0]
        assert lo - 1e-6 <= scale.min() < lo + 0.05 * (hi - lo), name
        assert hi - 0.05 * (hi - lo) < scale.max() <= hi + 1e-6, name
    # Independent draws: mass and kT factors are not correlated.
    s = _scales(vehicles, nominal)
    assert abs(np.corrcoef(s["mass"], s["k_thrust"])[0, 1]) < 0.1
    # Fields outside the box stay nominal.
    np.testing.assert_allclose(np.asarray(vehicles.w_max), nominal.w_max, rtol=1e-7)
    np.testing.assert_allclose(np.asarray(vehicles.arm_x), nominal.arm_x, rtol=1e-7)


def test_corner_fraction_draws_that_share_of_vehicles_at_the_box_corners():
    nominal = make_params("paper")
    keys = jax.random.split(jax.random.PRNGKey(1), 2000)
    draw = jax.vmap(randomize_params, in_axes=(0, None, None))
    s = _scales(draw(keys, nominal, 0.3), nominal)
    s["inertia"] = s["inertia"][:, 0]
    at_end = {n: np.isclose(v, PARAM_SCALE_RANGES[n][0]) | np.isclose(v, PARAM_SCALE_RANGES[n][1])
              for n, v in s.items()}
    corner = np.all(np.stack(list(at_end.values())), axis=0)
    assert 0.26 < corner.mean() < 0.34
    # A corner vehicle has every factor at an end (never a mix), both ends of each drawn equally often.
    assert not np.any(np.any(np.stack(list(at_end.values())), axis=0) & ~corner)
    for name, lo_hi in PARAM_SCALE_RANGES.items():
        assert 0.4 < np.isclose(s[name][corner], lo_hi[1]).mean() < 0.6, name
    # The uniform draws are those of corner_fraction 0, the default.
    plain = _scales(draw(keys, nominal, 0.0), nominal)
    np.testing.assert_allclose(plain["mass"][~corner], s["mass"][~corner], rtol=1e-6)
    assert not np.any(np.isclose(plain["mass"], 0.8) | np.isclose(plain["mass"], 1.2))
    # ... which are the draws from before corner_fraction existed: one uniform per field from split(key, 6).
    mass_key = jax.vmap(lambda k: jax.random.split(k, len(PARAM_SCALE_RANGES))[0])(keys)
    np.testing.assert_array_equal(plain["mass"] * 1.2, np.asarray(nominal.mass * jax.vmap(
        lambda k: jax.random.uniform(k, (), minval=0.8, maxval=1.2))(mass_key)))


def test_corner_high_sets_how_often_each_factor_sits_at_its_high_end():
    nominal = make_params("paper")
    keys = jax.random.split(jax.random.PRNGKey(2), 2000)
    bias = {"mass": 0.2, "k_yaw": 0.9}
    s = _scales(jax.vmap(lambda k: randomize_params(k, nominal, 1.0, bias))(keys), nominal)
    s["inertia"] = s["inertia"][:, 0]
    for name, (lo, hi) in PARAM_SCALE_RANGES.items():
        assert np.all(np.isclose(s[name], lo) | np.isclose(s[name], hi)), name
        share = np.isclose(s[name], hi).mean()
        assert abs(share - bias.get(name, 0.5)) < 0.04, (name, share)
    # The unbiased factors are drawn exactly as without corner_high.
    plain = _scales(jax.vmap(lambda k: randomize_params(k, nominal, 1.0))(keys), nominal)
    np.testing.assert_array_equal(plain["k_torque"], s["k_torque"])
    with pytest.raises(ValueError, match="corner_high names 'drag'"):
        randomize_params(keys[0], nominal, 1.0, {"drag": 0.5})
    with pytest.raises(ValueError, match=r"corner_high\['mass'\] must be a probability"):
        randomize_params(keys[0], nominal, 1.0, {"mass": 1.5})


def _drawn_mass(config, n: int) -> np.ndarray:
    """The masses of `n` vehicles drawn by `config`'s randomiser: what the trainer gives its env,
    whose reset draws each episode's vehicle from it (test_robust_preset_draws_what_the_issue_asks)."""
    draw = jax.jit(jax.vmap(config.vehicle.randomizer(), in_axes=(0, None)))
    return np.asarray(draw(jax.random.split(jax.random.PRNGKey(0), n), make_params("paper")).mass)


def test_param_corner_fraction_config_reaches_the_randomizer_and_is_checked():
    config = load_preset("robust").replace(**{"vehicle.corner_fraction": 1.0})
    scale = _drawn_mass(config, 16) / 1.2
    assert np.all(np.isclose(scale, 0.8) | np.isclose(scale, 1.2)) and len(set(scale.tolist())) == 2
    assert load_preset("paper_hover").vehicle.randomizer() is None
    with pytest.raises(ValueError, match=r"vehicle\.corner_fraction"):
        config.replace(**{"vehicle.corner_fraction": 1.5}).validate()
    with pytest.raises(ValueError, match=r"vehicle\.corner_fraction needs vehicle\.randomize"):
        load_preset("paper_hover").replace(**{"vehicle.corner_fraction": 0.5}).validate()
    # vehicle.corner_high, in PARAM_SCALE_RANGES order, reaches the randomiser.
    low_mass = config.replace(**{"vehicle.corner_high": (0.0, 0.5, 0.5, 0.5, 0.5, 0.5)})
    np.testing.assert_allclose(_drawn_mass(low_mass, 16), 0.8 * 1.2, rtol=1e-6)
    for bad in ((0.5,) * 5, (0.5,) * 5 + (1.2,)):
        with pytest.raises(ValueError, match=r"vehicle\.corner_high.*mass, inertia, k_thrust"):
            config.replace(**{"vehicle.corner_high": bad}).validate()
    with pytest.raises(ValueError, match=r"vehicle\.corner_high.*no effect"):
        load_preset("robust").replace(**{"vehicle.corner_high": (0.5,) * 6}).validate()


def test_corner_spread_draws_corner_vehicles_near_their_corner():
    nominal = make_params("paper")
    keys = jax.random.split(jax.random.PRNGKey(3), 2000)
    bias = {"mass": 0.9, "k_thrust": 0.1}
    near = _scales(jax.jit(jax.vmap(lambda k: randomize_params(k, nominal, 1.0, bias, 0.25)))(keys), nominal)
    exact = _scales(jax.jit(jax.vmap(lambda k: randomize_params(k, nominal, 1.0, bias)))(keys), nominal)
    for s in (near, exact):
        s["inertia"] = s["inertia"][:, 0]  # one factor for the three axes
    for name, (lo, hi) in PARAM_SCALE_RANGES.items():
        got, high = near[name], np.isclose(exact[name], hi)
        # Each factor lies within a quarter of its range from the end drawn (the same end as
        # with no spread), and fills that quarter.
        inward = np.where(high, hi - got, got - lo) / (hi - lo)
        assert inward.min() >= -1e-6 and inward.max() <= 0.25 + 1e-6, name
        assert inward.max() > 0.24 and inward.min() < 0.01 and 0.1 < inward.mean() < 0.15, name
    assert 0.87 < np.isclose(exact["mass"], 1.2).mean() < 0.93
    config = load_preset("robust").replace(**{"vehicle.corner_fraction": 1.0, "vehicle.corner_spread": 0.25})
    mass = _drawn_mass(config, 64) / 1.2
    assert np.all((mass <= 0.9 + 1e-6) | (mass >= 1.1 - 1e-6)) and len(set(mass.tolist())) > 30
    with pytest.raises(ValueError, match=r"vehicle\.corner_spread.*in \[0, 0.5\]"):
        config.replace(**{"vehicle.corner_spread": 0.6}).validate()
    with pytest.raises(ValueError, match=r"vehicle\.corner_spread.*no effect"):
        load_preset("robust").replace(**{"vehicle.corner_spread": 0.2}).validate()


def test_vehicle_labels_read_back_as_the_scales_of_their_cases():
    for corner in param_corners()[::9]:
        case = Case("hover", failed_rotor=1, **{f"{name}_scale": value for name, value in corner.items()})
        assert parse_vehicle_label(case.label) == corner  # the report's label, "hover_rotor1_" and all
    assert parse_vehicle_label("kT0.8_tau1.3") == {**dict.fromkeys(PARAM_SCALE_RANGES, 1.0), "k_thrust": 0.8,
                                                   "motor_tau": 1.3}
    with pytest.raises(ValueError, match="'hover_rotor1' names no factor"):
        parse_vehicle_label("hover_rotor1")
    with pytest.raises(ValueError, match="kT 0.5 is outside the randomisation range \\[0.8, 1.2\\]"):
        parse_vehicle_label("mass1.2_kT0.5")
    with pytest.raises(ValueError, match="'kQ1.2.1' is not kQ and a number"):
        parse_vehicle_label("kQ1.2.1")


def test_param_focus_draws_the_named_vehicles_for_its_share():
    nominal = make_params("paper")
    light = "mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5"
    heavy = "mass1.2_inertia0.8_kT1.2_kQ1.2_tau0.7_kyaw0.5"
    config = load_preset("robust").replace(**{"vehicle.corner_fraction": 0.3, "vehicle.focus": (light, heavy),
                                              "vehicle.focus_fraction": 0.4})
    config.validate()
    keys = jax.random.split(jax.random.PRNGKey(4), 2000)
    s = _scales(jax.vmap(config.vehicle.randomizer(), in_axes=(0, None))(keys, nominal), nominal)
    s["inertia"] = s["inertia"][:, 0]
    rows = np.stack([s[name] for name in PARAM_SCALE_RANGES], -1)
    named = [np.all(np.isclose(rows, [parse_vehicle_label(lab)[n] for n in PARAM_SCALE_RANGES]), -1)
             for lab in (light, heavy)]
    assert 0.17 < named[0].mean() < 0.23 and 0.17 < named[1].mean() < 0.23  # 0.4 of them, half each
    # The others are drawn as without the focus (the same keys give the same vehicles).
    plain_config = load_preset("robust").replace(**{"vehicle.corner_fraction": 0.3})
    plain = _scales(jax.vmap(plain_config.vehicle.randomizer(), in_axes=(0, None))(keys, nominal), nominal)
    others = ~(named[0] | named[1])
    np.testing.assert_array_equal(plain["mass"][others], s["mass"][others])
    assert 0.55 < others.mean() < 0.65
    for bad, match in (({"vehicle.focus_fraction": 1.5}, r"vehicle\.focus_fraction must be in \[0, 1\]"),
                       ({"vehicle.focus": ()}, r"vehicle\.focus_fraction draws from vehicle\.focus, which is empty"),
                       ({"vehicle.focus_fraction": 0.0}, r"vehicle\.focus has no effect"),
                       ({"vehicle.focus": (light, "mass2")}, r"vehicle\.focus has a label it cannot read.*mass 2")):
        with pytest.raises(ValueError, match=match):
            config.replace(**bad).validate()
    with pytest.raises(ValueError, match=r"vehicle\.focus_fraction needs vehicle\.randomize"):
        load_preset("paper_hover").replace(**{"vehicle.focus": (light,), "vehicle.focus_fraction": 0.5}).validate()


def test_param_corners_are_the_64_distinct_corners():
    corners = param_corners()
    assert len(corners) == 64 and len({tuple(c.values()) for c in corners}) == 64
    for c in corners:
        assert all(c[n] in PARAM_SCALE_RANGES[n] for n in PARAM_SCALE_RANGES)


def test_reset_to_keeps_the_other_draws_of_reset():
    env = QuadrotorEnv(EnvConfig(failed_rotors=(1, 2, 3, 4), trajectories=("hover", "random"), wind_range=(0, 3)))
    # The three resets in one program (three programs would compile three resets).
    draws = jax.jit(lambda k: (env.reset(k), env.reset_to(k),
                               env.reset_to(k, failed_rotor=3, wind_level=1.5, trajectory_kind=0)))
    base, same, fixed = draws(jax.random.PRNGKey(7))
    for a, b in zip(jax.tree.leaves(base), jax.tree.leaves(same), strict=True):
        np.testing.assert_array_equal(a, b)
    assert int(fixed.info["failed_rotor"]) == 3 and float(fixed.info["wind_level"]) == 1.5
    assert fixed.pipeline_state.pwm[2] == 0 and fixed.pipeline_state.quad.rotor_speed[2] == 0
    np.testing.assert_array_equal(fixed.pipeline_state.quad.quaternion, base.pipeline_state.quad.quaternion)
    np.testing.assert_array_equal(fixed.info["wind_direction"], base.info["wind_direction"])


def test_upset_start_draws_large_states_with_consistent_motors():
    params = make_params("paper")
    env = QuadrotorEnv(EnvConfig(failed_rotors=(2,)), params)
    # The upset starts and the nominal ones of the same keys, in one program.
    draws = jax.jit(jax.vmap(lambda k: (env.reset_to(k, start=UPSET_START), env.reset(k))))
    states, nominal = draws(jax.random.split(jax.random.PRNGKey(1), 500))
    quad, pwm = states.pipeline_state.quad, np.asarray(states.pipeline_state.pwm)
    tilt = np.degrees(2 * np.arccos(np.clip(np.abs(np.asarray(quad.quaternion)[:, 0]), 0, 1)))
    assert 25.0 < tilt.max() <= 30.0 + 1e-3
    assert 1.8 < np.abs(np.asarray(quad.body_rates)).max() <= 2.0
    assert 0.9 < np.abs(np.asarray(quad.velocity)).max() <= 1.0
    live = np.delete(pwm, 1, axis=1)
    assert np.all(pwm[:, 1] == 0) and 0.04 < np.abs(live - float(params.u_hover)).max() <= 0.05 + 1e-6
    np.testing.assert_allclose(np.asarray(quad.rotor_speed), pwm * params.w_max, rtol=1e-5, atol=1e-3)
    # Without noise the start is SPEC's: all live rotors exactly at hover.
    np.testing.assert_array_equal(np.asarray(nominal.pipeline_state.pwm)[:, 0], np.float32(params.u_hover))


def test_robust_preset_draws_what_the_issue_asks():
    config = load_preset("robust")
    assert config.task.failed_rotors == (1, 2, 3, 4) and config.task.wind_range == (0.0, 5.0)
    assert config.vehicle.randomize
    assert config.task.start == UPSET_START
    assert "random" in config.task.trajectories and "hover" in config.task.trajectories
    # The preset's randomiser reaches the env: every episode's reset draws its own vehicle.
    env = QuadrotorEnv(config.task, make_params("paper"), randomize_params=config.vehicle.randomizer())
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 64))
    assert len(np.unique(np.asarray(states.info["params"].mass))) == 64
    assert set(np.asarray(states.info["failed_rotor"]).tolist()) == {1, 2, 3, 4}
    with pytest.raises(ValueError, match=r"vehicle\.randomize must be true or false"):
        config.replace(**{"vehicle.randomize": "yes"}).validate()


def test_case_scales_rotor_and_start():
    p = make_params("paper")
    case = Case("hover", k_yaw_scale=2.0, motor_tau_scale=0.7, k_torque_scale=1.2, failed_rotor=3, start="upset")
    v = case.vehicle(p)
    assert v.k_yaw == pytest.approx(2 * p.k_yaw) and v.motor_tau == pytest.approx(0.7 * p.motor_tau)
    assert v.k_torque == pytest.approx(1.2 * p.k_torque) and v.mass == p.mass
    assert case.label == "hover_rotor3_upset_kQ1.2_tau0.7_kyaw2"
    with pytest.raises(ValueError, match="failed_rotor"):
        Case("hover", failed_rotor=5)
    with pytest.raises(ValueError, match="start"):
        Case("hover", start="sideways")


def test_run_cases_flies_each_case_with_its_own_rotor_and_start():
    policy = Policy.load(SHIPPED)
    cases = [Case("hover", failed_rotor=2, start="upset"), Case("hover", failed_rotor=0), Case("hover")]
    assert cases[1].label == "hover_nofailure"
    run = run_cases(numpy_controller(policy), cases, seeds=3, duration_s=0.5, record=3, failed_rotor=1)
    assert list(run.record.failed_rotor) == [2] * 3 + [0] * 3 + [1] * 3  # 0: no rotor fails, not the run's
    pwm0 = np.asarray(run.record.pwm)[0]
    assert np.all(pwm0[0:3, 1] == 0) and np.all(pwm0[3:6] > 0.5) and np.all(pwm0[6:9, 0] == 0)
    with pytest.raises(ValueError, match=r"Case.failed_rotor must be 1..4 \(or 0: no failure; or None"):
        Case("hover", failed_rotor=5)
    rates0 = np.abs(np.asarray(run.record.body_rates)[0])
    assert rates0[0:3].max() > 0.25 >= rates0[3:9].max()  # only the upset case starts beyond SPEC's rates


def test_scenarios_cover_the_issue():
    assert len(SCENARIOS["corners"]) == 64 and {c.failed_rotor for c in SCENARIOS["rotors"]} == {1, 2, 3, 4}
    assert [c.wind_level for c in SCENARIOS["wind"]] == [0, 1, 2, 3, 4, 5]
    assert all(c.start == "upset" for c in SCENARIOS["upset"])
    assert len(scenario_cases()) == len({c.label for s in SCENARIOS.values() for c in s})
    with pytest.raises(ValueError, match="unknown scenario"):
        scenario_cases(["paper", "loops"])


def _fake_results(crash_case: str | None = None, rmse: float = 0.05, ratio: float = 1.1) -> dict:
    names = ("rotors", "upset", "wind", "corners", "paper")
    results = {"scenarios": {n: [c.label for c in SCENARIOS[n]] for n in names}, "controllers": {}}
    for ctrl, scale in (("robust", ratio), ("paper", 1.0)):
        metrics = {}
        for c in scenario_cases(names):
            crashed = c.label == crash_case and ctrl == "robust"
            metrics[c.label] = {"crashes": int(crashed), "rmse_worst": float("inf") if crashed else rmse,
                                "rmse_mean": 0.1 * scale}
        results["controllers"][ctrl] = {"metrics": metrics}
    return results


def test_robust_targets_pass_and_fail_on_the_right_figures():
    ok = robust_targets(_fake_results(), "robust", "paper")
    assert len(ok) == 6 and all(t["passed"] for t in ok)
    failed = {t["criterion"]: t for t in robust_targets(_fake_results("saddle_wind5_rotor1", 0.12, 1.3), "robust",
                                                           "paper") if not t["passed"]}
    assert len(failed) == 4  # hover rmse (rotors, corners), the wind crash, the paper ratio
    assert any("saddle_wind5_rotor1" in t["figure"] for t in failed.values())
    assert any("1.30" in t["figure"] for t in failed.values())
    # The corners figure counts the corners that crash, those flown above the bound and those within it.
    results = _fake_results("hover_rotor1_mass0.8_inertia0.8_kT0.8_kQ0.8_tau0.7_kyaw0.5")
    results["controllers"]["robust"]["metrics"]["hover_rotor1_mass1.2_inertia1.2_kT1.2_kQ1.2_tau1.3_kyaw2"][
        "rmse_worst"] = 0.12
    corner = next(t for t in robust_targets(results, "robust") if "corner" in t["criterion"])
    assert corner["figure"].startswith("1 of 64 corners crash, 1 flies above 0.1 m, 62 within; worst inf m")
    assert not corner["passed"]


def test_scenarios_cli_plumbing(tmp_path, capsys):
    out = tmp_path / "report"
    rc = main(["--policy", f"shipped={SHIPPED}", "--scenarios", "rotors,upset", "--seeds", "2", "--duration", "5.5",
               "--no-baseline", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    summary = json.loads((out / "scenarios.json").read_text())
    assert len(summary["controllers"]["shipped"]["metrics"]) == 12
    report = (out / "scenarios.md").read_text()
    assert "hover_rotor3_upset" in report and "no crash in upset recovery" in report
    assert main(["--policy", str(SHIPPED), "--scenarios", "loops"]) == 2
    assert "unknown scenario" in capsys.readouterr().err
    # a policy named "baseline" would silently be replaced by the classical controller
    assert main(["--policy", f"baseline={SHIPPED}", "--out", str(tmp_path / "b")]) == 2
    assert "the name 'baseline' is the classical controller's" in capsys.readouterr().err


@pytest.mark.parametrize("rotor", [2, 3, 4])
def test_each_failed_rotor_is_rotor_1_in_a_mirror_or_a_half_turn(rotor):
    """The dynamics of rotor k failed, mapped by quadjax.task.symmetry, are those of rotor 1 failed."""
    from quadjax.sim import dynamics
    from quadjax.task.env import observation
    from quadjax.task.symmetry import MIRRORS, PERMUTATIONS, action_from_rotor1, observation_to_rotor1, state_to_rotor1

    params = make_params("paper")
    step = jax.jit(dynamics.rk4_step)
    rng = np.random.default_rng(rotor)
    alive = np.ones(4, np.float32)
    alive[rotor - 1] = 0
    q = rng.normal(size=4)
    q[0] += 5
    q /= np.linalg.norm(q)
    real = dynamics.QuadState(position=jnp.asarray(rng.normal(size=3)), quaternion=jnp.asarray(q),
                              velocity=jnp.asarray(rng.normal(size=3)),
                              body_rates=jnp.asarray(rng.normal(size=3) + [0, 0, 15.0]),
                              rotor_speed=jnp.asarray((500 + 40 * rng.normal(size=4)) * alive),
                              rotor_accel=jnp.zeros(4))
    real = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), real)
    mapped = state_to_rotor1(real, rotor)
    wind = rng.normal(size=3).astype(np.float32)
    perm = list(PERMUTATIONS[rotor])
    for _ in range(50):
        u = (0.58 + 0.1 * rng.normal(size=4)).astype(np.float32)
        real = step(params, real, jnp.asarray(u * params.w_max), jnp.asarray(wind), jnp.asarray(alive))
        mapped = step(params, mapped, jnp.asarray(u[perm] * params.w_max), jnp.asarray(np.diag(MIRRORS[rotor]) * wind),
                      jnp.asarray([0.0, 1, 1, 1]))
    np.testing.assert_allclose(state_to_rotor1(real, rotor).to_vector(), mapped.to_vector(), rtol=2e-4, atol=2e-4)
    assert float(jnp.linalg.norm(real.position - mapped.position)) > 0.1  # the maps are not the identity here
    # The observation maps the same way, and actions map back by the inverse permutation.
    goal = jnp.asarray([0.3, -0.2, 0.1], jnp.float32)
    pwm = jnp.asarray(np.random.default_rng(0).uniform(0.4, 0.7, 4) * alive, jnp.float32)
    obs = observation(real, goal, pwm)
    expected = observation(state_to_rotor1(real, rotor), goal * jnp.asarray(np.diag(MIRRORS[rotor]), jnp.float32),
                           pwm[jnp.asarray(perm)])
    np.testing.assert_allclose(observation_to_rotor1(obs, rotor), expected, atol=1e-5)
    a = jnp.asarray([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(action_from_rotor1(a, rotor)[jnp.asarray(perm)], a)


def test_distillation_regresses_the_student_onto_the_symmetric_teacher():
    from quadjax.agents.distill import DistillConfig, make_distiller
    from quadjax.agents.refine import policy_action_fn

    task = load_preset("any_rotor_hover")
    teacher_policy = Policy.load(SHIPPED)
    teacher = policy_action_fn(teacher_policy)
    mean, std = jnp.asarray(teacher_policy.obs_mean), jnp.asarray(teacher_policy.obs_std)
    # The JAX teacher is the exported policy as the NumPy inference module runs it.
    obs = np.asarray(jax.jit(jax.vmap(QuadrotorEnv(task.task).reset))(jax.random.split(jax.random.PRNGKey(3), 8)).obs)
    np.testing.assert_allclose(np.asarray(jax.jit(teacher)(obs)), teacher_policy(obs), atol=1e-5)
    # The teacher drives throughout (beta stays near 1): the student must fit its actions there.
    config = DistillConfig(iterations=300, num_envs=16, buffer_size=9600, batch_size=64, chunk=50,
                           beta_iterations=100_000, student_hidden=(32, 32), lr=3e-3)
    env = QuadrotorEnv(task.task, make_params("paper"))
    student, init, chunk = make_distiller(task, config, env, teacher, mean, std)
    start = init(jax.random.PRNGKey(0))
    first = jax.tree.map(jnp.copy, start.student)  # chunk donates its input
    state = start
    for _ in range(6):
        state, metrics = chunk(state)
    assert int(state.iterations) == 300 and float(metrics["beta"]) > 0.99
    # On every teacher-labelled state it was trained on (the buffer holds them all), it moved toward the teacher.
    obs, target = state.obs, state.target

    def error(params):
        return float(jnp.mean(jnp.sum((jnp.tanh(student.apply(params, (obs - mean) / std)[0]) - target) ** 2, -1)))

    assert error(state.student) < 0.6 * error(first), (error(state.student), error(first))
    with pytest.raises(ValueError, match="buffer_size"):
        DistillConfig(num_envs=16, buffer_size=100)


def test_distillation_carries_a_teacher_memory_and_resets_it_with_the_episode():
    """A teacher with memory (a `Controller`, like the baseline) keeps it per vehicle across
    steps and starts afresh when the vehicle's episode restarts: a teacher that counts its
    steps labels every state with the step's index within its own episode, never beyond."""
    from quadjax.agents.distill import DistillConfig, make_distiller

    length = 30

    class StepCounter:
        def init(self, num):
            return jnp.zeros((num,), jnp.float32)

        def step(self, count, obs):
            return jnp.broadcast_to((count / 100.0)[:, None], (obs.shape[0], 4)), count + 1.0

    task = load_preset("any_rotor_hover")
    env = QuadrotorEnv(dataclasses.replace(task.task, episode_length=length), make_params("paper"))
    mean, std = jnp.zeros(22), jnp.ones(22)
    config = DistillConfig(iterations=50, num_envs=8, steps_per_iteration=2, buffer_size=800, batch_size=16,
                           chunk=50, beta_iterations=100_000, student_hidden=(8,))
    _, init, chunk = make_distiller(task, config, env, StepCounter(), mean, std)
    state, _ = chunk(init(jax.random.PRNGKey(0)))
    labels = np.unique(np.round(np.asarray(state.target[:, 0]) * 100.0).astype(int))
    # 100 steps of each vehicle: more than three 30-step episodes, so each index 0..29 is seen.
    np.testing.assert_array_equal(labels, np.arange(length))


def test_shipped_robust_policy_recovers_from_upsets_and_flies_the_windy_saddle():
    """policies/robust.npz through the NumPy inference module (a short version of the
    scenarios report, eval/scenarios): a failure mid-flight with each rotor, the saddle
    in 5 m/s wind, and four corners of the randomisation box that its focus stages (16-29)
    taught it, without a crash and within 0.1 m: two heavy ones with low inertia and slow motors
    (mass, kT x1.2, inertia x0.8, tau x1.3, k_yaw x0.5, kQ x1.2 or x0.8: 100 and 6 of 100 flights
    crashed before), and the light twin of the first (mass, kT x0.8, inertia x1.2, kQ x1.2,
    k_yaw x0.5) with fast motors (tau x0.7: every flight crashed before stage 16) and with slow
    ones (tau x1.3: every flight crashed before stage 21, stage 20's file crashes it within these
    10 s, and stage 26's flew it at 0.219 m over 40 s)."""
    policy = Policy.load(ROOT / "policies" / "robust.npz")
    heavy = [Case("hover", mass_scale=1.2, inertia_scale=0.8, k_thrust_scale=1.2, k_torque_scale=k_torque,
                  motor_tau_scale=1.3, k_yaw_scale=0.5) for k_torque in (1.2, 0.8)]
    light = [Case("hover", mass_scale=0.8, inertia_scale=1.2, k_thrust_scale=0.8, k_torque_scale=1.2,
                  motor_tau_scale=motor_tau, k_yaw_scale=0.5) for motor_tau in (0.7, 1.3)]
    cases = ([Case("hover", failed_rotor=k, start="upset") for k in (1, 2, 3, 4)]
             + [Case("saddle", 5.0, failed_rotor=1)] + heavy + light)
    run = run_cases(numpy_controller(policy), cases, seeds=6, duration_s=10.0, record=0, seed=7)
    assert [m["crashes"] for m in run.metrics] == [0] * len(cases), [c.label for c in run.cases]
    assert max(m["rmse_worst"] for m in run.metrics[:4]) < 0.15
    assert max(m["rmse_worst"] for m in run.metrics[5:]) <= 0.1, [m["rmse_worst"] for m in run.metrics[5:]]


def test_distill_cli_names_bad_inputs(tmp_path, capsys):
    from quadjax.cli.distill import main as distill_main

    common = ["--preset", "robust", "--out", str(tmp_path / "out")]
    with pytest.raises(SystemExit) as exit_info:
        distill_main(["--teacher", "baseline", "--distill.student-hidden", "wide", *common])
    assert exit_info.value.code == 2 and "--distill.student-hidden" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:  # DistillConfig checks its fields as tyro builds it
        distill_main(["--teacher", "baseline", "--distill.student-hidden", "0", *common])
    err = " ".join(capsys.readouterr().err.split())
    assert exit_info.value.code == 2 and "distill.student_hidden must be one or more positive widths" in err
    assert distill_main(["--teacher", "baseline", "--preset", "robust"]) == 2
    assert "--out required" in capsys.readouterr().err
    assert distill_main(["--policy", "policies/paper_hover.npz", *common]) == 2  # the other commands' name
    assert "--teacher required; the policy to distil is --teacher" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        distill_main(["--preset", "robust", "--help"])
    text = " ".join(capsys.readouterr().out.translate({ord(c): " " for c in "│╭╮╰╯─"}).split())
    assert exit_info.value.code == 0 and text.startswith("usage: python -m quadjax distill")
    assert "--distill.student-hidden [INT [INT ...]]" in text and "--teacher TEACHER" in text
    assert "(default: 0.0 5.0)" in text.split("--task.wind-range")[1]  # the robust preset's wind
    with np.load(SHIPPED, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    strict = tmp_path / "strict.npz"
    np.savez(strict, **{**arrays, "preset": np.asarray("paper_strict")})
    assert distill_main(["--teacher", str(strict), *common]) == 2
    assert "trained on parameter preset 'paper_strict'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
