"""Goal trajectories and wind of SPEC section 5, as pure functions of time.

A trajectory is a small pytree (`Trajectory`): an integer `kind` indexing
`TRAJECTORY_NAMES` and, for the two random kinds used in training, their draws:
"random" (waypoints joined by smoothstep legs: the goal stops at each one) and "curve"
(two harmonics of one random rate per axis: the goal keeps moving, as on the SPEC
circles and saddle). `goal_position(traj, t)` evaluates any kind (a select over all of them), so
a vmapped batch may mix kinds. Positions are world NED (m); altitude is -z.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
from flax import struct

__all__ = [
    "Maneuver",
    "MANEUVER_REGISTRY",
    "MANEUVERS",
    "maneuver_end_time",
    "ends_on_the_ground",
    "TRAJECTORY_NAMES",
    "HOLD_TIME",
    "Trajectory",
    "trajectory_index",
    "make_trajectory",
    "random_waypoint_trajectory",
    "random_curve",
    "goal_position",
    "goal_components",
    "end_time",
    "wind_speed",
    "wind_velocity",
    "sample_wind_direction",
]

HOLD_TIME = 5.0
"""Maneuvers hold the goal at the origin for t < HOLD_TIME (s)."""
CIRCLE_RADIUS = 1.0
"""R of SPEC section 5 (m)."""
CIRCLE_RATE = 2.0 * math.pi / 20.0
"""omega_c of SPEC section 5 (rad/s): one lap in 20 s."""
LAND_RATE, LAND_DEPTH = 0.1, 1.5
"""The land goal descends at 0.1 m/s to 1.5 m below the start (SPEC section 5)."""

GoalTerms = Mapping[str, jax.Array]
"""The terms the SPEC goal paths are made of, computed once per call of `goal_components` (tau = max(t -
HOLD_TIME, 0), a = CIRCLE_RATE tau): `zero`; `sin_a` = R sin a; `one_minus_cos` = R (1 - cos a);
`saddle_z` = -0.5 sin 2a; `land_z` = min(LAND_RATE tau, LAND_DEPTH) (m)."""


@dataclasses.dataclass(frozen=True)
class Maneuver:
    """One SPEC section 5 evaluation maneuver: its goal path and how it ends.

    Adding a maneuver is one entry of `MANEUVER_REGISTRY` (and its SPEC section): the
    environment, the evaluation, its metric window and touchdown figures, the suite and the
    videos all read it from there."""

    goal: Callable[[GoalTerms], tuple]
    """(x, y, z) of the goal (world NED, m) from the shared `GoalTerms`."""
    end_time: float = math.inf
    """Time (s) at which the maneuver ends by itself, the rotors cut on the ground (land: 20 s); inf: it
    runs until the flight's duration. A maneuver that ends by itself is scored over [HOLD_TIME, end_time]
    and also by its touchdown (the vertical speed and horizontal error of its last row)."""


MANEUVER_REGISTRY: dict[str, Maneuver] = {
    "hover": Maneuver(lambda g: (g["zero"], g["zero"], g["zero"])),
    "land": Maneuver(lambda g: (g["zero"], g["zero"], g["land_z"]), end_time=HOLD_TIME + LAND_DEPTH / LAND_RATE),
    "circle_xy": Maneuver(lambda g: (g["sin_a"], g["one_minus_cos"], g["zero"])),
    "circle_yz": Maneuver(lambda g: (g["zero"], g["sin_a"], -g["one_minus_cos"])),
    "saddle": Maneuver(lambda g: (g["sin_a"], g["one_minus_cos"], g["saddle_z"])),
}
"""The evaluation maneuvers of SPEC section 5, in its order (their trajectory kinds are 0, 1, ...)."""
MANEUVERS = tuple(MANEUVER_REGISTRY)
"""The evaluation maneuvers' names, in SPEC section 5 order."""
TRAJECTORY_NAMES = MANEUVERS + ("random", "curve")
"""Every trajectory kind; "random" and "curve" are the training generators."""


def maneuver_end_time(name: str) -> float:
    """Time (s) at which maneuver `name` ends by itself (inf: it does not)."""
    if name not in MANEUVER_REGISTRY:
        raise ValueError(f"unknown maneuver {name!r}; choose one of {list(MANEUVERS)}")
    return MANEUVER_REGISTRY[name].end_time


def ends_on_the_ground(name: str) -> bool:
    """Whether maneuver `name` ends by itself with a touchdown (land), which is then scored too."""
    return math.isfinite(maneuver_end_time(name))


NUM_WAYPOINTS = 5
"""Waypoints of the random trajectory (the first is the origin)."""


@struct.dataclass
class Trajectory:
    """A goal path: `kind` indexes TRAJECTORY_NAMES; `waypoints` (K, 3) and
    `segment_time` (s) are used by the "random" kind only."""

    kind: jax.Array
    waypoints: jax.Array
    segment_time: jax.Array
    curve: jax.Array = struct.field(default_factory=lambda: jnp.zeros((4, 3)))
    """"curve" kind: rows c1, s1, c2, s2 (m) per axis of
    p(t) = sum_h c_h sin(h w tau) + s_h (cos(h w tau) - 1), tau = max(t - curve_hold, 0),
    that is A_h (sin(h w tau + phi_h) - sin(phi_h)) with c_h = A_h cos(phi_h), s_h = A_h sin(phi_h)."""
    curve_rate: jax.Array = struct.field(default_factory=lambda: jnp.zeros(()))
    """w of the "curve" kind (rad/s)."""
    curve_hold: jax.Array = struct.field(default_factory=lambda: jnp.zeros(()))
    """Time (s) the "curve" goal holds the origin before it moves."""


def trajectory_index(name: str) -> int:
    """Index of a trajectory name; a clear error for unknown names."""
    if name not in TRAJECTORY_NAMES:
        raise ValueError(f"unknown trajectory {name!r}; choose one of {list(TRAJECTORY_NAMES)}")
    return TRAJECTORY_NAMES.index(name)


def make_trajectory(name: str) -> Trajectory:
    """A fixed SPEC maneuver (or an all-origin "random" placeholder)."""
    return Trajectory(
        kind=jnp.asarray(trajectory_index(name), jnp.int32),
        waypoints=jnp.zeros((NUM_WAYPOINTS, 3)),
        segment_time=jnp.asarray(1.0),
    )


def random_waypoint_trajectory(
    key: jax.Array, radius: float = 1.0, segment_time: tuple[float, float] = (2.0, 4.0)
) -> Trajectory:
    """Training paths: from the origin through NUM_WAYPOINTS - 1 random points
    within a ball of `radius` (m), each leg lasting U(segment_time) s and
    shaped by a smoothstep so the goal stops at every waypoint (continuous
    velocity). Hovering at a random point is the case of legs to one point."""
    k_dir, k_rad, k_time = jax.random.split(key, 3)
    n = NUM_WAYPOINTS - 1
    direction = jax.random.normal(k_dir, (n, 3))
    direction = direction / jnp.linalg.norm(direction, axis=-1, keepdims=True)
    # Radius ~ radius * U^(1/3) draws points uniformly in the ball.
    dist = radius * jax.random.uniform(k_rad, (n, 1)) ** (1.0 / 3.0)
    points = jnp.concatenate([jnp.zeros((1, 3)), direction * dist], axis=0)
    leg = jax.random.uniform(k_time, (), minval=segment_time[0], maxval=segment_time[1])
    return Trajectory(kind=jnp.asarray(trajectory_index("random"), jnp.int32), waypoints=points, segment_time=leg)


def random_curve(key: jax.Array, rate: tuple[float, float] = (0.15, 0.45), amplitude: float = 1.0) -> dict:
    """The draws of a "curve" path (fields of `Trajectory`): per axis, a first harmonic of
    amplitude U(-amplitude, amplitude) m and a second of U(-amplitude / 2, amplitude / 2) m,
    phases U(0, 2 pi), one rate w ~ U(rate) rad/s, and a hold at the origin of U(0, 5) s.
    The family holds circles and saddles of random size, plane, rate and direction: the goal
    keeps moving for a whole episode, which the waypoint paths (stopping at each waypoint)
    never ask of the policy."""
    k_a1, k_a2, k_phase, k_rate, k_hold = jax.random.split(key, 5)
    a1 = jax.random.uniform(k_a1, (3,), minval=-amplitude, maxval=amplitude)
    a2 = jax.random.uniform(k_a2, (3,), minval=-0.5 * amplitude, maxval=0.5 * amplitude)
    phase = jax.random.uniform(k_phase, (2, 3), minval=0.0, maxval=2.0 * math.pi)
    rows = [a1 * jnp.cos(phase[0]), a1 * jnp.sin(phase[0]), a2 * jnp.cos(phase[1]), a2 * jnp.sin(phase[1])]
    return {"curve": jnp.stack(rows),
            "curve_rate": jax.random.uniform(k_rate, (), minval=rate[0], maxval=rate[1]),
            "curve_hold": jax.random.uniform(k_hold, (), minval=0.0, maxval=HOLD_TIME)}


# pi/2 in three parts for a Cody-Waite argument reduction: n * _PIO2[0] is exact for |n| < 2**16.
_PIO2 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)


def _sincos(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(sin x, cos x), vectorisable in float32.

    XLA's CPU backend turns `sin` and `cos` into one scalar libm call per element
    (5-7 ns each at the arguments met here; a step needs six). In float32 this
    is a Cody-Waite reduction to [-pi/4, pi/4] and the Cephes sinf/cosf
    polynomials, all elementwise arithmetic: max abs error 7.7e-8 for |x| < 1e4,
    within 6e-8 (one float32 ulp at 1) of libm. Other dtypes use `jnp.sin`/`jnp.cos`.
    """
    x = jnp.asarray(x)
    if x.dtype != jnp.float32:
        return jnp.sin(x), jnp.cos(x)
    n = jnp.round(x * 0.63661977236758134)
    r = ((x - n * _PIO2[0]) - n * _PIO2[1]) - n * _PIO2[2]
    z = r * r
    s = ((-1.9515295891e-4 * z + 8.3321608736e-3) * z - 1.6666654611e-1) * z * r + r
    c = ((2.443315711809948e-5 * z - 1.388731625493765e-3) * z + 4.166664568298827e-2) * z * z - 0.5 * z + 1.0
    q = n.astype(jnp.int32) & 3
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


def goal_components(traj: Trajectory, t: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`goal_position` as three scalars (x, y, z).

    Every kind is evaluated and each component is picked with `select_n` (under
    `vmap` a `lax.switch` is a select over all branches anyway): the kinds share
    one sine and cosine of the circle phase, the random kind picks its waypoints
    by a select rather than a gather, and no (3,) vector is built per branch.
    """
    dtype = jnp.result_type(float)  # float32, or float64 under x64, whatever dtype t has
    t = jnp.asarray(t, dtype)
    tau = jnp.maximum(t - HOLD_TIME, 0.0)
    zero = 0.0 * tau
    sin_a, cos_a = _sincos(CIRCLE_RATE * tau)
    terms = {
        "zero": zero,
        "sin_a": CIRCLE_RADIUS * sin_a,
        "one_minus_cos": CIRCLE_RADIUS * (1.0 - cos_a),
        "saddle_z": -0.5 * _sincos(2.0 * (CIRCLE_RATE * tau))[0],
        "land_z": jnp.minimum(LAND_RATE * tau, LAND_DEPTH),
    }

    # Random waypoints: legs start at t = 0 (no hold); waypoint i is reached at t = i * segment_time.
    wp = traj.waypoints.astype(dtype)
    n = wp.shape[0]
    s = jnp.clip(t / traj.segment_time.astype(dtype), 0.0, n - 1.0)
    i = jnp.minimum(jnp.floor(s), n - 2.0).astype(jnp.int32)
    f = s - i
    smooth = f * f * (3.0 - 2.0 * f)
    i = jnp.clip(i, 0, n - 2)  # as a gather clamps its index
    random = []
    for c in range(3):
        start = jax.lax.select_n(i, *(wp[j, c] for j in range(n - 1)))
        stop = jax.lax.select_n(i, *(wp[j + 1, c] for j in range(n - 1)))
        random.append(start + smooth * (stop - start))

    # Curve: two harmonics per axis, shifted so that the goal starts at the origin (one sincos each).
    cv = traj.curve.astype(dtype)
    phase = traj.curve_rate.astype(dtype) * jnp.maximum(t - traj.curve_hold.astype(dtype), 0.0)
    (sin1, cos1), (sin2, cos2) = _sincos(phase), _sincos(2.0 * phase)
    curve = [cv[0, c] * sin1 + cv[1, c] * (cos1 - 1.0) + cv[2, c] * sin2 + cv[3, c] * (cos2 - 1.0) for c in range(3)]

    # One (x, y, z) per kind, in TRAJECTORY_NAMES order: the registry's maneuvers, then random and curve.
    kinds = [m.goal(terms) for m in MANEUVER_REGISTRY.values()] + [tuple(random), tuple(curve)]
    kind = jnp.clip(traj.kind, 0, len(TRAJECTORY_NAMES) - 1)  # as lax.switch clamps its index
    return tuple(jax.lax.select_n(kind, *(jnp.asarray(k[c], dtype) for k in kinds)) for c in range(3))


def goal_position(traj: Trajectory, t: jax.Array) -> jax.Array:
    """Goal p_goal(t) (world NED, m, shape (3,)) of `traj` at time t (s).

    Maneuvers hold the origin for t < HOLD_TIME and follow SPEC section 5 after.
    """
    return jnp.stack(goal_components(traj, t))


def end_time(traj: Trajectory) -> jax.Array:
    """Time (s) at which the maneuver ends by itself (`Maneuver.end_time`): land cuts the rotors
    when its goal reaches 1.5 m down (t = 20 s); every other kind runs on (inf)."""
    ends = [(trajectory_index(name), m.end_time) for name, m in MANEUVER_REGISTRY.items() if math.isfinite(m.end_time)]
    out = jnp.where(traj.kind == ends[0][0], ends[0][1], jnp.inf) if ends else jnp.full(jnp.shape(traj.kind), jnp.inf)
    for index, end in ends[1:]:
        out = jnp.where(traj.kind == index, end, out)
    return out


def wind_speed(level: jax.Array, t: jax.Array) -> jax.Array:
    """Gust magnitude s(t) of SPEC section 5 for wind level V (m/s)."""
    gust = 1.5 * _sincos(0.7 * t)[0] + 1.1 * _sincos(1.2 * t - 1.3)[0] + 0.8 * _sincos(2.3 * t - 2.0)[0]
    return jnp.maximum(0.0, level + 0.25 * level * gust)


def wind_velocity(level: jax.Array, direction: jax.Array, t: jax.Array) -> jax.Array:
    """Wind v_wind(t) = s(t) d (world NED, m/s); `direction` is a unit (3,)."""
    return wind_speed(level, t) * direction


def sample_wind_direction(key: jax.Array) -> jax.Array:
    """Unit wind direction: heading U[0, 360) deg, elevation U[-15, 15] deg.

    Elevation is measured up from the horizontal plane (NED z is down)."""
    k_head, k_elev = jax.random.split(key)
    heading = jax.random.uniform(k_head, (), minval=0.0, maxval=2.0 * math.pi)
    elevation = jnp.deg2rad(jax.random.uniform(k_elev, (), minval=-15.0, maxval=15.0))
    horizontal = jnp.cos(elevation)
    return jnp.stack([horizontal * jnp.cos(heading), horizontal * jnp.sin(heading), -jnp.sin(elevation)])
