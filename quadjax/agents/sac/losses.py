"""Soft Actor-Critic pieces as pure functions (Haarnoja et al. 2018, "SAC:
Algorithms and Applications", arXiv:1812.05905).

The networks (`Actor`, `Critic`, `tanh_gaussian`) live in `quadjax.policy.networks`
and are re-exported here, where the losses use them.
- Losses: `critic_loss` (eq. 5-6), `actor_loss` (eq. 7), `alpha_loss` (eq. 18).
- `polyak_update`: target network averaging.
- `n_step_transition`: the n-step return of the oldest of n consecutive env steps
  (`EnvStep`), cut where its episode ends (Sutton & Barto 2018, section 7.1).
- `ReplayBuffer`: a fixed-size ring buffer kept on device; `insert` writes a
  block of transitions in place with `dynamic_update_slice` (no copy of the
  whole buffer when its input is donated), `sample` draws uniform indices.
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

from quadjax.policy.networks import Actor, Critic, tanh_gaussian

__all__ = [
    "Actor",
    "Critic",
    "tanh_gaussian",
    "Transition",
    "EnvStep",
    "n_step_transition",
    "ReplayBuffer",
    "buffer_init",
    "buffer_insert",
    "buffer_sample",
    "critic_target",
    "critic_loss",
    "actor_loss",
    "alpha_loss",
    "polyak_update",
]

@struct.dataclass
class Transition:
    """A replayed transition: `reward` is the (n-step) discounted reward from `obs` and
    `action` on, and `discount` the factor of the soft value at `next_obs`: gamma^m for m
    steps flown, 0 when they ended in a crash (`terminal` 1). A time-limit end bootstraps from
    `next_obs`, the episode's last observation."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminal: jax.Array
    discount: jax.Array


@struct.dataclass
class EnvStep:
    """One vectorised env step as `n_step_transition` reads it: `terminal` 1 on a crash,
    `done` 1 when the episode ended at this step (a crash or its time limit)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminal: jax.Array
    done: jax.Array


@struct.dataclass
class ReplayBuffer:
    """Ring buffer of `capacity` transitions (leading axis) on device."""

    data: Transition
    insert_position: jax.Array
    size: jax.Array


def buffer_init(capacity: int, obs_size: int, action_size: int) -> ReplayBuffer:
    """Empty buffer of zeros."""
    z = lambda *shape: jnp.zeros(shape, jnp.float32)
    data = Transition(z(capacity, obs_size), z(capacity, action_size), z(capacity), z(capacity, obs_size), z(capacity),
                      z(capacity))
    return ReplayBuffer(data=data, insert_position=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def buffer_insert(buffer: ReplayBuffer, batch: Transition, valid: jax.Array | bool = True) -> ReplayBuffer:
    """Write a block of transitions at the insert position, wrapping around.

    The block size must divide the capacity (checked when the config is built),
    so a block never straddles the end and one `dynamic_update_slice` per field
    writes it in place. With `valid` false the block is written past the filled part
    but not counted (the n-step window's first steps): the next block overwrites it."""
    capacity = buffer.data.reward.shape[0]
    n = batch.reward.shape[0]
    chex.assert_equal(capacity % n, 0, custom_message=f"a block of {n} transitions must divide the "
                      f"replay capacity {capacity}")
    pos = buffer.insert_position
    data = jax.tree.map(lambda d, b: jax.lax.dynamic_update_slice_in_dim(d, b.astype(d.dtype), pos, axis=0),
                        buffer.data, batch)
    n_valid = jnp.where(valid, n, 0)
    return ReplayBuffer(data=data, insert_position=(pos + n_valid) % capacity,
                        size=jnp.minimum(buffer.size + n_valid, capacity))


def buffer_sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """Uniform sample (with replacement) from the filled part of the buffer."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[idx], buffer.data)


def n_step_transition(steps: EnvStep, gamma: float) -> Transition:
    """The n-step transition of the oldest of `steps` (leading axis: n consecutive steps of the
    same envs, oldest first): reward sum_k gamma^k r_k over the steps until its episode ends,
    `next_obs` the observation after the last of them, discount gamma^m for m steps taken (0 if
    they end in a crash). With n = 1: the one-step transition, discount gamma (1 - terminal)."""
    n = steps.reward.shape[0]
    reward = jnp.zeros_like(steps.reward[0])
    discount = jnp.zeros_like(steps.reward[0])
    terminal = jnp.zeros_like(steps.reward[0])
    next_obs = steps.next_obs[0]
    alive = jnp.ones_like(steps.reward[0])  # 1 while the oldest step's episode goes on
    scale = 1.0
    for k in range(n):
        reward = reward + alive * scale * steps.reward[k]
        scale = scale * gamma
        last = alive * steps.done[k] if k < n - 1 else alive  # this step ends the transition
        next_obs = jnp.where(last[..., None] > 0, steps.next_obs[k], next_obs)
        discount = jnp.where(last > 0, scale * (1.0 - steps.terminal[k]), discount)
        terminal = jnp.where(last > 0, steps.terminal[k], terminal)
        alive = alive * (1.0 - steps.done[k])
    return Transition(obs=steps.obs[0], action=steps.action[0], reward=reward, next_obs=next_obs,
                      terminal=terminal, discount=discount)


def critic_target(reward: jax.Array, discount: jax.Array, next_q: jax.Array, next_log_prob: jax.Array,
                  alpha: jax.Array) -> jax.Array:
    """Soft Bellman target y = r + discount (min_j Q'_j(s', a') - alpha log pi(a'|s')), where
    discount is gamma^m (1 - d) for an m-step transition ending in s' (d = 1: a crash).

    `next_q` holds the twin target-critic values (..., 2)."""
    soft_value = jnp.min(next_q, axis=-1) - alpha * next_log_prob
    return reward + discount * soft_value


def critic_loss(q: jax.Array, target: jax.Array) -> jax.Array:
    """Sum over the twin critics of the mean squared Bellman error (target held fixed)."""
    err = q - jax.lax.stop_gradient(target)[..., None]
    return jnp.mean(jnp.sum(0.5 * err * err, axis=-1))


def actor_loss(log_prob: jax.Array, q: jax.Array, alpha: jax.Array) -> jax.Array:
    """E[alpha log pi(a|s) - min_j Q_j(s, a)] with a reparameterised a ~ pi(s)."""
    return jnp.mean(jax.lax.stop_gradient(alpha) * log_prob - jnp.min(q, axis=-1))


def alpha_loss(log_alpha: jax.Array, log_prob: jax.Array, target_entropy: float) -> jax.Array:
    """Temperature loss -log_alpha (log pi + H_target): raises alpha when the
    policy's entropy is below the target, lowers it when above."""
    return -jnp.mean(log_alpha * jax.lax.stop_gradient(log_prob + target_entropy))


def polyak_update(target: Any, online: Any, tau: float | jax.Array, keep: float | jax.Array | None = None) -> Any:
    """theta' <- keep theta' + tau theta, leaf by leaf; keep is 1 - tau unless given (a value
    computed once in float64, where tau is a float32 argument and 1 - tau would round again)."""
    keep = 1.0 - tau if keep is None else keep
    return jax.tree.map(lambda t, o: keep * t + tau * o, target, online)
