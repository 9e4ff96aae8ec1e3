"""Jitted batch rollouts that record whole trajectories for evaluation and plots.

`rollout(env, policy, key, num_envs, num_steps)` resets `num_envs` episodes and
runs them in one `lax.scan` of a vmapped step, without automatic resets: each
episode runs once, and after it ends its record is frozen and `active` is 0.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import struct

from quadjax.sim import trajectories
from quadjax.task._brax import Env, State

__all__ = ["Rollout", "rollout", "zero_policy"]

Policy = Callable[[jax.Array, jax.Array], jax.Array]
"""`policy(obs, key) -> action` on a batch: obs (N, 22) -> action (N, 4) in [-1, 1]."""


@struct.dataclass
class Rollout:
    """Recorded batch of episodes; arrays are (T + 1, N, ...) with row 0 the reset."""

    time: jax.Array
    """Time (s), (T + 1,)."""
    position: jax.Array
    """p, world NED (m)."""
    goal: jax.Array
    """p_goal (m)."""
    velocity: jax.Array
    """v, world NED (m/s)."""
    quaternion: jax.Array
    """q, scalar first."""
    body_rates: jax.Array
    """omega (rad/s); [..., 2] is the yaw rate r."""
    pwm: jax.Array
    """u of rotors 1..4 (the failed one stays 0)."""
    rotor_speed: jax.Array
    """w of rotors 1..4 (rad/s)."""
    wind: jax.Array
    """Wind velocity (m/s) during the step that ends at this row."""
    reward: jax.Array
    """Reward of the step that ends at this row (0 at row 0)."""
    active: jax.Array
    """1 while the episode runs; this row belongs to the episode if active."""
    crashed: jax.Array
    """1 from the step the episode crashed on."""
    failed_rotor: jax.Array
    """(N,) failed rotor 1..4, 0 for none."""

    @property
    def yaw_rate(self) -> jax.Array:
        """Body yaw rate r (rad/s), (T + 1, N)."""
        return self.body_rates[..., 2]

    @property
    def error(self) -> jax.Array:
        """Goal error norm |p_goal - p| (m), (T + 1, N)."""
        return jnp.linalg.norm(self.goal - self.position, axis=-1)


def zero_policy(obs: jax.Array, key: jax.Array) -> jax.Array:
    """Hold the PWMs (action 0): the open-loop baseline."""
    return jnp.zeros(obs.shape[:-1] + (4,), obs.dtype)


def _record(env: Env, state: State, wind: jax.Array, active: jax.Array) -> dict:
    quad = state.pipeline_state.quad
    return {
        "position": quad.position,
        "goal": state.info["goal"],
        "velocity": quad.velocity,
        "quaternion": quad.quaternion,
        "body_rates": quad.body_rates,
        "pwm": state.pipeline_state.pwm,
        "rotor_speed": quad.rotor_speed,
        "wind": wind,
        "reward": state.reward,
        "active": active,
        "crashed": state.info["crashed"],
    }


def rollout(env: Env, policy: Policy, key: jax.Array, num_envs: int, num_steps: int) -> Rollout:
    """Run `num_envs` episodes of `num_steps` steps (or until each ends) under
    `policy` in one jitted scan, recording everything `Rollout` lists."""
    k_reset, k_policy = jax.random.split(key)
    reset = jax.vmap(env.reset)
    step = jax.vmap(env.step)

    def wind_of(state: State) -> jax.Array:
        t = state.pipeline_state.step.astype(jnp.float32) * env.params.dt
        return jax.vmap(trajectories.wind_velocity)(state.info["wind_level"], state.info["wind_direction"],
                                                    jnp.broadcast_to(t, state.info["wind_level"].shape))

    @jax.jit
    def run(k_reset, k_policy):
        state = reset(jax.random.split(k_reset, num_envs))
        active = jnp.ones(num_envs, jnp.float32)
        first = _record(env, state, wind_of(state) * 0.0, active)

        def body(carry, k):
            state, active = carry
            action = policy(state.obs, k)
            wind = wind_of(state)
            new = step(state, action)
            keep = active > 0.5
            new = jax.tree.map(lambda a, b: jnp.where(keep.reshape(keep.shape + (1,) * (a.ndim - 1)), a, b),
                               new, state)
            row = _record(env, new, wind, active)
            active = active * (1.0 - new.done)
            return (new, active), row

        (_, _), rows = jax.lax.scan(body, (state, active), jax.random.split(k_policy, num_steps))
        full = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b], axis=0), first, rows)
        return full, state.info["failed_rotor"]

    rows, failed = run(k_reset, k_policy)
    time = jnp.arange(num_steps + 1) * env.params.dt
    return Rollout(time=time, failed_rotor=failed, **rows)
