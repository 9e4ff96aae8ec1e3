"""Soft Actor-Critic pieces as pure functions (Haarnoja et al. 2018, "SAC:
Algorithms and Applications", arXiv:1812.05905).

The networks (`Actor`, `Critic`, `tanh_gaussian`) live in `quadjax.policy.networks`
and are re-exported here, where the losses use them.
- Losses: `critic_loss` (eq. 5-6), `actor_loss` (eq. 7), `alpha_loss` (eq. 18).
- `polyak_update`: target network averaging.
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
    """One environment step; `terminal` is 1 only on a real termination (crash),
    so time-limit ends bootstrap from `next_obs` (the episode's last observation)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminal: jax.Array


@struct.dataclass
class ReplayBuffer:
    """Ring buffer of `capacity` transitions (leading axis) on device."""

    data: Transition
    insert_position: jax.Array
    size: jax.Array


def buffer_init(capacity: int, obs_size: int, action_size: int) -> ReplayBuffer:
    """Empty buffer of zeros."""
    z = lambda *shape: jnp.zeros(shape, jnp.float32)
    data = Transition(z(capacity, obs_size), z(capacity, action_size), z(capacity), z(capacity, obs_size), z(capacity))
    return ReplayBuffer(data=data, insert_position=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def buffer_insert(buffer: ReplayBuffer, batch: Transition) -> ReplayBuffer:
    """Write a block of transitions at the insert position, wrapping around.

    The block size must divide the capacity (checked when the config is built),
    so a block never straddles the end and one `dynamic_update_slice` per field
    writes it in place."""
    capacity = buffer.data.reward.shape[0]
    n = batch.reward.shape[0]
    chex.assert_equal(capacity % n, 0, custom_message=f"a block of {n} transitions must divide the "
                      f"replay capacity {capacity}")
    pos = buffer.insert_position
    data = jax.tree.map(lambda d, b: jax.lax.dynamic_update_slice_in_dim(d, b.astype(d.dtype), pos, axis=0),
                        buffer.data, batch)
    return ReplayBuffer(data=data, insert_position=(pos + n) % capacity, size=jnp.minimum(buffer.size + n, capacity))


def buffer_sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """Uniform sample (with replacement) from the filled part of the buffer."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[idx], buffer.data)


def critic_target(reward: jax.Array, terminal: jax.Array, next_q: jax.Array, next_log_prob: jax.Array,
                  alpha: jax.Array, gamma: float) -> jax.Array:
    """Soft Bellman target y = r + gamma (1 - d) (min_j Q'_j(s', a') - alpha log pi(a'|s')).

    `next_q` holds the twin target-critic values (..., 2)."""
    soft_value = jnp.min(next_q, axis=-1) - alpha * next_log_prob
    return reward + gamma * (1.0 - terminal) * soft_value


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


def polyak_update(target: Any, online: Any, tau: float) -> Any:
    """theta' <- (1 - tau) theta' + tau theta, leaf by leaf."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)
