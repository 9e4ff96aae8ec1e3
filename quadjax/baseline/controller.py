"""A classical model-based fault-tolerant controller: relaxed hover (Mueller and D'Andrea, 2014).

After a rotor fails, a quadrotor cannot hold its yaw: the reaction torques of the
remaining rotors no longer cancel. Mueller and D'Andrea ("Stability and control of a
quadrocopter despite the complete loss of one, two, or three propellers", ICRA 2014)
give up the yaw and let the vehicle spin at a constant body rate about a body-fixed
axis n. That axis stays fixed in the world; the thrust's component along it carries
the weight and the rest of the thrust rotates with the body and averages out. The
controller here follows their recipe on this project's model (SPEC section 3):

1. **Equilibrium** (`solve_equilibrium`). Unknowns: the constant body rates omega
   and the speeds of the three working rotors. Equations: zero angular acceleration
   of the full rotational model (`quadjax.sim.dynamics.state_derivative`: arm torques,
   reaction torques, yaw drag -k_yaw r|r|, omega x I omega and the rotor gyroscopic
   term), the weight carried along the spin axis (T n_thrust . n = m g, with
   n = -omega/|omega| the world-up axis in the body frame), equal thrust of the two
   rotors beside the failed one, and the opposite rotor's thrust fixed at a chosen
   fraction `opposite_ratio` of theirs. Newton's method with `jax.jacfwd`. With
   `opposite_ratio = 0` this is Mueller and D'Andrea's choice for one lost rotor
   (the opposite rotor is switched off too and the vehicle flies on two); a small
   positive ratio uses all three. With the `paper` preset and rotor 1 failed the
   spin comes out near 20 rad/s (set by the yaw drag, see SPEC section 3).
2. **Reduced attitude model.** State: body rates omega (3), the x and y body
   components of the commanded thrust axis d (a world unit vector) seen from the
   body, n = R^T d (dn/dt = -omega x n), and the speed and acceleration of each
   working rotor (the second-order motor of SPEC section 3: at a 20 rad/s spin the
   motors' 0.03 s lag is a large phase shift and cannot be left out). Input: the
   commanded speeds of the working rotors. The model is linearised about the
   equilibrium with `jax.jacfwd` of the same `state_derivative` the simulator uses
   and discretised exactly (zero-order hold over the 0.01 s control period).
3. **LQR** on that discrete model (Riccati iteration); the feedback gain is K.
4. **Position loop** (cascaded, outside): a PID on the goal error gives a desired
   acceleration a; the desired force F = m (a - g e_z) (world NED, z down) sets the
   spin axis direction d = F/|F| and the thrust along it, |F|. The equilibrium scales
   with the thrust (speeds and rates by sqrt(|F| / m g)), so the references follow
   the collective without a second design. The goal velocity, which the observation
   does not hold, is estimated from the change of the error between steps.
5. **Spin-up on two rotors** (optional, `BaselineConfig.two_rotor_below`). A vehicle
   that only hovers on three rotors (heavy, or with weak rotors: two cannot carry it)
   tips over if its opposite rotor is on before it spins fast. Schedule points below
   that spin rate are then two-rotor designs, on the heaviest model two rotors carry
   (`two_rotor_design_vehicle`), so the opposite rotor comes in as the spin builds.

The controller speaks the evaluation interface of SPEC section 4 (raw observation
in, PWM increment out): it computes the PWM it wants, u_des = w_cmd / w_max, and
returns a = clip((u_des - u) / 0.15, -1, 1). It is stateful: it keeps a model of
the motors (the observation has the PWMs but not the rotor speeds), the integral of
the position error and the previous error; see `quadjax.rollout.evaluation.Controller`.

Limits (measured numbers are in the evaluation report, eval/*/report.md):
- It needs to know which rotor failed (`failed_rotor`, a design input, as in the
  paper it follows) and the vehicle parameters; it is designed for the nominal
  `paper` parameters and does not adapt when mass, inertia or thrust coefficient
  differ (the robustness sweep measures what that costs).
- The yaw is not controlled (it cannot be, with one rotor gone): the vehicle spins.
- The linear design holds near the equilibrium only. Rotor saturation (PWM in
  [0, 1]) is handled by clipping; with `opposite_ratio = 0` the opposite rotor sits
  at zero and can only push, so the loop is effectively two-rotor.
- The wind is not measured: the integral term slowly removes its mean push.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from quadjax.sim import dynamics
from quadjax.sim.params import QuadParams, check_rotor, make_params

__all__ = ["Equilibrium", "solve_equilibrium", "relaxed_hover_pwm", "BaselineConfig", "BaselineController",
           "RelaxedHoverState", "make_baseline", "linearize", "dlqr", "two_rotor_design_vehicle",
           "TWO_ROTOR_DESIGN_SPEED"]

_UP = np.array([0.0, 0.0, -1.0])  # world up in NED


@dataclasses.dataclass(frozen=True)
class Equilibrium:
    """A relaxed-hover equilibrium (SPEC units): constant spin, three rotors."""

    body_rates: np.ndarray
    """omega (rad/s, body FRD), (3,)."""
    rotor_speed: np.ndarray
    """w of rotors 1..4 (rad/s); 0 for the failed one, (4,)."""
    axis: np.ndarray
    """n: world up seen from the body at the equilibrium, -omega/|omega|, (3,)."""
    residual: float
    """Max abs residual of the equilibrium equations after Newton's method."""
    failed_rotor: int
    """Failed rotor, 1..4."""
    opposite_ratio: float
    """Thrust of the rotor opposite the failed one / thrust of each neighbour."""

    @property
    def pwm(self) -> np.ndarray:
        """Equilibrium PWM of rotors 1..4 (needs w_max; filled by solve_equilibrium)."""
        return self._pwm  # type: ignore[attr-defined]

    @property
    def tilt_deg(self) -> float:
        """Angle between the thrust axis (-z body) and the spin axis (deg)."""
        return float(np.degrees(np.arccos(np.clip(-self.axis[2], -1.0, 1.0))))


def _rotor_roles(failed_rotor: int) -> tuple[int, int, int]:
    """0-based indices of (neighbour, opposite, neighbour) of the failed rotor (1..4)."""
    k = failed_rotor - 1
    return (k + 1) % 4, (k + 2) % 4, (k + 3) % 4


def _rigid_body_state(params: QuadParams, omega: jax.Array, speeds: jax.Array, accel: jax.Array) -> dynamics.QuadState:
    """A state at the origin, level, at rest, with the given rates and motors.

    The angular and motor derivatives do not depend on position, attitude or velocity."""
    dtype = omega.dtype
    return dynamics.QuadState(position=jnp.zeros(3, dtype), quaternion=jnp.array([1.0, 0, 0, 0], dtype),
                              velocity=jnp.zeros(3, dtype), body_rates=omega, rotor_speed=speeds,
                              rotor_accel=accel)


def _equilibrium_residual(x: jax.Array, params: QuadParams, opposite_ratio: jax.Array, spin_rate: jax.Array,
                          failed_rotor: int, fixed_spin: bool) -> jax.Array:
    """Residuals of `solve_equilibrium` at x = (omega, w of neighbour, opposite, neighbour)."""
    n1, opp, n2 = _rotor_roles(failed_rotor)
    if fixed_spin:
        x = x.at[2].set(spin_rate)
    omega = x[:3]
    w = jnp.zeros(4, x.dtype).at[n1].set(x[3]).at[opp].set(x[4]).at[n2].set(x[5])
    alive = dynamics.alive_mask(failed_rotor - 1).astype(x.dtype)
    d = dynamics.state_derivative(params, _rigid_body_state(params, omega, w, jnp.zeros(4, x.dtype)), w,
                                  jnp.zeros(3, x.dtype), alive)
    weight = params.mass * params.gravity
    thrust = params.k_thrust * w * w
    axis_up = jnp.abs(omega[2]) / jnp.linalg.norm(omega)  # -n_z: thrust (0, 0, -T) on n = -omega/|omega|
    accel = d.body_rates * 1e-1  # rad/s^2, scaled to order one
    if fixed_spin:
        accel = accel.at[2].set(x[2] - spin_rate)
    return jnp.concatenate([accel, jnp.stack([(jnp.sum(thrust) * axis_up - weight) / weight,
                                              (thrust[n1] - thrust[n2]) / weight,
                                              (thrust[opp] - opposite_ratio * thrust[n1]) / weight])])


@functools.partial(jax.jit, static_argnums=(4, 5))
def _residual_and_jacobian(x, params, opposite_ratio, spin_rate, failed_rotor, fixed_spin):
    args = (params, opposite_ratio, spin_rate, failed_rotor, fixed_spin)
    return _equilibrium_residual(x, *args), jax.jacfwd(_equilibrium_residual)(x, *args)


def solve_equilibrium(params: QuadParams | None = None, failed_rotor: int = 1, opposite_ratio: float = 0.0,
                      spin_rate: float | None = None, iterations: int = 60) -> Equilibrium:
    """Solve for the relaxed-hover equilibrium by Newton's method (`jax.jacfwd`).

    Unknowns x = (omega (3), w of the neighbour, opposite and other neighbour).
    Residuals: domega/dt of the full model (3), weight along the spin axis (1),
    equal neighbour thrusts (1), opposite thrust = opposite_ratio * neighbour thrust (1).
    With `spin_rate` given, r is held at that value and dr/dt is left free (the
    operating points of the spin-up, where the yaw is still accelerating).
    Raises RuntimeError if it does not converge or a rotor would exceed w_max."""
    params = params or make_params("paper")
    check_rotor(failed_rotor, "failed_rotor")
    if opposite_ratio < 0:
        raise ValueError(f"opposite_ratio must be >= 0, got {opposite_ratio}")
    n1, opp, n2 = _rotor_roles(failed_rotor)
    weight = float(params.mass) * float(params.gravity)
    kt = float(params.k_thrust)
    fixed = spin_rate is not None

    # Initial guess: two rotors carry the weight, the yaw drag balances their reaction torque.
    w0 = np.sqrt(weight / (2 * kt))
    spin = np.sqrt(max(2 * float(params.k_torque) * w0**2, 1e-9) / max(float(params.k_yaw), 1e-9))
    sign = float(-dynamics.ROTOR_SPIN[failed_rotor - 1])  # the neighbours' reaction torque sign
    r0 = spin_rate if spin_rate is not None else sign * min(spin, 60.0)
    with jax.enable_x64(True):
        x = jnp.asarray([0.0, 0.0, r0, w0, np.sqrt(opposite_ratio) * w0, w0], jnp.float64)
        p64 = jax.tree.map(lambda v: jnp.asarray(v, jnp.float64), params)
        args = (p64, jnp.float64(opposite_ratio), jnp.float64(r0))
        for _ in range(iterations):
            r, jac = _residual_and_jacobian(x, *args, failed_rotor, fixed)
            if float(jnp.max(jnp.abs(r))) < 1e-12:
                break
            x = x + jnp.linalg.lstsq(jac, -r)[0]
            x = x.at[4].set(jnp.abs(x[4]))
        r = float(jnp.max(jnp.abs(_residual_and_jacobian(x, *args, failed_rotor, fixed)[0])))
        x = np.array(x)
    if spin_rate is not None:
        x[2] = spin_rate
    if not np.all(np.isfinite(x)) or r > 1e-8:
        raise RuntimeError(f"relaxed-hover equilibrium did not converge (residual {r:.2e}); "
                           f"opposite_ratio {opposite_ratio} may have no solution for these parameters")
    omega = x[:3]
    speeds = np.zeros(4)
    speeds[[n1, opp, n2]] = x[3:6]
    if np.any(speeds > float(params.w_max)):
        raise RuntimeError(f"relaxed hover needs rotor speeds {speeds.round(1)} rad/s, above w_max {params.w_max}")
    eq = Equilibrium(body_rates=omega, rotor_speed=speeds, axis=-omega / np.linalg.norm(omega) * np.sign(omega[2]),
                     residual=r, failed_rotor=failed_rotor, opposite_ratio=opposite_ratio)
    object.__setattr__(eq, "_pwm", speeds / float(params.w_max))
    return eq


def relaxed_hover_pwm(params: QuadParams | None = None, failed_rotor: int = 1,
                      ratios: tuple[float, ...] = tuple(i / 20 for i in range(21))) -> tuple[float, float]:
    """The thrust margin of a vehicle on three rotors: over the relaxed hovers with the
    opposite rotor at each of `ratios` of a neighbour's thrust, the smallest highest rotor
    PWM, and its ratio. Above 1: none of these relaxed hovers (equal neighbour thrusts)
    fits under w_max. Below 1 says nothing of stability or of control authority beyond the
    margin. Ratios whose equilibrium does not converge are skipped; (inf, nan) if none does."""
    params = params or make_params("paper")
    unbounded = params.replace(w_max=1e9)  # solve without the speed check, compare with w_max after
    best = (float("inf"), float("nan"))
    for ratio in ratios:
        try:
            eq = solve_equilibrium(unbounded, failed_rotor, ratio)
        except RuntimeError:
            continue
        best = min(best, (float(np.max(eq.rotor_speed)) / float(params.w_max), float(ratio)))
    return best


def _reduced_derivative(params: QuadParams, failed_rotor: int, x: jax.Array, w_cmd: jax.Array,
                        spin: jax.Array) -> jax.Array:
    """Reduced attitude model on x = (p, q, n_x, n_y, w (3 working), dw (3 working)).

    Mueller and D'Andrea's reduced attitude (p, q, n_x, n_y) plus the motors; the
    yaw rate r = `spin` is a parameter (it is not controlled). n = R^T d is the
    commanded axis seen from the body (n_z = -sqrt(1 - n_x^2 - n_y^2)); w_cmd holds
    the commands of the working rotors (rad/s), in rotor order."""
    idx = jnp.array([i for i in range(4) if i != failed_rotor - 1])
    alive = dynamics.alive_mask(failed_rotor - 1).astype(x.dtype)
    omega = jnp.stack([x[0], x[1], jnp.asarray(spin, x.dtype)])
    nxy = x[2:4]
    w = jnp.zeros(4, x.dtype).at[idx].set(x[4:7])
    dw = jnp.zeros(4, x.dtype).at[idx].set(x[7:10])
    cmd = jnp.zeros(4, x.dtype).at[idx].set(w_cmd)
    d = dynamics.state_derivative(params, _rigid_body_state(params, omega, w, dw), cmd, jnp.zeros(3, x.dtype), alive)
    n = jnp.concatenate([nxy, -jnp.sqrt(jnp.maximum(1.0 - nxy @ nxy, 0.0))[None]])
    dn = -jnp.cross(omega, n)
    return jnp.concatenate([d.body_rates[:2], dn[:2], d.rotor_speed[idx], d.rotor_accel[idx]])


@functools.partial(jax.jit, static_argnums=(4,))
def _jacobians(params: QuadParams, x0: jax.Array, u0: jax.Array, spin: jax.Array, failed_rotor: int):
    f = lambda x, u: _reduced_derivative(params, failed_rotor, x, u, spin)
    return f(x0, u0), jax.jacfwd(f, argnums=0)(x0, u0), jax.jacfwd(f, argnums=1)(x0, u0)


def linearize(params: QuadParams, eq: Equilibrium) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous (A, B) of the reduced model at `eq` by `jax.jacfwd` (r held at
    the equilibrium's), and the exact zero-order-hold discretisation (Ad, Bd) over params.dt."""
    idx = [i for i in range(4) if i != eq.failed_rotor - 1]
    with jax.enable_x64(True):
        x0 = jnp.asarray(np.concatenate([eq.body_rates[:2], eq.axis[:2], eq.rotor_speed[idx], np.zeros(3)]))
        u0 = jnp.asarray(eq.rotor_speed[idx], jnp.float64)
        p64 = jax.tree.map(lambda v: jnp.asarray(v, jnp.float64), params)
        rest, a, b = _jacobians(p64, x0, u0, jnp.float64(eq.body_rates[2]), eq.failed_rotor)
        drift = float(jnp.max(jnp.abs(rest)))
        if drift > 1e-6:
            raise RuntimeError(f"the reduced model is not at rest at the operating point (|dx/dt| = {drift:.2e})")
        a, b = np.asarray(a), np.asarray(b)
        n, m = b.shape
        block = np.zeros((n + m, n + m))
        block[:n, :n], block[:n, n:] = a, b
        e = np.asarray(jax.scipy.linalg.expm(jnp.asarray(block * float(params.dt))))
    return a, b, e[:n, :n], e[:n, n:]


def dlqr(ad: np.ndarray, bd: np.ndarray, q: np.ndarray, r: np.ndarray, iterations: int = 20000,
         tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """Discrete LQR by Riccati iteration: gain K (u = -K x) and cost matrix P."""
    p = q.copy()
    for _ in range(iterations):
        bp = bd.T @ p
        k = np.linalg.solve(r + bp @ bd, bp @ ad)
        p_next = q + ad.T @ p @ (ad - bd @ k)
        p_next = 0.5 * (p_next + p_next.T)
        if np.max(np.abs(p_next - p)) <= tol * max(1.0, np.max(np.abs(p))):
            p = p_next
            break
        p = p_next
    else:
        raise RuntimeError("the discrete Riccati iteration did not converge (model not stabilisable?)")
    k = np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)
    return k, p


TWO_ROTOR_DESIGN_SPEED = 0.99
"""Fraction of w_max at which `two_rotor_design_vehicle`'s two rotors carry its weight."""


def two_rotor_design_vehicle(params: QuadParams) -> QuadParams:
    """`params`, lightened if needed to the heaviest mass that two rotors carry at
    `TWO_ROTOR_DESIGN_SPEED` of w_max: the model the spin-up designs of a vehicle that
    only hovers on three rotors are made for (`BaselineConfig.two_rotor_below`)."""
    w = TWO_ROTOR_DESIGN_SPEED * float(params.w_max)
    carried = 2 * float(params.k_thrust) * w**2 / float(params.gravity)
    return params.replace(mass=carried) if carried < float(params.mass) else params


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """Design choices of the relaxed-hover baseline (the defaults are the shipped ones)."""

    failed_rotor: int = 1
    """The rotor that failed (1..4); the controller is designed for it."""
    opposite_ratio: float = 0.0
    """Equilibrium thrust of the opposite rotor over a neighbour's (0: fly on two rotors)."""
    q_rates: float = 0.1
    """LQR weight on each of the body-rate errors p, q ((rad/s)^-2)."""
    q_axis: float = 25.0
    """LQR weight on each of n_x, n_y (the axis error, roughly radians^-2)."""
    r_input: float = 1.0
    """LQR weight on the commanded rotor speeds, in PWM units (w_cmd / w_max)^2."""
    schedule: tuple[float, ...] = (8.0, 10.0, 13.0, 16.0, 19.0, 22.0, 25.0)
    """Spin rates |r| (rad/s) of the gain schedule; the equilibrium spin is added.
    Gains are interpolated in the measured |r| (held constant outside the range:
    below 8 rad/s, early in the spin-up, the vehicle is nearly uncontrollable on
    two rotors and the designs for lower rates were measured to crash more)."""
    kp: float = 4.0
    """Position loop: proportional gain (1/s^2)."""
    kd: float = 3.5
    """Position loop: gain on the velocity error (1/s)."""
    ki: float = 1.0
    """Position loop: integral gain (1/s^3)."""
    two_rotor_below: float = 0.0
    """Spin rate |r| (rad/s) below which the schedule's designs fly on two rotors (opposite
    ratio 0) whatever `opposite_ratio` says, 0 for none. A vehicle that needs three rotors
    to hover (heavy, or with weak rotors) cannot hold its attitude with the opposite rotor
    on before it spins fast: it spins up on the two neighbours and takes the opposite rotor
    in as the spin builds (the gains blend between the last two-rotor point and the first
    three-rotor one). Where two rotors cannot carry the weight, those points are designed
    for the heaviest weight they can carry at `TWO_ROTOR_DESIGN_SPEED` of w_max."""
    max_tilt_deg: float = 30.0
    """Largest angle of the commanded axis from the vertical (deg)."""
    max_accel_z: float = 4.0
    """Largest commanded vertical acceleration magnitude (m/s^2)."""
    integral_limit: float = 2.0
    """Bound on each component of the error integral (m s)."""
    goal_velocity_filter: float = 0.1
    """Time constant (s) of the low-pass filter on the goal-velocity estimate."""


@struct.dataclass
class RelaxedHoverState:
    """Per-vehicle memory of the baseline (arrays with a leading batch axis)."""

    rotor_speed: jax.Array
    """Modelled rotor speed w (rad/s), (N, 4)."""
    rotor_accel: jax.Array
    """Modelled dw/dt (rad/s^2), (N, 4)."""
    integral: jax.Array
    """Integral of the goal error (m s), (N, 3)."""
    prev_error: jax.Array
    """Goal error at the previous step (m), (N, 3)."""
    goal_velocity: jax.Array
    """Filtered goal-velocity estimate (m/s), (N, 3)."""
    started: jax.Array
    """0 before the first step (no previous error yet), (N,)."""


class BaselineController:
    """Relaxed-hover LQR with a cascaded position loop (see the module docstring).

    `init(n)` gives the memory of n vehicles; `step(state, obs) -> (action, state)`
    is jittable and works on (N, 22) batches (a `quadjax.rollout.evaluation.Controller`)."""

    def __init__(self, params: QuadParams | None = None, config: BaselineConfig | None = None):
        self.params = params or make_params("paper")
        self.config = config or BaselineConfig()
        cfg, p = self.config, self.params
        check_rotor(cfg.failed_rotor, "BaselineConfig.failed_rotor")
        if not (np.isfinite(cfg.two_rotor_below) and cfg.two_rotor_below >= 0):
            raise ValueError(f"BaselineConfig.two_rotor_below must be >= 0 rad/s, got {cfg.two_rotor_below}")
        self.equilibrium = solve_equilibrium(p, cfg.failed_rotor, cfg.opposite_ratio)
        w_max = float(p.w_max)
        spin_sign = float(np.sign(self.equilibrium.body_rates[2]))
        spin = abs(float(self.equilibrium.body_rates[2]))
        if cfg.two_rotor_below > spin:
            raise ValueError(f"BaselineConfig.two_rotor_below ({cfg.two_rotor_below} rad/s) must not exceed the "
                             f"equilibrium spin ({spin:.1f} rad/s): the hover itself is designed with opposite_ratio")
        rates = sorted({*(abs(float(r)) for r in cfg.schedule), spin})
        q = np.diag([cfg.q_rates, cfg.q_rates, cfg.q_axis, cfg.q_axis] + [0.0] * 6)
        r = np.eye(3) * cfg.r_input / w_max**2
        gains, refs = [], []
        for rate in rates:
            two_rotor = rate < cfg.two_rotor_below
            design = two_rotor_design_vehicle(p) if two_rotor else p
            try:
                eq = solve_equilibrium(design, cfg.failed_rotor, 0.0 if two_rotor else cfg.opposite_ratio,
                                       spin_rate=spin_sign * rate)
            except RuntimeError as e:
                raise RuntimeError(f"no baseline design at the schedule's spin rate {rate:.1f} rad/s: {e}") from e
            model = linearize(design, eq)
            k, _ = dlqr(model[2], model[3], q, r)
            gains.append(k)
            refs.append(np.concatenate([eq.body_rates[:2], eq.axis[:2], eq.rotor_speed]))
            if rate == spin:  # never a two-rotor point (two_rotor_below <= spin): design is p
                self.A, self.B, self.Ad, self.Bd, self.K = *model, k
        self.schedule_rates = np.asarray(rates)
        self.schedule_gains = np.stack(gains)  # (S, 3, 10)
        self.schedule_refs = np.stack(refs)  # (S, 8): p, q, n_x, n_y, w_1..4
        self.closed_loop_radius = float(np.max(np.abs(np.linalg.eigvals(self.Ad - self.Bd @ self.K))))
        # Exact ZOH model of one motor: x = (w, dw), x' = Am x + bm w_cmd.
        tau, zeta, dt = float(p.motor_tau), float(p.motor_zeta), float(p.dt)
        with jax.enable_x64(True):
            blk = jnp.array([[0.0, 1.0, 0.0], [-1 / tau**2, -2 * zeta / tau, 1 / tau**2], [0.0, 0.0, 0.0]])
            em = np.asarray(jax.scipy.linalg.expm(blk * dt))
        self._motor_a, self._motor_b = em[:2, :2], em[:2, 2]
        self.alive_index = [i for i in range(4) if i != cfg.failed_rotor - 1]
        self.alive = (np.arange(4) != cfg.failed_rotor - 1).astype(np.float32)
        self.hover_speed = float(p.w_hover)

    def describe(self) -> dict[str, Any]:
        """Design figures for the report."""
        eq = self.equilibrium
        return {
            "failed_rotor": eq.failed_rotor,
            "opposite_ratio": eq.opposite_ratio,
            "spin_rate_rad_s": float(np.linalg.norm(eq.body_rates)),
            "body_rates_rad_s": [float(v) for v in eq.body_rates],
            "rotor_speed_rad_s": [float(v) for v in eq.rotor_speed],
            "pwm": [float(v) for v in eq.pwm],
            "axis_tilt_deg": eq.tilt_deg,
            "equilibrium_residual": eq.residual,
            "schedule_spin_rates_rad_s": [float(v) for v in self.schedule_rates],
            "lqr_closed_loop_spectral_radius": self.closed_loop_radius,
            "open_loop_spectral_radius": float(np.max(np.abs(np.linalg.eigvals(self.Ad)))),
            "config": dataclasses.asdict(self.config),
        }

    def init(self, num: int) -> RelaxedHoverState:
        """Memory of `num` vehicles at the failure: its motor model at hover speed (failed rotor at 0),
        integrators and error history at zero, not yet started."""
        w = np.broadcast_to(self.hover_speed * self.alive, (num, 4))
        z = jnp.zeros((num, 3), jnp.float32)
        return RelaxedHoverState(rotor_speed=jnp.asarray(w, jnp.float32), rotor_accel=jnp.zeros((num, 4), jnp.float32),
                                 integral=z, prev_error=z, goal_velocity=z, started=jnp.zeros(num, jnp.float32))

    def _scheduled(self, spin: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Gain (N, 3, 10) and reference (N, 8) interpolated linearly in |r|."""
        rates = jnp.asarray(self.schedule_rates, jnp.float32)
        s = jnp.clip(jnp.abs(spin), rates[0], rates[-1])
        i = jnp.clip(jnp.searchsorted(rates, s) - 1, 0, len(self.schedule_rates) - 2)
        f = ((s - rates[i]) / (rates[i + 1] - rates[i]))
        gains, refs = jnp.asarray(self.schedule_gains, jnp.float32), jnp.asarray(self.schedule_refs, jnp.float32)
        k = gains[i] + f[:, None, None] * (gains[i + 1] - gains[i])
        ref = refs[i] + f[:, None] * (refs[i + 1] - refs[i])
        return k, ref

    def step(self, state: RelaxedHoverState, obs: jax.Array, action_scale: float = 0.15
             ) -> tuple[jax.Array, RelaxedHoverState]:
        """One control step on a batch: obs (N, 22) -> action (N, 4), new memory."""
        cfg, p = self.config, self.params
        dt, g, mass, w_max = float(p.dt), float(p.gravity), float(p.mass), float(p.w_max)
        err, vel, omega, pwm = obs[:, 0:3], obs[:, 12:15], obs[:, 15:18], obs[:, 18:22]
        rot = obs[:, 3:12].reshape(-1, 3, 3)

        # Position loop: PID on the error, with the goal velocity estimated from d(error)/dt + v.
        raw_gv = (err - state.prev_error) / dt + vel
        alpha = dt / (cfg.goal_velocity_filter + dt)
        gv = jnp.where(state.started[:, None] > 0.5, state.goal_velocity + alpha * (raw_gv - state.goal_velocity),
                       jnp.zeros_like(vel))
        integral = jnp.clip(state.integral + err * dt, -cfg.integral_limit, cfg.integral_limit)
        acc = cfg.kp * err + cfg.kd * (gv - vel) + cfg.ki * integral
        acc_z = jnp.clip(acc[:, 2], -cfg.max_accel_z, cfg.max_accel_z)
        up = mass * (g - acc_z)[:, None]  # F = m (a - g e_z); up = -F_z > 0
        horiz = mass * acc[:, :2]
        max_h = up * np.tan(np.radians(cfg.max_tilt_deg))  # limit the axis tilt from the vertical
        h_norm = jnp.linalg.norm(horiz, axis=1, keepdims=True)
        horiz = horiz * jnp.minimum(1.0, max_h / jnp.maximum(h_norm, 1e-9))
        force = jnp.concatenate([horiz, -up], axis=1)
        f_norm = jnp.linalg.norm(force, axis=1)
        axis_world = force / f_norm[:, None]  # d = F / |F|
        n_body = jnp.einsum("nji,nj->ni", rot, axis_world)  # R^T d
        scale = jnp.sqrt(f_norm / (mass * g))  # thrust along the axis |F|: speeds scale by sqrt(|F| / m g)

        # Scheduled LQR about the operating point at the measured spin, scaled to this collective.
        k, ref = self._scheduled(omega[:, 2])
        idx = jnp.array(self.alive_index)
        w_ref = ref[:, 4:8][:, idx] * scale[:, None]
        dx = jnp.concatenate([omega[:, :2] - ref[:, 0:2] * scale[:, None], n_body[:, :2] - ref[:, 2:4],
                              state.rotor_speed[:, idx] - w_ref, state.rotor_accel[:, idx]], axis=1)
        w_cmd = w_ref - jnp.einsum("nij,nj->ni", k, dx)
        u_des = jnp.zeros_like(pwm).at[:, idx].set(jnp.clip(w_cmd / w_max, 0.0, 1.0))
        alive = jnp.asarray(self.alive)
        action = jnp.clip((u_des - pwm) / action_scale, -1.0, 1.0) * alive

        # Motor model driven by the PWM the simulator will apply.
        u_new = jnp.clip(pwm + action_scale * action, 0.0, 1.0) * alive
        ma, mb = self._motor_a, self._motor_b
        w, dw = state.rotor_speed, state.rotor_accel
        w_next = (ma[0, 0] * w + ma[0, 1] * dw + mb[0] * u_new * w_max) * alive
        dw_next = (ma[1, 0] * w + ma[1, 1] * dw + mb[1] * u_new * w_max) * alive
        new = RelaxedHoverState(rotor_speed=w_next.astype(jnp.float32), rotor_accel=dw_next.astype(jnp.float32),
                                integral=integral, prev_error=err, goal_velocity=gv,
                                started=jnp.ones_like(state.started))
        return action, new


def make_baseline(params: QuadParams | None = None, **config: Any) -> BaselineController:
    """`BaselineController(params, BaselineConfig(**config))`."""
    return BaselineController(params, BaselineConfig(**config))
