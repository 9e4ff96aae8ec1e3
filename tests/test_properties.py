"""Property tests (hypothesis): any action sequence, any failed rotor, any wind up to
10 m/s keeps the raw physics finite for a whole 1000-step episode.

The episode is the env's control loop without its crash stop: PWM u <- clip(u + 0.15 a,
0, 1) with the failed rotor held at 0, SPEC gusts s(t) d, and `dynamics.rk4_step`, all in
one jitted lax.scan (one compile for every example).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadjax.sim import dynamics, trajectories
from quadjax.sim.params import make_params

P = make_params()
STEPS = 1000


@jax.jit
def episode(params, x0, actions, level, direction, alive):
    def body(carry, inputs):
        x, u = carry
        a, t = inputs
        u = jnp.clip(u + 0.15 * jnp.clip(a, -1.0, 1.0), 0.0, 1.0) * alive
        wind = trajectories.wind_velocity(level, direction, t)
        x = dynamics.rk4_step(params, dynamics.QuadState.from_vector(x), u * params.w_max, wind, alive).to_vector()
        return (x, u), x

    u0 = params.u_hover * alive
    times = jnp.arange(actions.shape[0], dtype=jnp.float32) * params.dt
    _, xs = jax.lax.scan(body, (x0, u0), (actions, times))
    return xs


def _actions(rng: np.random.Generator, style: str) -> np.ndarray:
    if style == "uniform":
        return rng.uniform(-1, 1, (STEPS, 4))
    if style == "bang_bang":  # full-scale switching at random intervals
        hold = rng.integers(1, 30, size=STEPS)
        signs = rng.choice([-1.0, 1.0], size=(STEPS, 4))
        idx = np.minimum(np.cumsum(hold) // 30, STEPS - 1)
        return signs[idx]
    if style == "saturate":  # one direction for the whole episode, per rotor
        return np.tile(rng.choice([-1.0, 1.0], size=4), (STEPS, 1))
    # small noise around hold, the "almost hovering" regime
    return rng.normal(0.0, 0.1, (STEPS, 4)).clip(-1, 1)


@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    failed=st.sampled_from([0, 1, 2, 3, 4]),
    wind=st.floats(0.0, 10.0, allow_nan=False),
    style=st.sampled_from(["uniform", "bang_bang", "saturate", "hover_noise"]),
)
def test_physics_state_stays_finite_for_a_whole_episode(seed, failed, wind, style):
    rng = np.random.default_rng(seed)
    alive = np.ones(4, np.float32)
    if failed:
        alive[failed - 1] = 0.0
    direction = np.asarray(trajectories.sample_wind_direction(jax.random.PRNGKey(seed)))
    x0 = dynamics.hover_state(P, jnp.asarray(alive)).to_vector()
    xs = np.asarray(episode(P, x0, jnp.asarray(_actions(rng, style), jnp.float32), jnp.float32(wind),
                            jnp.asarray(direction), jnp.asarray(alive)))
    assert xs.shape == (STEPS, 21)
    assert np.isfinite(xs).all(), f"non-finite state from step {int(np.argmin(np.isfinite(xs).all(axis=1)))}"
    np.testing.assert_allclose(np.linalg.norm(xs[:, 3:7], axis=1), 1.0, atol=1e-5)
    # A critically damped motor driven by commands in [0, w_max] stays in [0, w_max].
    w = xs[:, 13:17]
    assert w.min() >= -1e-3 * P.w_max and w.max() <= P.w_max * (1 + 1e-3)
    if failed:
        assert np.all(w[:, failed - 1] == 0.0) and np.all(xs[:, 17 + failed - 1] == 0.0)
