"""Physical behaviour of the SPEC section 3 model: hover, free fall, the birotor spin,
torque signs per rotor, the gyroscopic term, rotor failure, differentiability, float64."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import CHUNK, alive_of, derivative, simulate, simulate_np

from quadjax.sim import dynamics
from quadjax.sim.params import make_params

P = make_params()
ZERO3 = np.zeros(3)


def _hover_x0(params, failed=-1):
    return np.asarray(dynamics.hover_state(params, jnp.asarray(alive_of(failed))).to_vector(), np.float64)


def test_hover_at_u_h_stays_put():
    u = np.full((2 * CHUNK, 4), float(P.u_hover))  # 2 s
    xs = simulate_np(P, _hover_x0(P), u, ZERO3, np.ones(4))
    drift = np.max(np.linalg.norm(xs[:, :3], axis=-1))
    assert drift < 1e-4, f"hover drifted {drift:.2e} m"
    np.testing.assert_allclose(xs[:, 3:7], np.tile([1.0, 0, 0, 0], (len(xs), 1)), atol=1e-6)
    assert np.max(np.abs(xs[:, 10:13])) < 1e-6
    np.testing.assert_allclose(xs[:, 13:17], float(P.w_hover), rtol=1e-5)


def test_free_fall_matches_quadratic_drag_closed_form():
    """Rotors stopped and commanded to 0: m dv/dt = m g - Cd v|v|, so v = vt tanh(g t / vt),
    z = vt^2 / g ln cosh(g t / vt) with vt = sqrt(m g / Cd)."""
    x0 = _hover_x0(P)
    x0[13:17] = 0.0
    xs = simulate_np(P, x0, np.zeros((CHUNK, 4)), ZERO3, np.ones(4))
    t = np.arange(CHUNK + 1) * P.dt
    g, vt = P.gravity, math.sqrt(P.mass * P.gravity / P.drag)
    z = vt**2 / g * np.log(np.cosh(g * t / vt))
    v = vt * np.tanh(g * t / vt)
    np.testing.assert_allclose(xs[:, 2], z, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(xs[:, 9], v, rtol=1e-5, atol=1e-6)
    assert xs[-1, 2] < 0.5 * g * 1.0**2, "drag slows the fall"
    assert xs[10, 2] == pytest.approx(0.5 * g * 0.1**2, rel=2e-3), "small t: g t^2 / 2"
    np.testing.assert_array_equal(xs[:, 0:2], 0.0)
    np.testing.assert_array_equal(xs[:, 10:17], 0.0)


def test_falls_with_drag_in_a_headwind():
    """With the rotors off, a horizontal wind accelerates the body downwind (drag on v - v_wind)."""
    x0 = _hover_x0(P)
    x0[13:17] = 0.0
    wind = np.array([3.0, -2.0, 0.0])
    xs = simulate_np(P, x0, np.zeros((CHUNK, 4)), wind, np.ones(4))
    vx, vy = xs[1:, 7], xs[1:, 8]
    assert np.all(vx > 0) and np.all(vy < 0) and np.all(vx < 3.0) and np.all(vy > -2.0)
    # dv/dt at rest: Cd * w|w| / m.
    assert xs[1, 7] / P.dt == pytest.approx(P.drag * 9.0 / P.mass, rel=1e-2)


def _birotor(params):
    """Rotor 1 failed, rotor 3 at 0, rotors 2 and 4 at the PWM that carries the weight (golden case u)."""
    u_pair = math.sqrt(params.mass * params.gravity / (2 * params.k_thrust)) / params.w_max
    u = np.zeros((10 * CHUNK, 4))
    u[:, 1] = u[:, 3] = u_pair
    return simulate_np(params, _hover_x0(params, 1), u, ZERO3, alive_of(1))


def test_birotor_spin_settles_at_19_9_rad_s_in_paper():
    xs = _birotor(P)
    r = xs[:, 12]
    assert r[-1] == pytest.approx(19.92, abs=0.01)
    # Steady state of k_yaw r^2 = Q2 + Q4 = (kQ / kT) m g.
    assert r[-1] == pytest.approx(math.sqrt(P.k_torque / P.k_thrust * P.mass * P.gravity / P.k_yaw), abs=0.01)
    assert abs(r[-1] - r[-101]) < 0.01, "settled: less than 0.01 rad/s change over the last second"
    assert r[-1] > 0, "rotors 2 and 4 react with +Q: the body yaws positive"


def test_birotor_spin_grows_without_bound_in_paper_strict():
    strict = make_params("paper_strict")
    r = _birotor(strict)[:, 12]
    slope = (r[1000] - r[500]) / 5.0
    expected = strict.k_torque / strict.k_thrust * strict.mass * strict.gravity / strict.inertia[2]
    assert expected == pytest.approx(14.5, abs=0.05)
    assert slope == pytest.approx(expected, rel=2e-3)
    assert r[-1] > 140.0 and np.all(np.diff(r[50:]) > 0), "no steady state"


# Sign of (roll, pitch, yaw) acceleration when one rotor alone speeds up, from SPEC section 3:
# Mx = dym (T1 - T2 - T3 + T4), My = dxm (T1 + T2 - T3 - T4), Mz = -Q1 + Q2 - Q3 + Q4.
TORQUE_SIGNS = {1: (+1, +1, -1), 2: (-1, +1, +1), 3: (-1, -1, -1), 4: (+1, -1, +1)}


@pytest.mark.parametrize("rotor", [1, 2, 3, 4])
def test_torque_signs_per_rotor(rotor):
    x = _hover_x0(P)
    w_h = float(P.w_hover)
    x[13 + rotor - 1] = 1.1 * w_h
    w_cmd = x[13:17].copy()  # no motor transient
    d = np.asarray(derivative(P, jnp.asarray(x, jnp.float32), jnp.asarray(w_cmd, jnp.float32),
                              jnp.zeros(3), jnp.ones(4)), np.float64)
    dT = P.k_thrust * w_h**2 * (1.21 - 1.0)
    dQ = P.k_torque * w_h**2 * (1.21 - 1.0)
    sx, sy, sz = TORQUE_SIGNS[rotor]
    ixx, iyy, izz = P.inertia
    assert d[10] == pytest.approx(sx * P.arm_y * dT / ixx, rel=1e-4)
    assert d[11] == pytest.approx(sy * P.arm_x * dT / iyy, rel=1e-4)
    assert d[12] == pytest.approx(sz * dQ / izz, rel=1e-4)
    assert d[9] == pytest.approx(-dT / P.mass, rel=1e-3), "extra thrust accelerates up (-z, NED)"
    # The same moment from the rotor's position: r x F with F = (0, 0, -T) in FRD.
    pos = np.asarray(dynamics.rotor_positions(P))[rotor - 1]
    moment = np.cross([pos[0], pos[1], 0.0], [0.0, 0.0, -dT])
    assert np.sign(moment[0]) == sx and np.sign(moment[1]) == sy


def test_positive_roll_acceleration_rolls_the_body_right():
    """Rotor 1 (front-left) and 4 (rear-left) up: positive roll, the right side goes down,
    so the thrust tilts toward +y (east) and the vehicle accelerates east."""
    u = np.full((CHUNK, 4), float(P.u_hover))
    u[:5, 0] += 0.01
    u[:5, 3] += 0.01
    xs = simulate_np(P, _hover_x0(P), u, ZERO3, np.ones(4))
    assert xs[-1, 10] > 0 and xs[-1, 4] > 0, "positive roll rate and quaternion x"
    assert xs[-1, 8] > 0 and xs[-1, 1] > 0, "moves east"


def test_gyroscopic_term_sign():
    """I domega/dt gains I_r W (-q, p, 0) with W = w1 - w2 + w3 - w4."""
    x = _hover_x0(P)
    x[10:13] = (0.3, -0.5, 0.2)
    x[13:17] = (600.0, 500.0, 550.0, 450.0)
    W = 600.0 - 500.0 + 550.0 - 450.0
    args = (jnp.asarray(x, jnp.float32), jnp.asarray(x[13:17], jnp.float32), jnp.zeros(3), jnp.ones(4))
    with_gyro = np.asarray(derivative(P, *args), np.float64)
    without = np.asarray(derivative(P.replace(rotor_inertia=0.0), *args), np.float64)
    diff = with_gyro - without
    ixx, iyy, _ = P.inertia
    assert diff[10] == pytest.approx(P.rotor_inertia * W * 0.5 / ixx, rel=1e-4)  # -I_r W q, q = -0.5
    assert diff[11] == pytest.approx(P.rotor_inertia * W * 0.3 / iyy, rel=1e-4)  # +I_r W p
    assert diff[12] == 0.0
    np.testing.assert_array_equal(diff[:10], 0.0)


@pytest.mark.parametrize("failed", [1, 2, 3, 4])
def test_failed_rotor_is_exactly_zero_whatever_commanded(failed):
    k = failed - 1
    alive = alive_of(failed)
    x0 = _hover_x0(P, failed)
    assert x0[13 + k] == 0.0 and x0[17 + k] == 0.0
    xs = simulate_np(P, x0, np.ones((CHUNK, 4)), np.array([1.0, 2.0, 0.0]), alive)  # full throttle everywhere
    assert np.all(xs[:, 13 + k] == 0.0) and np.all(xs[:, 17 + k] == 0.0)
    assert np.all(xs[1:, 13:17][:, alive > 0] > float(P.w_hover))
    thrust, torque = dynamics.rotor_forces(P, jnp.full(4, 800.0), jnp.asarray(alive, jnp.float32))
    assert float(thrust[k]) == 0.0 and float(torque[k]) == 0.0
    assert np.all(np.asarray(thrust)[alive > 0] > 0)
    # A failed rotor whose speed state is non-zero still produces nothing and does not move.
    x = x0.copy()
    x[13 + k], x[17 + k] = 800.0, 100.0
    d_spin = np.asarray(derivative(P, jnp.asarray(x, jnp.float32), jnp.full(4, 900.0), jnp.zeros(3),
                                   jnp.asarray(alive, jnp.float32)))
    d_stop = np.asarray(derivative(P, jnp.asarray(x0, jnp.float32), jnp.full(4, 900.0), jnp.zeros(3),
                                   jnp.asarray(alive, jnp.float32)))
    np.testing.assert_array_equal(d_spin[:13], d_stop[:13])
    assert d_spin[13 + k] == 0.0 and d_spin[17 + k] == 0.0
    stopped = dynamics.fail_rotors(dynamics.QuadState.from_vector(jnp.asarray(x)), jnp.asarray(alive))
    assert float(stopped.rotor_speed[k]) == 0.0 and float(stopped.rotor_accel[k]) == 0.0


def test_speed_outside_w_min_w_max_is_clipped_for_thrust_and_torque():
    thrust, _ = dynamics.rotor_forces(P, jnp.array([900.0, 1200.0, -50.0, 0.0]), jnp.ones(4))
    t = np.asarray(thrust)
    assert t[1] == pytest.approx(t[0]) and t[2] == 0.0 and t[3] == 0.0
    # The same clip inside the dynamics: rotor speed states beyond the limits act as the limits.
    x = _hover_x0(P)
    x[10:13] = (0.2, -0.1, 0.3)
    beyond, limits = x.copy(), x.copy()
    beyond[13:17] = (1200.0, -40.0, 500.0, 950.0)
    limits[13:17] = (900.0, 0.0, 500.0, 900.0)
    args = (jnp.full(4, 500.0), jnp.zeros(3), jnp.ones(4))
    d_beyond = np.asarray(derivative(P, jnp.asarray(beyond, jnp.float32), *args))
    d_limits = np.asarray(derivative(P, jnp.asarray(limits, jnp.float32), *args))
    np.testing.assert_allclose(d_beyond[:13], d_limits[:13], rtol=1e-6, atol=1e-6)


def _final_z(mass, u):
    params = P.replace(mass=mass)
    x0 = dynamics.hover_state(P).to_vector()
    return simulate(params, x0, u, jnp.zeros(3), jnp.ones(4))[-1, 2]


def test_grad_of_final_position_wrt_mass_matches_finite_differences(x64):
    """Through 100 RK4 steps, at a mass where the vehicle sinks (so drag contributes)."""
    u = jnp.full((CHUNK, 4), float(P.u_hover))
    grad = jax.jit(jax.grad(_final_z))(1.5, u)
    eps = 1e-6
    fd = (_final_z(1.5 + eps, u) - _final_z(1.5 - eps, u)) / (2 * eps)
    assert np.isfinite(float(grad))
    assert float(grad) == pytest.approx(float(fd), rel=1e-7)
    # Without drag z(1 s) = (g - T/m) / 2, dz/dm = T / (2 m^2); drag lowers it.
    no_drag = 1.2 * 9.81 / (2 * 1.5**2)
    assert 0.8 * no_drag < float(grad) < no_drag


def test_float64_under_x64(x64):
    hover = dynamics.hover_state(P)
    assert hover.position.dtype == jnp.float64 and hover.rotor_speed.dtype == jnp.float64
    x0 = hover.to_vector()
    u = jnp.full((CHUNK, 4), float(P.u_hover))
    xs = simulate(P, x0, u, jnp.zeros(3), jnp.ones(4))
    assert xs.dtype == jnp.float64
    # In float64 the exact hover command holds the vehicle to rounding.
    assert float(jnp.max(jnp.abs(xs[:, :3]))) < 1e-10
