"""The relaxed-hover baseline: equilibrium, LQR design, and hover after rotor 1 fails."""

import numpy as np
import pytest

from quadjax.baseline import BaselineConfig, BaselineController, solve_equilibrium
from quadjax.rollout.evaluation import Case, run_cases
from quadjax.sim import dynamics
from quadjax.sim.params import make_params


def _spinning_state(eq):
    return dynamics.QuadState(position=np.zeros(3), quaternion=np.array([1.0, 0, 0, 0]), velocity=np.zeros(3),
                              body_rates=eq.body_rates, rotor_speed=eq.rotor_speed, rotor_accel=np.zeros(4))


def test_two_rotor_equilibrium_matches_the_hand_solution():
    """opposite_ratio 0: rotors 2 and 4 carry the weight, yaw drag balances their torque (SPEC section 3)."""
    p = make_params("paper")
    eq = solve_equilibrium(p, failed_rotor=1, opposite_ratio=0.0)
    w = np.sqrt(p.mass * p.gravity / (2 * p.k_thrust))
    np.testing.assert_allclose(eq.rotor_speed, [0.0, w, 0.0, w], rtol=1e-9, atol=1e-9)
    spin = np.sqrt(2 * p.k_torque * w**2 / p.k_yaw)
    np.testing.assert_allclose(eq.body_rates, [0.0, 0.0, spin], atol=1e-9)
    assert 19.8 < spin < 20.0  # SPEC section 3: 19.9 rad/s


@pytest.mark.parametrize("failed, ratio", [(1, 0.03), (3, 0.02)])
def test_three_rotor_equilibrium_is_at_rest_in_the_full_model(failed, ratio):
    """Checked with the simulator's own derivative: no angular acceleration, weight carried on the spin axis."""
    p = make_params("paper")
    eq = solve_equilibrium(p, failed_rotor=failed, opposite_ratio=ratio)
    assert eq.rotor_speed[failed - 1] == 0.0 and eq.tilt_deg > 0.5
    alive = np.asarray(dynamics.alive_mask(failed - 1))
    d = dynamics.state_derivative(p, _spinning_state(eq), eq.rotor_speed, np.zeros(3), alive)
    np.testing.assert_allclose(np.asarray(d.body_rates), 0.0, atol=1e-4)
    thrust = p.k_thrust * np.sum(eq.rotor_speed**2)
    np.testing.assert_allclose(thrust * -eq.axis[2], p.mass * p.gravity, rtol=1e-6)
    opposite = (failed + 1) % 4
    neighbours = [failed % 4, (failed + 2) % 4]
    np.testing.assert_allclose(eq.rotor_speed[opposite] ** 2, ratio * eq.rotor_speed[neighbours[0]] ** 2,
                               rtol=1e-6)


def test_no_equilibrium_without_yaw_drag():
    """paper_strict (k_yaw = 0): the spin grows without bound (SPEC section 3); the solver says so."""
    with pytest.raises(RuntimeError, match="did not converge"):
        solve_equilibrium(make_params("paper_strict"))


def test_lqr_schedule_is_stable():
    ctrl = BaselineController()
    assert ctrl.closed_loop_radius < 1.0
    assert ctrl.describe()["open_loop_spectral_radius"] >= 1.0  # the reduced attitude needs the feedback
    for k, rate in zip(ctrl.schedule_gains, ctrl.schedule_rates):
        assert np.all(np.isfinite(k)), rate
    with pytest.raises(ValueError, match="failed_rotor"):
        BaselineController(config=BaselineConfig(failed_rotor=5))


def test_baseline_holds_hover_after_rotor_1_fails():
    """SPEC hover, paper preset, 40 s, rotor 1 failed at t = 0, perturbed starts: no crash, small error."""
    run = run_cases(BaselineController(), [Case("hover")], seeds=6, duration_s=40.0, record=1)
    m = run.metrics[0]
    assert m["crashes"] == 0, m
    assert m["rmse_worst"] < 0.1, m
    assert 19.0 < m["yaw_rate_mean"] < 21.0, m  # it settles into the designed spin
    pwm = np.asarray(run.record.pwm)[:, 0]
    assert np.all(pwm[:, 0] == 0.0)  # the failed rotor stays at zero
    assert np.asarray(run.record.position)[-1, 0] == pytest.approx(np.zeros(3), abs=0.1)


def test_relaxed_hover_pwm_measures_the_thrust_margin_on_three_rotors():
    from quadjax.baseline import relaxed_hover_pwm
    from quadjax.sim.randomization import scale_params

    nominal = make_params("paper")
    pwm, ratio = relaxed_hover_pwm(nominal)
    assert 0.6 < pwm < 0.9 and 0.0 <= ratio <= 1.0
    # Heavier and weaker (the mass, kT, kQ and k_yaw of the hardest corners of the robust box):
    # the fastest rotor needs nearly all of w_max.
    corner = scale_params(nominal, {"mass": 1.2, "k_thrust": 0.8, "k_torque": 0.8, "k_yaw": 2.0})
    assert 0.99 < relaxed_hover_pwm(corner)[0] < 1.0
    # On two rotors (ratio 0) each carries m g / 2: PWM^2 >= 2 u_h^2 x 1.2 / 0.8 = 1.01.
    assert relaxed_hover_pwm(scale_params(nominal, {"mass": 1.2, "k_thrust": 0.8}), ratios=(0.0,))[0] > 1.0


HEAVY_CORNER = Case("hover", failed_rotor=1, mass_scale=1.2, inertia_scale=1.2, k_thrust_scale=0.8, k_torque_scale=1.2,
                    motor_tau_scale=0.7, k_yaw_scale=0.5)
"""A corner of the robust box that two rotors cannot carry (mass x1.2, kT x0.8)."""


def test_a_heavy_vehicle_spins_up_on_two_rotors_then_hovers_on_three():
    """Designed on the true vehicle: with three-rotor designs alone it is more than 3 m from
    the goal within 5 s; with two-rotor designs below 12 rad/s (two_rotor_below) it is not."""
    from quadjax.baseline import two_rotor_design_vehicle

    vehicle = HEAVY_CORNER.vehicle(make_params("paper"))
    common = {"failed_rotor": 1, "opposite_ratio": 0.2, "max_tilt_deg": 6.0}
    with pytest.raises(RuntimeError, match="schedule's spin rate 8.0 rad/s"):
        BaselineController(vehicle, BaselineConfig(**common))  # slow spins have no three-rotor design
    spin_up = BaselineController(vehicle, BaselineConfig(schedule=(8.0, 10.0, 28.0, 42.0), two_rotor_below=12.0,
                                                         **common))
    opposite = spin_up.schedule_refs[:, 4 + 2]  # rotor 3, opposite rotor 1
    slow = spin_up.schedule_rates < 12.0
    assert np.all(opposite[slow] == 0.0) and np.all(opposite[~slow] > 0)
    light = two_rotor_design_vehicle(vehicle)
    assert light.mass < vehicle.mass and np.sqrt(light.mass * light.gravity / (2 * light.k_thrust)) < light.w_max
    assert two_rotor_design_vehicle(make_params("paper")) == make_params("paper")  # two rotors carry the nominal one
    three_only = BaselineController(vehicle, BaselineConfig(schedule=(28.0, 42.0), **common))
    crashes = [run_cases(c, [HEAVY_CORNER], seeds=4, duration_s=5.0, record=0).metrics[0]["crashes"]
               for c in (spin_up, three_only)]
    assert crashes == [0, 4]


@pytest.mark.parametrize("value", [-1.0, float("nan"), 25.0])
def test_two_rotor_below_is_checked(value):
    """Negative, NaN, or above the equilibrium spin (19.9 rad/s nominal) is an error that names the field."""
    with pytest.raises(ValueError, match="two_rotor_below"):
        BaselineController(make_params("paper"), BaselineConfig(two_rotor_below=value))
