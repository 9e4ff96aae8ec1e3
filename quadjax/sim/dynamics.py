"""Rigid-body quadrotor dynamics of SPEC sections 1 and 3, as pure functions.

Everything here describes one vehicle; batch with `jax.vmap` at the edge.
Conventions (SPEC section 1): world frame NED (z down), body frame FRD,
quaternion q = (w, x, y, z), scalar first, Hamilton product, rotating body
vectors into the world: v_world = R(q) v_body.

Rotor failure is a per-rotor mask `alive` (1.0 working, 0.0 failed). A failed
rotor's speed, rate, thrust and torque are exactly zero: its motor derivative
is multiplied by zero, so a zero speed stays zero whatever is commanded.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from quadjax.sim.params import QuadParams

__all__ = [
    "QuadState",
    "quat_multiply",
    "quat_to_rotation",
    "rotor_forces",
    "state_derivative",
    "rk4_step",
    "rk4_components",
    "state_components",
    "state_from_components",
    "hover_state",
    "fail_rotors",
    "alive_mask",
    "rotor_positions",
    "ROTOR_SPIN",
]

# Reaction-torque sign of each rotor about body z (SPEC section 3): rotors 1
# and 3 spin about +z_body (torque -Q on the body), rotors 2 and 4 about -z.
ROTOR_SPIN = (-1.0, 1.0, -1.0, 1.0)


@struct.dataclass
class QuadState:
    """Continuous state of one vehicle (SPEC section 1 units)."""

    position: jax.Array
    """p, world NED (m), shape (3,)."""
    quaternion: jax.Array
    """q = (w, x, y, z), body to world, shape (4,)."""
    velocity: jax.Array
    """v, world NED (m/s), shape (3,)."""
    body_rates: jax.Array
    """omega = (p, q, r), body FRD (rad/s), shape (3,)."""
    rotor_speed: jax.Array
    """w_i, rotors 1..4 (rad/s), shape (4,)."""
    rotor_accel: jax.Array
    """dw_i/dt, rotors 1..4 (rad/s^2), shape (4,)."""

    def to_vector(self) -> jax.Array:
        """Flat `[p, q, v, omega, w, dw]` of shape (21,), the golden-file layout."""
        return jnp.concatenate(
            [self.position, self.quaternion, self.velocity, self.body_rates, self.rotor_speed, self.rotor_accel],
            axis=-1,
        )

    @classmethod
    def from_vector(cls, x: jax.Array) -> QuadState:
        """Inverse of `to_vector`."""
        x = jnp.asarray(x)
        return cls(x[..., 0:3], x[..., 3:7], x[..., 7:10], x[..., 10:13], x[..., 13:17], x[..., 17:21])


def quat_multiply(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product a (x) b of scalar-first quaternions."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return jnp.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_to_rotation(q: jax.Array) -> jax.Array:
    """Rotation matrix R(q) (3, 3) taking body vectors to the world frame."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
    ])


def rotor_positions(params: QuadParams) -> jax.Array:
    """Body (x, y) of rotors 1..4 (SPEC section 3), shape (4, 2)."""
    dx, dy = params.arm_x, params.arm_y
    return jnp.array([[dx, -dy], [dx, dy], [-dx, dy], [-dx, -dy]])


def alive_mask(failed_rotor: jax.Array | int) -> jax.Array:
    """Mask (4,) of working rotors: 0.0 at `failed_rotor` (0-based index), else 1.0.

    Any index outside 0..3 (for example -1) means no failure.
    """
    return (jnp.arange(4) != failed_rotor).astype(jnp.result_type(float))


def rotor_forces(params: QuadParams, rotor_speed: jax.Array, alive: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Thrust T_i = kT w^2 and reaction torque Q_i = kQ w^2 per rotor (N, N m).

    The speed is clipped to [w_min, w_max] first (SPEC section 3); failed rotors
    give exactly zero.
    """
    w = jnp.clip(rotor_speed, params.w_min, params.w_max) * alive
    return params.k_thrust * w * w, params.k_torque * w * w


# The derivative is written on scalar components (a tuple of 21 scalars per
# vehicle) rather than on small vectors: under `vmap` every operation is then
# an elementwise op on a (N,) array, which XLA fuses into a few vectorised
# loops. The vector form (stacks, cross products, 3x3 matrices) ran 15 times
# slower on the CPU and took 6 times longer to compile (benchmarks/RESULTS.md).
_Components = tuple  # (px, py, pz, qw, qx, qy, qz, vx, vy, vz, p, q, r, w1..w4, dw1..dw4)


def _derivative(params: QuadParams, x: _Components, w_cmd: _Components, wind: _Components,
                alive: _Components) -> _Components:
    """SPEC section 3 right-hand side on scalar components."""
    _, _, _, qw, qx, qy, qz, vx, vy, vz, p, q, r = x[:13]
    speeds, rates = x[13:17], x[17:21]

    # Rotor thrusts and reaction torques from the clipped speeds; failed rotors give 0.
    w = [jnp.clip(wi, params.w_min, params.w_max) * ai for wi, ai in zip(speeds, alive)]
    t1, t2, t3, t4 = (params.k_thrust * wi * wi for wi in w)
    q1, q2, q3, q4 = (params.k_torque * wi * wi for wi in w)
    thrust = t1 + t2 + t3 + t4

    # Translation: m dv/dt = m g e_z - T R e_z - Cd a|a|, a = v - v_wind.
    # R e_z is the third column of R(q).
    rz_x = 2.0 * (qx * qz + qw * qy)
    rz_y = 2.0 * (qy * qz - qw * qx)
    rz_z = 1.0 - 2.0 * (qx * qx + qy * qy)
    ax, ay, az = vx - wind[0], vy - wind[1], vz - wind[2]
    inv_m = 1.0 / params.mass
    dvx = (-thrust * rz_x - params.drag * ax * jnp.abs(ax)) * inv_m
    dvy = (-thrust * rz_y - params.drag * ay * jnp.abs(ay)) * inv_m
    dvz = params.gravity + (-thrust * rz_z - params.drag * az * jnp.abs(az)) * inv_m

    # Rotation: I domega/dt = M - omega x (I omega) + I_r W (-q, p, 0).
    ixx, iyy, izz = params.inertia
    mx = params.arm_y * (t1 - t2 - t3 + t4)
    my = params.arm_x * (t1 + t2 - t3 - t4)
    mz = -q1 + q2 - q3 + q4 - params.k_yaw * r * jnp.abs(r)
    rotor_momentum = params.rotor_inertia * (w[0] - w[1] + w[2] - w[3])
    dp = (mx - (izz - iyy) * q * r - rotor_momentum * q) / ixx
    dq = (my - (ixx - izz) * r * p + rotor_momentum * p) / iyy
    dr = (mz - (iyy - ixx) * p * q) / izz

    # Kinematics: dq/dt = 0.5 q (x) (0, omega).
    dqw = 0.5 * (-qx * p - qy * q - qz * r)
    dqx = 0.5 * (qw * p + qy * r - qz * q)
    dqy = 0.5 * (qw * q - qx * r + qz * p)
    dqz = 0.5 * (qw * r + qx * q - qy * p)

    # Motors: tau^2 w'' + 2 zeta tau w' + w = w_cmd; a failed rotor stays at exactly 0.
    tau, zeta = params.motor_tau, params.motor_zeta
    inv_tau2 = 1.0 / (tau * tau)
    dw = tuple(rate * a for rate, a in zip(rates, alive))
    ddw = tuple(
        (cmd - speed - 2.0 * zeta * tau * rate) * inv_tau2 * a
        for cmd, speed, rate, a in zip(w_cmd, speeds, rates, alive)
    )
    return (vx, vy, vz, dqw, dqx, dqy, dqz, dvx, dvy, dvz, dp, dq, dr) + dw + ddw


def _split(x: jax.Array, n: int) -> _Components:
    return tuple(x[..., i] for i in range(n))


def state_derivative(
    params: QuadParams, state: QuadState, w_cmd: jax.Array, wind: jax.Array, alive: jax.Array
) -> QuadState:
    """Time derivative of `state` under rotor-speed command `w_cmd` (rad/s, (4,)),
    wind velocity `wind` (world NED, m/s, (3,)) and working-rotor mask `alive`
    ((4,), 0 for a failed rotor). Pure and differentiable; one vehicle."""
    d = _derivative(params, _split(state.to_vector(), 21), _split(w_cmd, 4), _split(wind, 3), _split(alive, 4))
    return QuadState.from_vector(jnp.stack(d, axis=-1))


def _rk4_substep(params: QuadParams, x: _Components, w_cmd, wind, alive, h: float) -> _Components:
    """One classical RK4 step of length h, then quaternion renormalisation."""
    def f(y):
        return _derivative(params, y, w_cmd, wind, alive)

    def shifted(k, a):
        return tuple(xi + a * ki for xi, ki in zip(x, k))

    k1 = f(x)
    k2 = f(shifted(k1, 0.5 * h))
    k3 = f(shifted(k2, 0.5 * h))
    k4 = f(shifted(k3, h))
    y = tuple(xi + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4))
    inv_norm = jax.lax.rsqrt(y[3] * y[3] + y[4] * y[4] + y[5] * y[5] + y[6] * y[6])
    return y[:3] + tuple(qi * inv_norm for qi in y[3:7]) + y[7:]


def state_components(state: QuadState) -> _Components:
    """The 21 scalar components `[p, q, v, omega, w, dw]` of `state` (golden-file order)."""
    fields = (state.position, state.quaternion, state.velocity, state.body_rates, state.rotor_speed,
              state.rotor_accel)
    return tuple(f[..., i] for f in fields for i in range(f.shape[-1]))


def state_from_components(x: _Components) -> QuadState:
    """Inverse of `state_components`."""
    bounds = ((0, 3), (3, 7), (7, 10), (10, 13), (13, 17), (17, 21))
    return QuadState(*(jnp.stack(x[a:b], axis=-1) for a, b in bounds))


def rk4_components(params: QuadParams, x: _Components, w_cmd: _Components, wind: _Components,
                   alive: _Components) -> _Components:
    """`rk4_step` on scalar components (tuples of 21, 4, 3 and 4 scalars).

    The environment's step calls this directly, so the state is unpacked from and
    packed into its vectors once per control step rather than around every call.
    """
    h = params.dt / params.num_substeps

    def body(y, _):
        return _rk4_substep(params, y, w_cmd, wind, alive, h), None

    y, _ = jax.lax.scan(body, tuple(x), None, length=params.num_substeps)
    return y


def rk4_step(
    params: QuadParams, state: QuadState, w_cmd: jax.Array, wind: jax.Array, alive: jax.Array
) -> QuadState:
    """Advance one control period `params.dt` with the command and the wind held
    constant (zero-order hold), by `params.num_substeps` RK4 substeps. The
    quaternion is renormalised after every substep (SPEC section 1)."""
    x = rk4_components(params, state_components(state), _split(w_cmd, 4), _split(wind, 3), _split(alive, 4))
    return state_from_components(x)


def hover_state(params: QuadParams, alive: jax.Array | None = None) -> QuadState:
    """Hover at the origin: level, at rest, all rotors at w_h (SPEC section 4),
    with failed rotors (mask `alive`) already stopped."""
    dtype = jnp.result_type(float)
    if alive is None:
        alive = jnp.ones(4, dtype)
    z3 = jnp.zeros(3, dtype)
    return QuadState(
        position=z3,
        quaternion=jnp.array([1.0, 0.0, 0.0, 0.0], dtype),
        velocity=z3,
        body_rates=z3,
        rotor_speed=params.w_hover * jnp.ones(4, dtype) * alive,
        rotor_accel=jnp.zeros(4, dtype),
    )


def fail_rotors(state: QuadState, alive: jax.Array) -> QuadState:
    """Stop the failed rotors instantly (speed and rate exactly zero)."""
    return state.replace(rotor_speed=state.rotor_speed * alive, rotor_accel=state.rotor_accel * alive)
