"""Cross-check of quadjax's rigid body against MuJoCo, and of the MJCF model itself.

How the comparison is set up:

1. Thrusts. quadjax's full model (`paper` preset, motors included, float64) flies a
   2 s random PWM walk (SPEC section 3: u <- clip(u + 0.05 U(-1, 1), 0, 1) from u_h),
   with one rotor failed or none. Rotor speeds change within a 0.01 s step, so each
   step's thrust T_i is taken as the mean of kT clip(w_i)^2 at the start and end of the
   step, and held constant over that step (piecewise constant).
2. Both simulators then fly the same piecewise-constant thrusts from hover:
   - MuJoCo: `data.ctrl = T`, integrator RK4 with quadjax's substep dt / num_substeps.
   - quadjax: `rk4_step` with rotor speeds set to sqrt(T / kT), rotor rates 0 and
     w_cmd equal to that speed, so the motor ODE is exactly at rest
     (tau^2 w'' = w_cmd - w - 2 zeta tau w' = 0) and the thrust is T all step long.
   MuJoCo has no translational drag, yaw drag or rotor gyroscopic term, so the
   quadjax parameters of this comparison set Cd = 0, k_yaw = 0 and I_r = 0 (they
   are not re-created in MuJoCo through xfrc_applied); everything else (mass,
   inertia, arms, kQ/kT, gravity, frames, quaternion convention) is compared.
3. MuJoCo's free-joint qpos is [p, q (w, x, y, z)] and its qvel [v world, omega body]
   (checked directly in `test_frames_and_actuator_wrench`), the quadjax layout, so
   states are compared component by component, the quaternion up to sign.

What limits the agreement (measured, 2 s walk with rotor 1 failed, which tumbles at
up to 170 rad/s in roll and pitch): both integrators are 4th order but differ in the
quaternion update. quadjax applies RK4 to the quaternion components and renormalises;
MuJoCo integrates it on the rotation group (exponential map), which is exact for a
constant rate. At fast rotation quadjax's truncation error dominates: against a
512-substep solution, at the default 2 substeps quadjax is off by 4.3e-3 m and 3.1e-2
in q after 2 s, MuJoCo by 1.4e-6 m and 1.6e-6. The difference scales as h^4
(x16 per halving of h, measured from 2 to 512 substeps, down to 1e-12), so a
model difference would show as a floor; there is none. Body rates agree at
any step size: with body-fixed forces and no drag the rotational dynamics do not
depend on the orientation, and both integrate the same ODE for omega (agreement
below 1e-12 rad/s at any step).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco  # a core dependency: a broken install must fail here, not skip the cross-check
import numpy as np
import pytest

from quadjax.report import mjcf
from quadjax.sim import dynamics as dyn
from quadjax.sim.params import QuadParams, make_params

NUM_STEPS = 200  # 2 s at dt = 0.01 s

# name: (failed rotor index 0..3 or -1, parameter overrides, seed)
CASES = {
    "rotor1_failed": (0, {}, 0),
    "no_failure": (-1, {}, 1),
    # Anisotropic inertia (omega x I omega is non-zero), unequal arms, other mass and kQ:
    # checks that model_xml carries every parameter.
    "rotor3_failed_variant": (
        2,
        dict(mass=1.3, inertia=(0.0123, 0.015, 0.0224), arm_x=0.14, arm_y=0.18, k_torque=2.0e-7, motor_height=0.07),
        2,
    ),
}

# Fine-step comparison: 64 substeps (h = 1.5625e-4 s). Measured max |quadjax - MuJoCo| over 2 s:
#   rotor1_failed:          p 4.5e-9 m, q 3.3e-8, v 1.4e-8 m/s, omega 7.8e-13 rad/s
#   no_failure:             p 3.1e-10 m, q 1.8e-9, v 1.2e-9 m/s, omega 3.3e-13 rad/s
#   rotor3_failed_variant:  p 1.1e-11 m, q 3.4e-11, v 4.4e-11 m/s, omega 1.6e-13 rad/s
# p, q, v: quadjax's O(h^4) quaternion truncation error (see the module docstring); the
# tolerances leave a factor of 20 to 30 over the worst case. omega: float64 rounding
# accumulated over 12,800 substeps at rates up to 170 rad/s; the tolerance leaves a factor
# of 100. For scale, a wrong sign of any torque, a wrong inertia or a body-frame/world-frame
# mix-up gives differences of order 1 here.
FINE_SUBSTEPS = 64
FINE_TOL = dict(position=1e-7, quaternion=1e-6, velocity=3e-7, body_rates=1e-10)
# SPEC section 3's integration budget after 1 s, applied at the default step with MuJoCo as
# the (far more accurate) reference. Measured at 2 substeps, rotor1_failed: 6.3e-5 m and
# 5.7e-4 in q (the margin on q is only 1.75; the other cases are below 2.1e-5). Over 2 s
# the same difference reaches 4.3e-3 m and 3.1e-2 in q, so it is not asserted there.
SPEC_TOL = dict(position=1e-3, quaternion=1e-3)


def _case_params(name: str) -> tuple[QuadParams, jax.Array]:
    failed, overrides, _ = CASES[name]
    return make_params("paper", **overrides), dyn.alive_mask(failed)


def _pwm_walk(params: QuadParams, failed: int, seed: int) -> np.ndarray:
    """SPEC section 3 random PWM walk from hover, failed rotor held at 0: (NUM_STEPS, 4)."""
    rng = np.random.default_rng(seed)
    u = np.full(4, float(params.u_hover))
    out = np.empty((NUM_STEPS, 4))
    for k in range(NUM_STEPS):
        u = np.clip(u + 0.05 * rng.uniform(-1.0, 1.0, 4), 0.0, 1.0)
        if failed >= 0:
            u[failed] = 0.0
        out[k] = u
    return out


@jax.jit
def _quadjax_rollout(params: QuadParams, w_cmd: jax.Array, alive: jax.Array, frozen: jax.Array) -> jax.Array:
    """quadjax from hover under rotor-speed commands `w_cmd` (NUM_STEPS, 4): states (NUM_STEPS, 21) after each step.

    With `frozen` true, each step first sets the rotor speeds to the command and their
    rates to 0, so the motors are exactly at rest and each thrust is constant all step.
    (One function for both uses, so that they share one compilation.)
    """

    def step(state, w):
        state = state.replace(
            rotor_speed=jnp.where(frozen, w * alive, state.rotor_speed),
            rotor_accel=jnp.where(frozen, 0.0, state.rotor_accel),
        )
        nxt = dyn.rk4_step(params, state, w, jnp.zeros(3), alive)
        return nxt, nxt.to_vector()

    return jax.lax.scan(step, dyn.hover_state(params, alive), w_cmd)[1]


@functools.cache
def _thrusts(name: str) -> np.ndarray:
    """Per-step thrusts (NUM_STEPS, 4) in N: mean of the thrust at the start and end of each step."""
    failed, _, seed = CASES[name]
    params, alive = _case_params(name)
    with jax.enable_x64(True):
        w_cmd = _pwm_walk(params, failed, seed) * params.w_max
        speeds = np.asarray(_quadjax_rollout(params, jnp.asarray(w_cmd), alive, jnp.asarray(False)))[:, 13:17]
        start = np.concatenate([np.asarray(dyn.hover_state(params, alive).rotor_speed)[None], speeds[:-1]])
    w0, w1 = (np.clip(w, params.w_min, params.w_max) for w in (start, speeds))
    thrust = 0.5 * params.k_thrust * (w0**2 + w1**2)
    assert np.all(np.isfinite(thrust))
    return thrust


def _mujoco_rollout(params: QuadParams, thrust: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo from hover at the origin under `thrust`: qpos (NUM_STEPS, 7), qvel (NUM_STEPS, 6) after each step."""
    model = mjcf.load_model(params)
    data = mujoco.MjData(model)
    data.qpos[:] = [0, 0, 0, 1, 0, 0, 0]
    qpos, qvel = np.empty((len(thrust), 7)), np.empty((len(thrust), 6))
    for k, t in enumerate(thrust):
        data.ctrl[:] = t
        for _ in range(params.num_substeps):
            mujoco.mj_step(model, data)
        qpos[k], qvel[k] = data.qpos, data.qvel
    return qpos, qvel


def _errors(name: str, num_substeps: int) -> dict[str, np.ndarray]:
    """Per-step max abs differences between quadjax and MuJoCo, each (NUM_STEPS,)."""
    params, alive = _case_params(name)
    rigid = params.replace(drag=0.0, k_yaw=0.0, rotor_inertia=0.0, num_substeps=num_substeps)
    thrust = _thrusts(name)
    with jax.enable_x64(True):
        x = np.asarray(_quadjax_rollout(rigid, jnp.sqrt(thrust / rigid.k_thrust), alive, jnp.asarray(True)))
    assert x.dtype == np.float64
    qpos, qvel = _mujoco_rollout(rigid, thrust)
    q_jax, q_mj = x[:, 3:7], qpos[:, 3:7]
    sign = np.where(np.sum(q_jax * q_mj, axis=1, keepdims=True) < 0, -1.0, 1.0)
    return dict(
        position=np.abs(x[:, 0:3] - qpos[:, 0:3]).max(axis=1),
        quaternion=np.abs(q_jax - sign * q_mj).max(axis=1),
        velocity=np.abs(x[:, 7:10] - qvel[:, 0:3]).max(axis=1),
        body_rates=np.abs(x[:, 10:13] - qvel[:, 3:6]).max(axis=1),
    )


@pytest.mark.parametrize("name", list(CASES))
def test_rigid_body_matches_mujoco_fine_step(name: str) -> None:
    """Same thrusts, same RK4 substep (dt / 64): quadjax and MuJoCo agree over 2 s."""
    err = _errors(name, FINE_SUBSTEPS)
    worst = {k: float(v.max()) for k, v in err.items()}
    print(f"{name} (substeps {FINE_SUBSTEPS}): " + ", ".join(f"{k} {v:.2e}" for k, v in worst.items()))
    for key, tol in FINE_TOL.items():
        assert worst[key] <= tol, f"{name}: max |quadjax - MuJoCo| in {key} is {worst[key]:.3e} > {tol:.1e}"


@pytest.mark.parametrize("name", list(CASES))
def test_rigid_body_matches_mujoco_default_step(name: str) -> None:
    """At quadjax's own substep: body rates agree to rounding over 2 s, and p and q meet
    SPEC section 3's integration budget over the first 1 s."""
    params, _ = _case_params(name)
    err = _errors(name, params.num_substeps)
    first_second = slice(0, 100)
    print(
        f"{name} (substeps {params.num_substeps}): 1 s: position {err['position'][first_second].max():.2e}, "
        f"quaternion {err['quaternion'][first_second].max():.2e}; 2 s: position {err['position'].max():.2e}, "
        f"quaternion {err['quaternion'].max():.2e}, body rates {err['body_rates'].max():.2e}"
    )
    assert err["body_rates"].max() <= FINE_TOL["body_rates"]
    for key, tol in SPEC_TOL.items():
        worst = err[key][first_second].max()
        assert worst <= tol, f"{name}: {key} differs by {worst:.3e} in the first 1 s > {tol:.0e}"


# ----------------------------------------------------------------------------------------------
# The model itself


def _variant_params() -> QuadParams:
    return _case_params("rotor3_failed_variant")[0].replace(num_substeps=3, gravity=9.8)


@pytest.mark.parametrize("which", ["paper", "variant"])
def test_model_matches_params(which: str) -> None:
    """Mass, inertia, rotor sites, actuator gears and options equal the parameters."""
    params = make_params("paper") if which == "paper" else _variant_params()
    model = mjcf.load_model(params)
    body = model.body("quadrotor").id

    assert mujoco.mj_getTotalmass(model) == pytest.approx(float(params.mass), rel=1e-14)
    np.testing.assert_allclose(model.body_inertia[body], np.asarray(params.inertia, float), rtol=1e-14)
    np.testing.assert_array_equal(model.body_ipos[body], 0.0)  # centre of mass at the body origin
    np.testing.assert_array_equal(model.body_iquat[body], [1, 0, 0, 0])  # principal axes = body axes

    # Rotor sites at the SPEC (x, y), motor_height above the centre (z = -h in FRD).
    with jax.enable_x64(True):
        xy = np.asarray(dyn.rotor_positions(params))
    for i in range(4):
        site = model.site(f"rotor{i + 1}")
        assert site.bodyid[0] == body
        np.testing.assert_allclose(site.pos, [*xy[i], -float(params.motor_height)], rtol=0, atol=1e-15)
        np.testing.assert_array_equal(site.quat, [1, 0, 0, 0])
        gear = model.actuator(f"thrust{i + 1}").gear
        ratio = dyn.ROTOR_SPIN[i] * float(params.k_torque) / float(params.k_thrust)
        np.testing.assert_allclose(gear, [0, 0, -1, 0, 0, ratio], rtol=1e-15)
        np.testing.assert_allclose(model.actuator_ctrlrange[i], [0, float(params.k_thrust * params.w_max**2)])

    assert model.opt.timestep == pytest.approx(float(params.dt) / params.num_substeps, rel=1e-15)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    np.testing.assert_array_equal(model.opt.gravity, [0, 0, float(params.gravity)])  # NED world
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)
    assert model.nq == 7 and model.nv == 6 and model.nu == 4


def test_asset_is_the_paper_model() -> None:
    """The packaged XML is `model_xml()` of the paper preset (regenerate: python -m quadjax mjcf)."""
    assert mjcf.ASSET_PATH.read_text() == mjcf.model_xml(make_params("paper"))
    assert mjcf.load_model().nu == 4
    assert mjcf.load_model(timestep=1e-3).opt.timestep == 1e-3
    rgba = {tuple(mjcf.load_model().geom(f"rotor{i}").rgba) for i in range(1, 5)}
    assert len(rgba) == 4  # rotors are told apart by colour


def test_batched_params_are_refused() -> None:
    params = make_params("paper")
    batched = params.replace(mass=jnp.array([1.2, 1.3]))
    with pytest.raises(ValueError, match="mass"):
        mjcf.model_xml(batched)


def test_frames_and_actuator_wrench() -> None:
    """MuJoCo conventions the comparison relies on, at a random state.

    - qpos[3:7] is quadjax's q: MuJoCo's body rotation matrix equals R(q), body to world.
    - qvel[0:3] is the world velocity and qvel[3:6] the body-frame angular velocity.
    - Actuator i with control T_i gives the SPEC section 3 wrench: force R (0, 0, -sum T)
      in the world and body torque (dym (T1 - T2 - T3 + T4), dxm (T1 + T2 - T3 - T4),
      kQ/kT (-T1 + T2 - T3 + T4)) (the free joint's rotational generalised force is the
      body-frame torque about the centre of mass).
    """
    params = _variant_params()
    model = mjcf.load_model(params)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    v, omega, thrust = rng.normal(size=3), rng.normal(size=3), rng.uniform(0.5, 8.0, size=4)
    data.qpos[:] = [*rng.normal(size=3), *q]
    data.qvel[:] = [*v, *omega]
    data.ctrl[:] = thrust
    mujoco.mj_forward(model, data)
    body = model.body("quadrotor").id

    rot = np.asarray(dyn.quat_to_rotation(jnp.asarray(q)), float)
    np.testing.assert_allclose(data.xmat[body].reshape(3, 3), rot, atol=1e-6)  # quat_to_rotation may run in float32
    vel = np.zeros(6)  # [angular, linear], world frame
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, vel, 0)
    np.testing.assert_allclose(vel[3:], v, atol=1e-12)
    np.testing.assert_allclose(vel[:3], data.xmat[body].reshape(3, 3) @ omega, atol=1e-12)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, vel, 1)  # body frame
    np.testing.assert_allclose(vel[:3], omega, atol=1e-12)

    t1, t2, t3, t4 = thrust
    dx, dy = float(params.arm_x), float(params.arm_y)
    ratio = float(params.k_torque) / float(params.k_thrust)
    force_world = data.xmat[body].reshape(3, 3) @ [0, 0, -thrust.sum()]
    torque_body = [dy * (t1 - t2 - t3 + t4), dx * (t1 + t2 - t3 - t4), ratio * (-t1 + t2 - t3 + t4)]
    np.testing.assert_allclose(data.qfrc_actuator[:3], force_world, atol=1e-12)
    np.testing.assert_allclose(data.qfrc_actuator[3:], torque_body, atol=1e-12)
