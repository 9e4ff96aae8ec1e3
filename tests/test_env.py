"""The SPEC section 4 environment: Brax interface, observation, actions, reward,
termination, maneuvers and wind (section 5), config validation, fresh auto-resets."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference

from quadjax.sim import trajectories
from quadjax.sim.params import make_params
from quadjax.task import wrappers
from quadjax.task.env import REWARD_METRICS, EnvConfig, QuadrotorEnv

P = make_params()
T = 100
"""Steps of every single-env rollout here (= ENV's episode length): one compile."""

ENV = QuadrotorEnv(EnvConfig(failed_rotors=(1, 2, 3, 4), episode_length=T, wind_range=(0.0, 4.0),
                             trajectories=("hover", "circle_xy", "random")))
LAND = QuadrotorEnv(EnvConfig(failed_rotors=(), trajectories=("land",), episode_length=4000,
                              tilt_deg=(0.0, 0.0), body_rate_max=0.0, velocity_max=0.0))


def _scale_mass(key, params):
    return params.replace(mass=params.mass * jax.random.uniform(key, (), minval=0.7, maxval=1.3))


BATCH, SHORT = 8, 5
WRAPPED = QuadrotorEnv(EnvConfig(failed_rotors=(1, 2, 3, 4), episode_length=SHORT, wind_range=(1.0, 5.0)),
                       randomize_params=_scale_mass)


@functools.partial(jax.jit, static_argnums=0)
def reset(env, key):
    return env.reset(key)


@functools.partial(jax.jit, static_argnums=0)
def rollout(env, state, actions):
    """All states after each step, (T, ...), in one scan, without stopping at done."""
    def body(s, a):
        s = env.step(s, a)
        return s, s

    return jax.lax.scan(body, state, actions)[1]


def _failed(state) -> int:
    return int(state.info["failed_rotor"])


def _key_with_failed_rotor(rotor: int, trajectory: str | None = None):
    for i in range(200):
        key = jax.random.PRNGKey(i)
        state = reset(ENV, key)
        kind_ok = trajectory is None or int(state.info["trajectory"].kind) == trajectories.trajectory_index(trajectory)
        if _failed(state) == rotor and kind_ok:
            return key, state
    raise AssertionError(f"no key draws rotor {rotor} with trajectory {trajectory}")


def _birotor_actions(failed: int) -> np.ndarray:
    """Actions that stop the rotor opposite the failed one and bring the other two to the
    PWM that carries the weight: a yaw-spinning hover that survives the episode."""
    opposite = (failed + 1) % 4 + 1
    pair = [r for r in (1, 2, 3, 4) if r not in (failed, opposite)]
    u_pair = math.sqrt(P.mass * P.gravity / (2 * P.k_thrust)) / P.w_max
    a = np.zeros((T, 4), np.float32)
    a[:4, opposite - 1] = -1.0
    for r in pair:
        a[0, r - 1] = 1.0
        a[1, r - 1] = (u_pair - float(P.u_hover) - 0.15) / 0.15
    return a


def _random_actions(seed: int, failed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1.0, 1.0, (T, 4)).astype(np.float32) * 0.3
    a[:3] = 1.0  # drive the PWM into the upper clip
    a[3:12] = -1.0  # and into the lower clip
    a[20:25] = 1.7  # out-of-range actions are clipped to [-1, 1]
    a[:, failed - 1] = rng.uniform(-1.0, 1.0, T)
    return a


def _as_np(tree):
    return jax.tree.map(np.asarray, tree)


@pytest.fixture(scope="module")
def flight():
    """A surviving episode (rotor 2 failed, birotor actions) and a random-action one (rotor 3,
    random-waypoint goal)."""
    key2, s2 = _key_with_failed_rotor(2)
    key3, s3 = _key_with_failed_rotor(3, "random")
    a2, a3 = _birotor_actions(2), _random_actions(0, 3)
    return {
        "survive": (s2, a2, _as_np(rollout(ENV, s2, jnp.asarray(a2)))),
        "random": (s3, a3, _as_np(rollout(ENV, s3, jnp.asarray(a3)))),
    }


def test_brax_env_interface():
    from brax.envs.base import Env, State

    assert isinstance(ENV, Env)
    assert ENV.observation_size == 22 and ENV.action_size == 4
    s = reset(ENV, jax.random.PRNGKey(0))
    assert isinstance(s, State)
    assert s.obs.shape == (22,) and s.obs.dtype == jnp.float32
    assert s.reward.shape == () and s.done.shape == () and float(s.done) == 0.0
    assert s.pipeline_state.quad.position.shape == (3,)
    out = rollout(ENV, s, jnp.zeros((T, 4)))
    assert out.obs.shape == (T, 22) and out.obs.dtype == jnp.float32
    for action in (jnp.zeros(3), jnp.zeros((1, 4))):  # refused while tracing, naming the shape
        with pytest.raises(ValueError, match=r"action must have shape \(4,\) .* got \(" + str(action.shape[0])):
            ENV.step(s, action)
    assert out.reward.shape == (T,) and out.done.shape == (T,)
    assert out.info["truncation"].shape == (T,)


def test_reset_follows_spec_seeds():
    states = _as_np(jax.jit(jax.vmap(ENV.reset))(jax.random.split(jax.random.PRNGKey(1), 64)))
    quad, info = states.pipeline_state.quad, states.info
    failed = info["failed_rotor"]
    assert set(failed.tolist()) == {1, 2, 3, 4}
    np.testing.assert_array_equal(quad.position, 0.0)
    tilt = np.degrees(2 * np.arccos(np.clip(quad.quaternion[:, 0], -1, 1)))
    assert np.all((tilt > 1.25 - 1e-3) & (tilt < 5.0 + 1e-3)), tilt
    assert np.all(np.abs(quad.body_rates) <= 0.25) and np.abs(quad.body_rates).max() > 0.2
    assert np.all(np.abs(quad.velocity) <= 0.125) and np.abs(quad.velocity).max() > 0.1
    np.testing.assert_allclose(np.linalg.norm(quad.quaternion, axis=1), 1.0, atol=1e-6)
    for i, k in enumerate(failed):
        alive = np.ones(4)
        alive[k - 1] = 0.0
        np.testing.assert_allclose(quad.rotor_speed[i], float(P.w_hover) * alive, rtol=1e-6)
        np.testing.assert_allclose(states.pipeline_state.pwm[i], float(P.u_hover) * alive, rtol=1e-6)
        np.testing.assert_array_equal(states.obs[i, 18:22], states.pipeline_state.pwm[i])
        assert quad.rotor_speed[i, k - 1] == 0.0 and states.pipeline_state.pwm[i, k - 1] == 0.0
    np.testing.assert_array_equal(quad.rotor_accel, 0.0)
    assert np.all((info["wind_level"] >= 0.0) & (info["wind_level"] <= 4.0))
    np.testing.assert_allclose(np.linalg.norm(info["wind_direction"], axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(states.obs[:, 0:3], 0.0)  # every goal starts at the origin


@pytest.mark.parametrize("which", ["survive", "random"])
def test_observation_layout(flight, which):
    _, _, out = flight[which]
    quad, obs = out.pipeline_state.quad, out.obs
    np.testing.assert_allclose(obs[:, 0:3], out.info["goal"] - quad.position, atol=1e-6)
    rot = np.stack([reference.rotation(q.astype(np.float64)).reshape(9) for q in quad.quaternion])
    np.testing.assert_allclose(obs[:, 3:12], rot, atol=1e-6)
    np.testing.assert_array_equal(obs[:, 12:15], quad.velocity)
    np.testing.assert_array_equal(obs[:, 15:18], quad.body_rates)
    np.testing.assert_array_equal(obs[:, 18:22], out.pipeline_state.pwm)
    k = int(out.info["failed_rotor"][0]) - 1
    np.testing.assert_array_equal(obs[:, 18 + k], 0.0)
    # The goal is the trajectory's at the end of the step, t = (i + 1) dt.
    traj = jax.tree.map(lambda x: x[0], out.info["trajectory"])
    want = np.asarray(_goal(traj, jnp.arange(1, T + 1, dtype=jnp.float32) * 0.01))
    np.testing.assert_allclose(out.info["goal"], want, atol=1e-6)
    if which == "random":
        assert np.linalg.norm(want[-1]) > 1e-2, "this flight's goal moves"


def test_pwm_update_rule_and_failed_rotor_held_at_zero(flight):
    s0, actions, out = flight["random"]
    alive = np.asarray(s0.info["alive"])
    u = np.asarray(s0.pipeline_state.pwm, np.float64)
    for t in range(T):
        u = np.clip(u + 0.15 * np.clip(actions[t], -1, 1), 0.0, 1.0) * alive
        np.testing.assert_allclose(out.pipeline_state.pwm[t], u, atol=2e-6, err_msg=f"step {t}")
    pwm = out.pipeline_state.pwm
    assert np.any(pwm == 1.0) and np.any(pwm[:, alive > 0] == 0.0), "both clips hit"


def test_pwm_clip_gradient_leaks_only_the_derivative():
    """With pwm_clip_gradient, a rotor pushed past 0 or 1 passes that derivative to its action;
    the PWMs themselves, and the derivative inside [0, 1], are those of the plain clip."""
    plain, leaky = EnvConfig(failed_rotors=(1,)), EnvConfig(failed_rotors=(1,), pwm_clip_gradient=0.1)
    state = QuadrotorEnv(plain).reset(jax.random.PRNGKey(3))
    # Rotor 2 at PWM 0.05 and rotor 3 at 0.95, so that these actions cross the clips.
    state = state.replace(pipeline_state=state.pipeline_state.replace(
        pwm=jnp.array([0.0, 0.05, 0.95, 0.5], jnp.float32)))
    action = jnp.array([0.3, -0.9, 0.9, 0.2])

    def next_pwm(config):
        env = QuadrotorEnv(config)
        return lambda a: env.step(state, a).pipeline_state.pwm

    steps = (next_pwm(plain), next_pwm(leaky))

    @jax.jit  # one program for both configs (run eagerly, each of the step's ops compiled on its own)
    def pwms_and_jacobians(a):
        return [(f(a), jax.jacobian(f)(a)) for f in steps]

    (pwm, jacobian), (leaky_pwm, leaky_jacobian) = pwms_and_jacobians(action)
    np.testing.assert_allclose(pwm, [0.0, 0.0, 1.0, 0.53], atol=1e-7)
    np.testing.assert_array_equal(pwm, leaky_pwm)
    np.testing.assert_allclose(np.diag(jacobian), [0.0, 0.0, 0.0, 0.15], atol=1e-7)
    np.testing.assert_allclose(np.diag(leaky_jacobian), [0.0, 0.015, 0.015, 0.15], atol=1e-7)


def test_failed_rotor_action_is_ignored(flight):
    s0, actions, out = flight["random"]
    k = _failed(s0) - 1
    other = actions.copy()
    other[:, k] = -other[:, k] + 0.5
    out2 = _as_np(rollout(ENV, s0, jnp.asarray(other)))
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(out2), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(out.pipeline_state.quad.rotor_speed[:, k], 0.0)
    np.testing.assert_array_equal(out.pipeline_state.quad.rotor_accel[:, k], 0.0)


@pytest.mark.parametrize("which", ["survive", "random"])
def test_reward_formula(flight, which):
    s0, _, out = flight[which]
    live = np.cumsum(out.done) - out.done == 0  # steps up to and including the first done
    e = out.info["goal"].astype(np.float64) - out.pipeline_state.quad.position
    u = out.pipeline_state.pwm.astype(np.float64)
    u_prev = np.concatenate([np.asarray(s0.pipeline_state.pwm, np.float64)[None], u[:-1]])
    r = -10.0 * np.tanh(0.2 * np.linalg.norm(e, axis=1)) - np.abs(u - u_prev).sum(axis=1) / 10.0
    ok = live & (out.info["crashed"] == 0)
    assert ok.sum() > 10
    np.testing.assert_allclose(out.reward[ok], r[ok], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("which", ["survive", "random", "crash"])
def test_logged_reward_terms_sum_to_the_step_reward(flight, which):
    """`state.metrics` holds the reward's terms by name; in float32 they add up to the step's reward
    exactly, and the crash penalty replaces the other two on the step that crashes."""
    if which == "crash":
        _, s0 = _key_with_failed_rotor(2)
        out = _as_np(rollout(ENV, s0, -jnp.ones((T, 4))))  # all rotors off: free fall, then a crash
        assert out.info["crashed"].any()
    else:
        _, _, out = flight[which]
    assert set(REWARD_METRICS) <= set(out.metrics)
    d, s, c = (out.metrics[f"reward_{name}"] for name in ("distance", "smoothness", "crash"))
    assert d.dtype == s.dtype == c.dtype == np.float32
    np.testing.assert_array_equal(d + s + c, out.reward)
    crashed = out.info["crashed"] > 0
    penalty = np.float32(ENV.config.worst_step_reward * (1 + ENV.config.crash_penalty_steps))
    np.testing.assert_array_equal(c, np.where(crashed, penalty, np.float32(0)))
    assert np.all(d[crashed] == 0) and np.all(s[crashed] == 0)
    e = out.info["goal"].astype(np.float64) - out.pipeline_state.quad.position
    np.testing.assert_allclose(d[~crashed], -10.0 * np.tanh(0.2 * np.linalg.norm(e, axis=1))[~crashed], rtol=1e-5,
                               atol=1e-5)
    assert np.all(s <= 0) and np.all(d <= 0)
    reset_metrics = reset(ENV, jax.random.PRNGKey(0)).metrics
    assert all(float(reset_metrics[name]) == 0.0 for name in REWARD_METRICS)


def _wind(level, direction, t):
    """SPEC section 5 gust model, written out here."""
    s = level + 0.25 * level * (1.5 * np.sin(0.7 * t) + 1.1 * np.sin(1.2 * t - 1.3) + 0.8 * np.sin(2.3 * t - 2.0))
    return max(0.0, s) * np.asarray(direction, np.float64)


@pytest.mark.parametrize("which", ["survive", "random"])
def test_env_step_is_the_spec_dynamics_with_gusts(flight, which):
    """Each env step equals one reference RK4 step (float64, same substeps) from the recorded
    state under w_cmd = u w_max and the wind s(t) d at the step's start time t."""
    s0, _, out = flight[which]
    level, direction = float(s0.info["wind_level"]), np.asarray(s0.info["wind_direction"])
    assert level > 0.1
    alive = np.asarray(s0.info["alive"], np.float64)
    Pref = reference.paper_params()
    q = out.pipeline_state.quad
    xs = np.concatenate([np.asarray(s0.pipeline_state.quad.to_vector())[None],
                         np.concatenate([q.position, q.quaternion, q.velocity, q.body_rates, q.rotor_speed,
                                         q.rotor_accel], axis=1)])
    last = int(np.argmax(out.done)) if out.done.any() else T
    for t in range(min(last, T)):
        want = reference.step_rk4(xs[t].astype(np.float64), out.pipeline_state.pwm[t].astype(np.float64) * 900.0,
                                  _wind(level, direction, t * 0.01), alive, Pref, substeps=P.num_substeps)
        scale = np.maximum(1.0, np.abs(want))
        scale[17:21] = np.maximum(scale[17:21], 1e3)  # rotor accelerations are ~1e4 rad/s^2
        np.testing.assert_array_less(np.abs(xs[t + 1] - want) / scale, 2e-5, err_msg=f"step {t}")


def test_crash_terminates_with_a_penalty_never_better_than_surviving(flight):
    key, s0 = _key_with_failed_rotor(2)
    out = _as_np(rollout(ENV, s0, -jnp.ones((T, 4))))  # all rotors off: free fall
    assert out.done.any(), "free fall must end in a crash within 1 s"
    k = int(np.argmax(out.done))  # 0-based index of the crash step
    assert out.info["crashed"][k] == 1.0 and out.info["truncation"][k] == 0.0
    assert np.linalg.norm(out.obs[k, :3]) > 3.0 and np.all(np.linalg.norm(out.obs[:k, :3], axis=1) <= 3.0)
    assert np.all(out.done[:k] == 0)
    crash_return = float(out.reward[: k + 1].sum())
    prefix = float(out.reward[:k].sum())
    cfg = ENV.config
    # The worst reward a surviving step can get: distance just under the crash distance,
    # every rotor moving fully.
    worst_surviving_step = -(cfg.reward_distance_weight * math.tanh(cfg.reward_distance_scale * cfg.crash_distance)
                             + 4 * cfg.action_scale / cfg.reward_smoothness_divisor)
    remaining = T - k  # steps k..T-1 that the crash skipped, including its own
    assert crash_return <= prefix + remaining * worst_surviving_step, "surviving from here always pays more"
    # Surviving episodes from the same start: the birotor hover, and the same with jittery
    # (costly) actions on the two working rotors. The crash returns less than the worst of them.
    calm = _birotor_actions(2)
    jitter = calm.copy()
    rng = np.random.default_rng(5)
    pair = [0, 2]  # rotor 2 failed, rotor 4 stopped: rotors 1 and 3 carry the weight
    jitter[10:, pair] += np.where(rng.uniform(size=(T - 10, 1)) < 0.5, -0.3, 0.3).astype(np.float32)
    returns = []
    for actions in (calm, jitter):
        alt = _as_np(rollout(ENV, s0, jnp.asarray(actions)))
        assert alt.done[-1] == 1 and alt.info["truncation"][-1] == 1 and alt.info["crashed"].sum() == 0
        returns.append(float(alt.reward.sum()))
    assert crash_return < min(returns), (crash_return, returns)
    assert np.isfinite(out.reward).all()


def test_the_crash_penalty_is_one_constant_whatever_the_steps_left():
    """SPEC section 4: the observation has no clock and time limits are bootstrapped, so a crash
    costs the same at every step of the episode, at least worst_step / (1 - gamma) (gamma 0.99)."""
    _, s0 = _key_with_failed_rotor(2)
    quad = s0.pipeline_state.quad
    far = quad.replace(position=quad.position + jnp.array([10.0, 0.0, 0.0], quad.position.dtype))
    step = jax.jit(ENV.step)
    rewards = []
    for k in (0, T // 2, T - 2):  # early, midway, and one step before the time limit
        s = s0.replace(pipeline_state=s0.pipeline_state.replace(
            quad=far, step=jnp.asarray(k, s0.pipeline_state.step.dtype)))
        out = step(s, jnp.zeros(4))
        assert float(out.info["crashed"]) == 1.0 and float(out.info["truncation"]) == 0.0
        rewards.append(float(out.reward))
    cfg = ENV.config
    assert rewards == [rewards[0]] * 3, rewards
    assert rewards[0] == pytest.approx(cfg.worst_step_reward * (1 + cfg.crash_penalty_steps))
    assert rewards[0] <= cfg.worst_step_reward / (1 - 0.99) * (1 - 1e-6)


def test_nonfinite_state_is_done_with_finite_obs_and_reward():
    s0 = reset(ENV, jax.random.PRNGKey(3))
    quad = s0.pipeline_state.quad
    bad = s0.replace(pipeline_state=s0.pipeline_state.replace(
        quad=quad.replace(velocity=quad.velocity.at[0].set(jnp.nan))))
    out = _as_np(rollout(ENV, bad, jnp.zeros((T, 4))))
    assert out.done[0] == 1.0 and out.info["crashed"][0] == 1.0 and out.info["truncation"][0] == 0.0
    assert np.isfinite(out.obs).all() and np.isfinite(out.reward).all()
    assert out.reward[0] <= T * ENV.config.worst_step_reward * 0.99
    huge = s0.replace(pipeline_state=s0.pipeline_state.replace(
        quad=quad.replace(body_rates=jnp.array([1e30, 1e30, 1e30], jnp.float32))))
    out = _as_np(rollout(ENV, huge, jnp.zeros((T, 4))))
    assert out.done[0] == 1.0 and np.isfinite(out.obs[0]).all() and np.isfinite(out.reward[0])


def test_truncation_at_episode_length(flight):
    _, _, out = flight["survive"]
    assert np.all(out.done[:-1] == 0) and out.done[-1] == 1.0
    assert out.info["truncation"][-1] == 1.0 and np.all(out.info["truncation"][:-1] == 0)
    assert np.all(out.info["crashed"] == 0)
    assert int(out.pipeline_state.step[-1]) == T


def test_land_maneuver_ends_at_20_s():
    assert float(trajectories.end_time(trajectories.make_trajectory("land"))) == pytest.approx(20.0)
    assert float(trajectories.end_time(trajectories.make_trajectory("saddle"))) == math.inf
    s0 = reset(LAND, jax.random.PRNGKey(0))
    out = _as_np(rollout(LAND, s0, jnp.zeros((2100, 4))))
    k = int(np.argmax(out.done))
    assert out.done.any() and k == 1999, "done on the step that reaches t = 20 s"
    assert out.info["truncation"][k] == 1.0 and out.info["crashed"][k] == 0.0
    np.testing.assert_allclose(out.info["goal"][k], [0.0, 0.0, 1.5], atol=1e-6)
    assert np.all(out.info["crashed"][: k + 1] == 0)


# --- trajectories and wind (SPEC section 5) -----------------------------------------------

_goal = jax.jit(jax.vmap(trajectories.goal_position, in_axes=(None, 0)))


@pytest.mark.parametrize("name", trajectories.MANEUVERS)
def test_maneuver_goal_formulas(name):
    t = np.linspace(0.0, 40.0, 4001)
    g = np.asarray(_goal(trajectories.make_trajectory(name), jnp.asarray(t, jnp.float32)), np.float64)
    np.testing.assert_array_equal(g[t < 5.0], 0.0)
    tau = np.maximum(t - 5.0, 0.0)
    a = 2 * np.pi / 20 * tau
    zero = np.zeros_like(t)
    want = {
        "hover": np.stack([zero, zero, zero], 1),
        "land": np.stack([zero, zero, np.minimum(0.1 * tau, 1.5)], 1),
        "circle_xy": np.stack([np.sin(a), 1 - np.cos(a), zero], 1),
        "circle_yz": np.stack([zero, np.sin(a), -(1 - np.cos(a))], 1),
        "saddle": np.stack([np.sin(a), 1 - np.cos(a), -0.5 * np.sin(2 * a)], 1),
    }[name]
    np.testing.assert_allclose(g, want, atol=2e-5)


def test_random_waypoint_trajectory_is_smooth_and_starts_at_origin():
    dt = 1e-3
    t = jnp.arange(0.0, 20.0, dt)
    for seed in range(5):
        traj = trajectories.random_waypoint_trajectory(jax.random.PRNGKey(seed), radius=1.0, segment_time=(2.0, 4.0))
        g = np.asarray(_goal(traj, t), np.float64)
        np.testing.assert_array_equal(g[0], 0.0)
        np.testing.assert_array_equal(np.asarray(traj.waypoints[0]), 0.0)
        assert np.all(np.linalg.norm(g, axis=1) <= 1.0 + 1e-5), "inside the radius ball"
        v = np.diff(g, axis=0) / dt
        speed = np.linalg.norm(v, axis=1)
        # A smoothstep leg of length <= 2 R over >= 2 s peaks at 1.5 * 2 R / 2 s.
        assert speed.max() <= 1.5 * 2.0 / 2.0 + 1e-2 and speed.max() > 0.05
        # Continuous velocity: no jumps between consecutive samples (waypoint stops included).
        assert np.max(np.linalg.norm(np.diff(v, axis=0), axis=1)) < 2e-2
        seg = float(traj.segment_time)
        for i, w in enumerate(np.asarray(traj.waypoints)):
            idx = int(round(i * seg / dt))
            if idx < len(t):
                np.testing.assert_allclose(g[idx], w, atol=1e-3)
                if 0 < idx < len(t) - 1:
                    assert speed[idx - 1] < 1e-2, "the goal stops at each waypoint"


def test_wind_speed_formula():
    t = np.linspace(0.0, 40.0, 401)
    for level in (0.0, 0.5, 2.0, 10.0):
        got = np.asarray(jax.vmap(trajectories.wind_speed, in_axes=(None, 0))(level, jnp.asarray(t)))
        want = np.array([np.linalg.norm(_wind(level, [1.0, 0.0, 0.0], ti)) for ti in t])
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        assert np.all(got >= 0)
    d = jnp.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(np.asarray(trajectories.wind_velocity(2.0, d, 3.0)),
                               _wind(2.0, [0.0, 1.0, 0.0], 3.0), rtol=1e-5)


def test_wind_direction_heading_and_elevation():
    d = np.asarray(jax.jit(jax.vmap(trajectories.sample_wind_direction))(jax.random.split(jax.random.PRNGKey(0),
                                                                                             2000)), np.float64)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
    elevation = np.degrees(np.arcsin(-d[:, 2]))  # up from the horizontal; NED z is down
    assert elevation.min() >= -15.0 - 1e-4 and elevation.max() <= 15.0 + 1e-4
    assert elevation.min() < -14.0 and elevation.max() > 14.0
    heading = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360.0
    counts = np.histogram(heading, bins=8, range=(0, 360))[0]
    assert counts.min() > 150, f"heading uniform in [0, 360): {counts}"


# --- config validation ---------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, field", [
    (dict(failed_rotors=(5,)), "failed_rotors"),
    (dict(failed_rotors=(0,)), "failed_rotors"),
    (dict(failed_rotors=(1, 1)), "failed_rotors"),
    (dict(trajectories=("figure8",)), "figure8"),
    (dict(trajectories=()), "trajectories"),
    (dict(wind_range=(-1.0, 2.0)), "wind_range"),
    (dict(wind_range=(3.0, 2.0)), "wind_range"),
    (dict(episode_length=0), "episode_length"),
    (dict(crash_distance=0.0), "crash_distance"),
    (dict(tilt_deg=(5.0, 1.0)), "tilt_deg"),
    (dict(pwm_clip_gradient=-0.1), "pwm_clip_gradient"),
    (dict(trajectories="saddle"), r"trajectories must be a tuple, e.g. \('saddle',\), got 'saddle'"),
    (dict(failed_rotors=2), r"failed_rotors must be a tuple, e.g. \(2,\), got 2"),
    (dict(wind_range=2.0), "wind_range must be a tuple"),
])
def test_env_config_validation(kwargs, field):
    with pytest.raises(ValueError, match=field):
        EnvConfig(**kwargs)


def test_env_config_takes_lists_as_tuples():
    """A list (from JSON, say) is kept as a tuple: the config stays hashable, a static argument of jit."""
    config = EnvConfig(failed_rotors=[1, 2], trajectories=["hover", "saddle"], wind_range=[0.0, 2.0])
    assert config == EnvConfig(failed_rotors=(1, 2), trajectories=("hover", "saddle"), wind_range=(0.0, 2.0))
    assert hash(config) == hash(EnvConfig(failed_rotors=(1, 2), trajectories=("hover", "saddle"),
                                          wind_range=(0.0, 2.0)))


# --- fresh auto-resets and per-env parameters -------------------------------------------------

@jax.jit
def _wrapped_run(keys):
    """Three episodes per slot through wrap_for_training, and the first one unwrapped."""
    env = wrappers.wrap_for_training(WRAPPED)
    s = env.reset(keys)
    raw = jax.vmap(WRAPPED.reset)(keys)

    def body(carry, _):
        s, raw = carry
        s = env.step(s, jnp.zeros((BATCH, 4)))
        raw = jax.vmap(WRAPPED.step)(raw, jnp.zeros((BATCH, 4)))
        rec = dict(obs=s.obs, done=s.done, truncation=s.info["truncation"], final_obs=s.info["final_obs"],
                   failed=s.info["failed_rotor"], wind_dir=s.info["wind_direction"], wind=s.info["wind_level"],
                   mass=s.info["params"].mass, step=s.pipeline_state.step, steps=s.info["steps"],
                   pos=s.pipeline_state.quad.position,
                   pwm=s.pipeline_state.pwm, raw_obs=raw.obs, raw_x=raw.pipeline_state.quad.to_vector(),
                   raw_pwm=raw.pipeline_state.pwm)
        return (s, raw), rec

    return s, jax.lax.scan(body, (s, raw), None, length=3 * SHORT)[1]


@pytest.fixture(scope="module")
def wrapped():
    first, rec = _wrapped_run(jax.random.split(jax.random.PRNGKey(42), BATCH))
    return _as_np(first), _as_np(rec)


def test_auto_reset_draws_fresh_episodes(wrapped):
    first, rec = wrapped
    ends = [SHORT - 1, 2 * SHORT - 1, 3 * SHORT - 1]
    np.testing.assert_array_equal(np.nonzero(rec["done"][:, 0])[0], ends)
    assert np.all(rec["done"][ends] == 1.0) and np.all(rec["truncation"][ends] == 1.0)
    # After a done the slot holds a new episode: step 0, at the origin, hover PWM.
    for e in ends:
        assert np.all(rec["step"][e] == 0)
        np.testing.assert_array_equal(rec["pos"][e], 0.0)
        np.testing.assert_array_equal(rec["obs"][e, :, 0:3], 0.0)
    # Each episode draws a new wind and failed rotor (not the slot's first episode again).
    episodes = [first.info] + [{"wind_direction": rec["wind_dir"][e], "failed_rotor": rec["failed"][e],
                                   "wind_level": rec["wind"][e]} for e in ends[:2]]
    dirs = np.stack([ep["wind_direction"] for ep in episodes])  # (3, BATCH, 3)
    assert np.all(np.linalg.norm(dirs[1] - dirs[0], axis=-1) > 1e-3)
    assert np.all(np.linalg.norm(dirs[2] - dirs[1], axis=-1) > 1e-3)
    failed = np.stack([ep["failed_rotor"] for ep in episodes])
    assert np.any(failed[1] != failed[0]) and np.any(failed[2] != failed[1])
    for ep in range(3):
        k = failed[ep]
        start = 0 if ep == 0 else ends[ep - 1]
        pwm = first.pipeline_state.pwm if ep == 0 else rec["pwm"][start]
        np.testing.assert_array_equal(pwm[np.arange(BATCH), k - 1], 0.0)


def test_training_wrapper_steps_follow_brax_convention(wrapped):
    """info["steps"] as Brax's EpisodeWrapper/AutoResetWrapper keep it: 1, 2, ..., L with L on
    the step that ends the episode (Brax's EvalWrapper reads the episode length there)."""
    _, rec = wrapped
    want = np.tile(np.arange(1, SHORT + 1, dtype=np.float32), 3)
    np.testing.assert_array_equal(rec["steps"], np.repeat(want[:, None], BATCH, axis=1))


def test_final_obs_is_the_last_obs_of_the_ended_episode(wrapped):
    _, rec = wrapped
    e = SHORT - 1
    np.testing.assert_array_equal(rec["final_obs"][e], rec["raw_obs"][e])
    assert not np.array_equal(rec["final_obs"][e], rec["obs"][e])
    # Between resets final_obs follows obs.
    np.testing.assert_array_equal(rec["final_obs"][: e], rec["obs"][: e])
    np.testing.assert_array_equal(rec["obs"][: e], rec["raw_obs"][: e])


def test_randomize_params_gives_each_env_its_own_params(wrapped):
    first, rec = wrapped
    mass = first.info["params"].mass
    assert mass.shape == (BATCH,) and len(np.unique(mass)) == BATCH
    assert np.all((mass >= 0.7 * 1.2) & (mass <= 1.3 * 1.2))
    # The hover PWM of each env follows its own mass.
    u_h = np.sqrt(mass * 9.81 / (4 * 1.076e-5)) / 900.0
    k = first.info["failed_rotor"]
    for i in range(BATCH):
        alive = np.ones(4)
        alive[k[i] - 1] = 0
        np.testing.assert_allclose(first.pipeline_state.pwm[i], u_h[i] * alive, rtol=1e-5)
    # New draws at every reset.
    assert np.all(rec["mass"][SHORT - 1] != mass)
    # The step integrates each env with its own mass: compare the first step with the
    # reference RK4 at that mass.
    x0 = np.asarray(first.pipeline_state.quad.to_vector(), np.float64)
    for i in range(BATCH):
        alive = np.ones(4)
        alive[k[i] - 1] = 0
        wind = _wind(float(first.info["wind_level"][i]), first.info["wind_direction"][i], 0.0)
        want = reference.step_rk4(x0[i], rec["raw_pwm"][0, i].astype(np.float64) * 900.0, wind, alive,
                                  reference.paper_params(m=float(mass[i])), substeps=P.num_substeps)
        np.testing.assert_allclose(rec["raw_x"][0, i, :17], want[:17], rtol=2e-5, atol=2e-6)
        if abs(mass[i] - 1.2) > 0.05:
            nominal = reference.step_rk4(x0[i], rec["raw_pwm"][0, i].astype(np.float64) * 900.0, wind, alive,
                                         reference.paper_params(), substeps=P.num_substeps)
            assert abs(nominal[9] - want[9]) > 1e-4, "the mass matters at this tolerance"


# --- float64 -----------------------------------------------------------------------------------

def test_goal_position_under_x64_with_float32_time(x64):
    """The env evaluates goals at a float32 time; under x64 every switch branch must still
    return the same dtype."""
    for name in trajectories.TRAJECTORY_NAMES:
        traj = trajectories.make_trajectory(name)
        for t in (jnp.float32(7.0), jnp.float64(7.0), 7.0):
            g = trajectories.goal_position(traj, t)
            assert g.shape == (3,) and g.dtype == jnp.float64, (name, t)


def test_env_runs_in_a_scan_under_x64(x64):
    """Under x64 the physics runs in float64, obs stay float32, and reset and step agree on
    every dtype (a lax.scan carry)."""
    s0 = reset(ENV, jax.random.PRNGKey(0))
    assert s0.pipeline_state.quad.position.dtype == jnp.float64 and s0.obs.dtype == jnp.float32
    out = rollout(ENV, s0, jnp.zeros((T, 4), jnp.float32))
    assert out.obs.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(out.obs)))
    assert out.pipeline_state.quad.position.dtype == jnp.float64


def test_random_curve_holds_then_keeps_moving_and_contains_the_spec_circle():
    dt = 1e-2
    t = jnp.arange(0.0, 40.0, dt)
    base = trajectories.make_trajectory("hover").replace(kind=jnp.asarray(trajectories.trajectory_index("curve")))
    for seed in range(5):
        traj = base.replace(**trajectories.random_curve(jax.random.PRNGKey(seed), rate=(0.15, 0.45), amplitude=1.0))
        g = np.asarray(_goal(traj, t), np.float64)
        hold = float(traj.curve_hold)
        assert 0.0 <= hold <= trajectories.HOLD_TIME and 0.15 <= float(traj.curve_rate) <= 0.45
        np.testing.assert_allclose(g[t < hold], 0.0, atol=1e-6)
        # Bounded by the amplitudes: |A1| <= 1 and |A2| <= 0.5 per axis, each term moving at most 2 |A|.
        assert np.all(np.abs(g) <= 3.0 + 1e-5)
        speed = np.linalg.norm(np.diff(g, axis=0) / dt, axis=1)
        assert speed[t[1:] > hold + 1.0].mean() > 0.05, "the goal keeps moving once the curve has started"
    # circle_xy of SPEC section 5 is the member A1 = (1, 1, 0), phases (0, -pi/2), w = omega_c, hold 5 s:
    # c1 = A1 cos(phi1) = (1, 0, 0), s1 = A1 sin(phi1) = (0, -1, 0).
    circle = base.replace(curve=jnp.asarray([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0] * 3, [0.0] * 3]),
                          curve_rate=jnp.asarray(trajectories.CIRCLE_RATE), curve_hold=jnp.asarray(5.0))
    spec_circle = _goal(trajectories.make_trajectory("circle_xy"), t)
    np.testing.assert_allclose(np.asarray(_goal(circle, t)), np.asarray(spec_circle), atol=2e-5)
