"""The single-rotor-failure task of SPEC section 4 as a Brax `Env`.

`QuadrotorEnv(config, params)` follows Brax's contract: `reset(rng) -> State`,
`step(state, action) -> State`, with `observation_size` and `action_size`.
Each reset draws the failed rotor, the initial perturbation, the goal
trajectory, the wind and (optionally) the vehicle parameters afresh. What
changes within an episode (rigid body, PWMs, step counter) is the
`pipeline_state` (`EnvState`); the per-episode draws live in `state.info`, so a
vmapped batch has one draw per environment. Use `quadjax.task.wrappers.wrap_for_training` for batched training with
resets that draw new failures (Brax's own AutoResetWrapper would replay the
first draw of each slot forever).

Episode rules: the episode is *truncated* at `episode_length` steps or when the
maneuver ends (land); it *terminates* on a crash (non-finite state, or goal
error above `crash_distance`). Because every reward is negative, a crash pays
a constant penalty, `worst_step_reward * (1 + crash_penalty_steps)`: at least the
worst discounted future of staying in the air, and the same at every step, since
the observation has no clock and time limits are bootstrapped (SPEC section 4).
`state.info["truncation"]` is 1 on time-limit ends (bootstrap through them).
With `episode_length=None` the env has no time limit of its own and Brax's
`EpisodeWrapper` can impose one.

Example (one vehicle; `jax.vmap` or `quadjax.task.wrappers.wrap_for_training` for a batch)::

    import jax, jax.numpy as jnp
    from quadjax.task.env import EnvConfig, QuadrotorEnv
    env = QuadrotorEnv(EnvConfig(failed_rotors=(1,), trajectories=("saddle",), wind_range=(2.0, 2.0)))
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = jax.jit(env.step)(state, jnp.zeros(4))   # action 0 holds the PWMs
    state.obs, state.reward, state.done, state.info["goal"]

Action (4,) in [-1, 1]: the PWM of rotor i changes by `action_scale * a_i` (0.15)
per 0.01 s step, clipped to [0, 1]; the failed rotor's PWM stays 0 and its action
is ignored; the commanded rotor speed is `u * w_max`.

Observation (22,) float32, SPEC section 4, computed after the step:
`[0:3]` goal error p_goal - p (m, world NED) · `[3:12]` R(q) row-major (body FRD
to world) · `[12:15]` velocity (m/s, world) · `[15:18]` body rates p, q, r (rad/s,
body) · `[18:22]` PWM of rotors 1..4 (0 for the failed rotor). `observation` builds
it from a `dynamics.QuadState`; `observation_normalization` gives the fixed scaling
the trainer's networks use (stored in every exported policy).

Reward (`reward`): -c1 tanh(c2 |e|) - sum_i |u_i,t - u_i,t-1| / c3 with c1 = 10,
c2 = 0.2 /m, c3 = 10 (PWM units) by default (`EnvConfig.reward_*`); `reward_terms` gives its
terms by name. Each step logs them in `state.metrics` as `reward_distance`, `reward_smoothness`
and `reward_crash` (the crash penalty, charged instead of the other two on the step that
crashes), whose sum is `state.reward` exactly (float32, the default dtype).

`state.info` (one entry per environment of a batch): `failed_rotor` (1..4, 0 for
none), `alive` (mask (4,)), `trajectory` (`trajectories.Trajectory`), `goal` (m,
the current p_goal), `wind_level` (V, m/s) and `wind_direction` (unit (3,)),
`params` (the episode's `QuadParams`), `truncation`, `crashed` (0/1 floats) and
`rng`. `state.metrics["distance"]` is |e| (m), `state.metrics["reward_<term>"]` the reward's
terms (`REWARD_METRICS`). `state.pipeline_state` is an
`EnvState` (the rigid body and motors, the PWMs, the step counter).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import struct

from quadjax.sim import dynamics, trajectories
from quadjax.sim.params import QuadParams, check_rotor, make_params, validate_params
from quadjax.sim.randomization import StartDistribution
from quadjax.task._brax import Env, State

__all__ = ["EnvConfig", "EnvState", "QuadrotorEnv", "OBSERVATION_SIZE", "ACTION_SIZE", "observation", "reward",
           "reward_terms", "REWARD_METRICS", "observation_normalization"]

OBSERVATION_SIZE = 22
ACTION_SIZE = 4

REWARD_METRICS = {
    "reward_distance": "-c1 tanh(c2 |e|): the goal error's term (0 on the step that crashes)",
    "reward_smoothness": "-sum_i |u_i,t - u_i,t-1| / c3: the PWM changes' term (0 on the step that crashes)",
    "reward_crash": "the constant crash penalty on the step that crashes, 0 otherwise",
}
"""The reward's terms as each step logs them in `state.metrics`, by name; they sum to `state.reward`."""


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Task settings (static: changing one recompiles). Defaults follow the paper
    and SPEC sections 4 and 5."""

    failed_rotors: tuple[int, ...] = (1,)
    """Rotors (SPEC numbering 1..4) one of which fails at reset, drawn uniformly.
    (1,) is the paper; (1, 2, 3, 4) any rotor; () no failure."""
    trajectories: tuple[str, ...] = ("hover",)
    """Goal trajectories drawn uniformly at reset: SPEC maneuvers, "random" and/or "curve"."""
    wind_range: tuple[float, float] = (0.0, 0.0)
    """Wind level V (m/s) drawn uniformly in this range at reset (SPEC section 5 gusts)."""
    random_radius: float = 1.0
    """Radius (m) of the ball the random waypoints are drawn in."""
    random_segment_time: tuple[float, float] = (2.0, 4.0)
    """Duration range (s) of each leg of the random trajectory."""
    curve_rate: tuple[float, float] = (0.15, 0.45)
    """Range of the rate w (rad/s) of the "curve" trajectory (the SPEC circles: 0.314)."""
    curve_amplitude: float = 1.0
    """Largest first-harmonic amplitude (m) per axis of the "curve" trajectory (second: half)."""
    episode_length: int | None = 1000
    """Steps per episode: 1000 (10 s) for training, 4000 (40 s) for evaluation.
    None: no time limit of the env's own, for Brax's EpisodeWrapper to impose one
    (it reports the truncation)."""
    tilt_deg: tuple[float, float] = (1.25, 5.0)
    """Initial tilt (deg) about a uniformly random axis: SPEC section 5's seeds draw [1.25, 5] (the
    default); the training presets widen it to train on more than the test draws."""
    body_rate_max: float = 0.25
    """Initial body rates uniform in [-x, x] rad/s per axis."""
    velocity_max: float = 0.125
    """Initial velocity uniform in [-x, x] m/s per axis."""
    pwm_noise: float = 0.0
    """Initial PWM of each live rotor u_h + U(-x, x), its speed at the matching steady state
    (0: SPEC section 4, all rotors exactly at hover)."""
    action_scale: float = 0.15
    """PWM change per step at |a| = 1."""
    crash_distance: float = 3.0
    """A goal error above this (m) is a crash and ends the episode."""
    reward_distance_weight: float = 10.0
    """c1 of the reward."""
    reward_distance_scale: float = 0.2
    """c2 of the reward (1/m)."""
    reward_smoothness_divisor: float = 10.0
    """c3 of the reward (PWM units)."""
    crash_penalty_steps: int = 100
    """A crash is charged `worst_step_reward * (1 + crash_penalty_steps)`, a constant (SPEC
    section 4: it must not depend on the steps left). 100 = 1 / (1 - 0.99) meets SPEC's bound
    worst_step / (1 - gamma) for a discount up to 0.99; `TrainConfig.validate` requires at least
    1 / (1 - sac.gamma) - 1."""
    pwm_clip_gradient: float = 0.0
    """Derivative the PWM clip to [0, 1] passes where it clips (its values are unchanged). 0 is
    the exact derivative. Refinement may leak a little: a rotor held at 0 or 1 then still
    tells the gradient what more or less of it would do (`TrainConfig.refine.clip_gradient`)."""

    def __post_init__(self) -> None:
        # The tuple fields: a list becomes a tuple (the config is a static, hashable argument of
        # the jitted code); a bare value is refused (a string would read as its letters).
        for name, example in (("failed_rotors", "(2,)"), ("trajectories", "('saddle',)"), ("wind_range", "(0.0, 2.0)"),
                              ("random_segment_time", "(2.0, 4.0)"), ("curve_rate", "(0.15, 0.45)"),
                              ("tilt_deg", "(1.25, 5.0)")):
            value = getattr(self, name)
            if isinstance(value, list):
                object.__setattr__(self, name, value := tuple(value))
            if not isinstance(value, tuple):
                raise ValueError(f"EnvConfig.{name} must be a tuple, e.g. {example}, got {value!r}")
        for r in self.failed_rotors:
            check_rotor(r, "each of EnvConfig.failed_rotors")
        if len(set(self.failed_rotors)) != len(self.failed_rotors):
            raise ValueError(f"EnvConfig.failed_rotors has repeats: {self.failed_rotors}")
        if not self.trajectories:
            raise ValueError("EnvConfig.trajectories must name at least one trajectory")
        for name in self.trajectories:
            trajectories.trajectory_index(name)
        for name in ("wind_range", "tilt_deg", "random_segment_time", "curve_rate"):
            if len(getattr(self, name)) != 2:
                raise ValueError(f"EnvConfig.{name} must be a (low, high) pair, got {getattr(self, name)!r}")
        lo, hi = self.wind_range
        if not (0.0 <= lo <= hi and math.isfinite(hi)):
            raise ValueError(f"EnvConfig.wind_range must satisfy 0 <= low <= high, got {self.wind_range}")
        if self.episode_length is not None and self.episode_length < 1:
            raise ValueError(f"EnvConfig.episode_length must be >= 1 or None, got {self.episode_length}")
        t0, t1 = self.tilt_deg
        if not (0.0 <= t0 <= t1 <= 180.0):
            raise ValueError(f"EnvConfig.tilt_deg must satisfy 0 <= low <= high <= 180, got {self.tilt_deg}")
        s0, s1 = self.random_segment_time
        if not (0.0 < s0 <= s1):
            raise ValueError(
                f"EnvConfig.random_segment_time must satisfy 0 < low <= high, got {self.random_segment_time}"
            )
        w0, w1 = self.curve_rate
        if not (0.0 < w0 <= w1):
            raise ValueError(f"EnvConfig.curve_rate must satisfy 0 < low <= high, got {self.curve_rate}")
        positive = ("random_radius", "curve_amplitude", "action_scale", "crash_distance", "reward_distance_scale",
                    "reward_smoothness_divisor")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"EnvConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.pwm_clip_gradient <= 1.0:
            raise ValueError(f"EnvConfig.pwm_clip_gradient must be in [0, 1], got {self.pwm_clip_gradient!r}")
        if not 0.0 <= self.pwm_noise <= 0.5:
            raise ValueError(f"EnvConfig.pwm_noise must be in [0, 0.5], got {self.pwm_noise!r}")
        for name in ("body_rate_max", "velocity_max", "reward_distance_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"EnvConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not isinstance(self.crash_penalty_steps, int) or self.crash_penalty_steps < 0:
            raise ValueError(f"EnvConfig.crash_penalty_steps must be an integer >= 0, got {self.crash_penalty_steps!r}")

    @property
    def start(self) -> StartDistribution:
        """The distribution of the state at the failure that these fields describe."""
        return StartDistribution(tilt_min_deg=self.tilt_deg[0], tilt_max_deg=self.tilt_deg[1],
                                 body_rate_max=self.body_rate_max, velocity_max=self.velocity_max,
                                 pwm_noise=self.pwm_noise)

    @property
    def worst_step_reward(self) -> float:
        """Lowest reward one step can give: full distance term, every rotor moving fully."""
        return -(self.reward_distance_weight + 4 * self.action_scale / self.reward_smoothness_divisor)


def observation(state: dynamics.QuadState, goal: jax.Array, pwm: jax.Array) -> jax.Array:
    """SPEC section 4 observation (22,) float32: goal error, R(q) row-major,
    velocity, body rates, PWM."""
    x = dynamics.state_components(state)
    return _observation(tuple(goal[i] - x[i] for i in range(3)), x, pwm)


def reward_terms(config: EnvConfig, error: jax.Array, pwm: jax.Array, prev_pwm: jax.Array) -> dict[str, jax.Array]:
    """The terms of the SPEC section 4 reward by name: `distance` -c1 tanh(c2 |e|) and
    `smoothness` -sum |u_t - u_{t-1}| / c3; `reward` is their sum."""
    du = jnp.abs(pwm - prev_pwm)
    return {
        "distance": -config.reward_distance_weight * jnp.tanh(config.reward_distance_scale * _norm3(error)),
        "smoothness": -((du[0] + du[1] + du[2] + du[3]) / config.reward_smoothness_divisor),
    }


def reward(config: EnvConfig, error: jax.Array, pwm: jax.Array, prev_pwm: jax.Array) -> jax.Array:
    """SPEC section 4 reward: -c1 tanh(c2 |e|) - sum |u_t - u_{t-1}| / c3 (`reward_terms` summed)."""
    terms = reward_terms(config, error, pwm, prev_pwm)
    return terms["distance"] + terms["smoothness"]


def _clip_pwm(pwm: jax.Array, gradient_outside: float) -> jax.Array:
    """clip(pwm, 0, 1), whose derivative is `gradient_outside` (not 0) where it clips."""
    clipped = jnp.clip(pwm, 0.0, 1.0)
    if not gradient_outside:
        return clipped
    outside = jax.lax.stop_gradient((pwm < 0.0) | (pwm > 1.0)).astype(pwm.dtype)
    return clipped + gradient_outside * outside * (pwm - jax.lax.stop_gradient(pwm))


# The step works on scalar components (as `dynamics` does): under `vmap` each one is a
# contiguous (N,) array, and nothing is packed into a small vector until the state is.
def _norm3(e) -> jax.Array:
    """Euclidean norm of a 3-vector given as a (3,) array or three scalars."""
    return jnp.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])


def _observation(error, x, pwm: jax.Array) -> jax.Array:
    """`observation` from the goal error (three scalars) and the state's 21 components."""
    qw, qx, qy, qz = x[3:7]
    rot = (  # R(q) row-major, as dynamics.quat_to_rotation
        1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy),
        2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx),
        2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy),
    )
    parts = tuple(error) + rot + tuple(x[7:13]) + tuple(pwm[i] for i in range(4))
    return jnp.stack([jnp.asarray(v).astype(jnp.float32) for v in parts])


def initial_perturbation(key: jax.Array, params: QuadParams, alive: jax.Array,
                         start: StartDistribution | EnvConfig) -> tuple[dynamics.QuadState, jax.Array]:
    """The state and PWMs (4,) at the failure: hover at the origin, perturbed as `start`
    says (SPEC section 5 seeds by default): a tilt about a uniform random axis, uniform
    body rates and velocity, and PWMs near hover (live rotors at the matching speed)."""
    if isinstance(start, EnvConfig):
        start = start.start
    k_axis, k_angle, k_rate, k_vel = jax.random.split(key, 4)
    k_pwm = jax.random.fold_in(key, 5)  # a key of its own: the SPEC seeds stay what they were
    axis = jax.random.normal(k_axis, (3,))
    axis = axis / jnp.linalg.norm(axis)
    angle = jnp.deg2rad(jax.random.uniform(k_angle, (), minval=start.tilt_min_deg, maxval=start.tilt_max_deg))
    quat = jnp.concatenate([jnp.cos(angle / 2)[None], jnp.sin(angle / 2) * axis])
    rates = jax.random.uniform(k_rate, (3,), minval=-start.body_rate_max, maxval=start.body_rate_max)
    vel = jax.random.uniform(k_vel, (3,), minval=-start.velocity_max, maxval=start.velocity_max)
    hover = dynamics.hover_state(params, alive)
    dtype = hover.position.dtype
    noise = jax.random.uniform(k_pwm, (4,), minval=-start.pwm_noise, maxval=start.pwm_noise)
    pwm = jnp.clip(params.u_hover + noise, 0.0, 1.0) * alive
    speed = hover.rotor_speed + ((pwm - params.u_hover * alive) * params.w_max).astype(dtype)  # exactly w_h at 0 noise
    quad = hover.replace(quaternion=quat.astype(dtype), body_rates=rates.astype(dtype), velocity=vel.astype(dtype),
                         rotor_speed=speed)
    return quad, pwm.astype(jnp.float32)


ParamsRandomizer = Callable[[jax.Array, QuadParams], QuadParams]


@struct.dataclass
class EnvState:
    """Everything that changes within an episode; Brax's `State.pipeline_state`.

    Keeping the PWMs and the step counter here (not in `info`) means a wrapper
    that restores `pipeline_state` to restart an episode (Brax's own
    AutoResetWrapper does) restarts the clock and the motors too."""

    quad: dynamics.QuadState
    """Rigid body and motor state (SPEC section 1)."""
    pwm: jax.Array
    """Current PWM u of rotors 1..4 (the failed one is 0), float32 (4,)."""
    step: jax.Array
    """Steps taken in this episode, int32; time t = step * dt."""


class QuadrotorEnv(Env):
    """Quadrotor with one failed rotor, flying to a moving goal (SPEC section 4).

    Args:
      config: task settings (`EnvConfig`).
      params: vehicle parameters; default `make_params("paper")`.
      randomize_params: optional pure `fn(key, params) -> params` applied at
        every reset (domain randomisation); the result is kept in
        `state.info["params"]` so each environment of a batch has its own.
    """

    def __init__(
        self,
        config: EnvConfig | None = None,
        params: QuadParams | None = None,
        randomize_params: ParamsRandomizer | None = None,
    ):
        self.config = config if config is not None else EnvConfig()
        self.params = validate_params(params) if params is not None else make_params("paper")
        self.randomize_params = randomize_params
        self._failed = jnp.asarray(self.config.failed_rotors or (0,), jnp.int32)
        self._kinds = jnp.asarray([trajectories.trajectory_index(n) for n in self.config.trajectories], jnp.int32)

    # -- Brax Env interface ---------------------------------------------------
    @property
    def observation_size(self) -> int:
        """22: the SPEC section 4 observation (see the module docstring for its layout)."""
        return OBSERVATION_SIZE

    @property
    def action_size(self) -> int:
        """4: one PWM change per rotor, in [-1, 1]."""
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        """"quadjax": the dynamics are this package's own, not a Brax physics pipeline."""
        return "quadjax"

    def reset(self, rng: jax.Array) -> State:
        """Start an episode: draw failure, perturbation, trajectory, wind, params."""
        return self.reset_to(rng)

    def reset_to(self, rng: jax.Array, *, params: QuadParams | None = None, failed_rotor: jax.Array | None = None,
                 trajectory_kind: jax.Array | None = None, wind_level: jax.Array | None = None,
                 start: StartDistribution | None = None) -> State:
        """`reset` with some of the episode's draws given instead of drawn (traced values
        allowed, for a vmapped batch of chosen cases): the vehicle, the failed rotor (1..4, 0
        for none), the trajectory kind (`trajectories.trajectory_index`), the wind level, the
        distribution of the start. Every other draw uses the same key as in `reset(rng)`, so
        seed i keeps its perturbation and wind direction whatever is fixed. The vehicle given
        here is stepped only by an env built with `randomize_params` (it reads `info["params"]`)."""
        cfg = self.config
        keys = jax.random.split(rng, 8)
        if params is None:
            params = self.params if self.randomize_params is None else self.randomize_params(keys[0], self.params)

        # Failed rotor (1..4, 0 for none) and the working-rotor mask.
        if failed_rotor is None:
            failed = jax.random.choice(keys[1], self._failed) if cfg.failed_rotors else jnp.asarray(0, jnp.int32)
        else:
            failed = jnp.asarray(failed_rotor, jnp.int32)
        alive = dynamics.alive_mask(failed - 1)

        quad, pwm = initial_perturbation(keys[2], params, alive, cfg.start if start is None else start)

        kind = jax.random.choice(keys[3], self._kinds) if trajectory_kind is None else trajectory_kind
        random_traj = trajectories.random_waypoint_trajectory(keys[4], cfg.random_radius, cfg.random_segment_time)
        curve = trajectories.random_curve(jax.random.fold_in(keys[4], 1), cfg.curve_rate, cfg.curve_amplitude)
        traj = random_traj.replace(kind=jnp.asarray(kind, jnp.int32), **curve)

        if wind_level is None:
            wind_level = jax.random.uniform(keys[5], (), minval=cfg.wind_range[0], maxval=cfg.wind_range[1])
        wind_dir = trajectories.sample_wind_direction(keys[6])

        goal = trajectories.goal_position(traj, 0.0)
        zero = jnp.zeros((), jnp.float32)
        info = {
            "alive": alive,
            "failed_rotor": failed,
            "trajectory": traj,
            "wind_level": jnp.asarray(wind_level, jnp.float32),
            "wind_direction": wind_dir,
            "params": params,
            "goal": goal.astype(jnp.float32),
            "truncation": zero,
            "crashed": zero,
            "rng": keys[7],
        }
        metrics = {"distance": jnp.linalg.norm(goal - quad.position).astype(jnp.float32),
                   **{name: zero for name in REWARD_METRICS}}
        env_state = EnvState(quad=quad, pwm=pwm, step=jnp.zeros((), jnp.int32))
        return State(pipeline_state=env_state, obs=observation(quad, goal, pwm), reward=zero, done=zero,
                     metrics=metrics, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """One 0.01 s control step. Obs and reward come from the new state."""
        # On scalar components: the state is unpacked from and packed into its vectors once.
        cfg, info, current = self.config, state.info, state.pipeline_state
        params: QuadParams = info["params"] if self.randomize_params is not None else self.params
        dtype = current.quad.position.dtype
        alive = info["alive"]
        t = current.step.astype(jnp.float32) * params.dt

        if jnp.shape(action) != current.pwm.shape:  # static: checked once, while tracing
            raise ValueError(f"action must have shape {current.pwm.shape} (a PWM change per rotor, in [-1, 1]), "
                             f"got {jnp.shape(action)}")
        # PWM update; the failed rotor is held at 0 whatever the action says.
        action = jnp.clip(action, -1.0, 1.0)
        pwm = (_clip_pwm(current.pwm + cfg.action_scale * action, cfg.pwm_clip_gradient) * alive).astype(jnp.float32)
        w_cmd = pwm.astype(dtype) * params.w_max
        gust = trajectories.wind_speed(info["wind_level"], t)
        wind = tuple((gust * info["wind_direction"][i]).astype(dtype) for i in range(3))
        x = dynamics.rk4_components(params, dynamics.state_components(current.quad),
                                    tuple(w_cmd[i] for i in range(4)), wind, tuple(alive[i] for i in range(4)))
        quad = dynamics.state_from_components(x)

        step = current.step + 1
        t_next = step.astype(jnp.float32) * params.dt
        goal = trajectories.goal_components(info["trajectory"], t_next)
        error = tuple(g - p for g, p in zip(goal, x[0:3], strict=True))
        distance = _norm3(error)

        # Crash: non-finite state or too far from the goal. Keep NaNs out of obs.
        # |x| < inf is isfinite(x) (NaN compares false) and vectorises; XLA's CPU is-finite does not.
        finite = functools.reduce(jnp.logical_and, (jnp.abs(xi) < jnp.inf for xi in x))
        crashed = jnp.logical_or(~finite, distance > cfg.crash_distance)
        obs = _observation(error, x, pwm)
        obs = jnp.where(finite, obs, jnp.zeros_like(obs))
        terms = reward_terms(cfg, error, pwm, current.pwm)
        r = (terms["distance"] + terms["smoothness"]).astype(jnp.float32)

        # Time limit: the episode length or the end of the maneuver (land).
        time_up = t_next >= trajectories.end_time(info["trajectory"]) - 0.5 * params.dt
        if cfg.episode_length is not None:
            time_up = jnp.logical_or(time_up, step >= cfg.episode_length)
        # Markov: the same at every step, whatever the steps left (SPEC section 4).
        crash_reward = jnp.float32(cfg.worst_step_reward * (1.0 + cfg.crash_penalty_steps))
        charged = jnp.logical_or(crashed, ~(jnp.abs(r) < jnp.inf))  # the steps that pay the crash penalty
        r = jnp.where(crashed, crash_reward, r)
        r = jnp.where(jnp.abs(r) < jnp.inf, r, crash_reward)
        zero = jnp.zeros((), jnp.float32)
        logged = {f"reward_{name}": jnp.where(charged, zero, term.astype(jnp.float32)) for name, term in terms.items()}
        logged["reward_crash"] = jnp.where(charged, crash_reward, zero)
        done = jnp.logical_or(crashed, time_up)
        truncation = jnp.logical_and(time_up, ~crashed)

        new_info = {
            **info,
            "goal": jnp.stack(goal).astype(jnp.float32),
            "truncation": truncation.astype(jnp.float32),
            "crashed": crashed.astype(jnp.float32),
        }
        metrics = {**state.metrics, "distance": distance.astype(jnp.float32), **logged}
        return state.replace(pipeline_state=EnvState(quad=quad, pwm=pwm, step=step), obs=obs, reward=r,
                             done=done.astype(jnp.float32), metrics=metrics, info=new_info)


def observation_normalization(error_scale: float = 1.0, velocity_scale: float = 1.0) -> tuple[jax.Array, jax.Array]:
    """Fixed (mean, std) that bring each observation entry to order one for the
    networks: goal error / `error_scale` m and velocity / `velocity_scale` m/s,
    rotation entries as they are, roll/pitch rates / 5 rad/s, yaw rate / 20 rad/s
    (the spin settles near 20 rad/s), PWM centred on 0.5 and divided by 0.25.
    A smaller error scale lets a small network resolve centimetre errors near
    the goal. Stored in every exported policy (SPEC section 6)."""
    mean = jnp.zeros(OBSERVATION_SIZE, jnp.float32).at[18:22].set(0.5)
    std = (jnp.ones(OBSERVATION_SIZE, jnp.float32).at[0:3].set(error_scale).at[12:15].set(velocity_scale)
           .at[15:18].set(jnp.array([5.0, 5.0, 20.0])).at[18:22].set(0.25))
    return mean, std
