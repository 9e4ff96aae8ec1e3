"""Soft Actor-Critic pieces as pure functions (Haarnoja et al. 2018, "SAC:
Algorithms and Applications", arXiv:1812.05905).

- `Actor`: two hidden ReLU layers, then two heads at the same level for the mean
  and log standard deviation of each action (SPEC section 7); the Gaussian
  sample is squashed by tanh (`tanh_gaussian`, a distrax `Transformed`).
- `Critic`: twin Q networks (three hidden ReLU layers each), evaluated together.
- Losses: `critic_loss` (eq. 5-6), `actor_loss` (eq. 7), `alpha_loss` (eq. 18).
- `polyak_update`: target network averaging.
- `ReplayBuffer`: a fixed-size ring buffer kept on device; `insert` writes a
  block of transitions in place with `dynamic_update_slice` (no copy of the
  whole buffer when its input is donated), `sample` draws uniform indices.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import chex
import distrax
import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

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

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
"""Bounds of the actor's log standard deviation (keeps the density finite)."""


class Actor(nn.Module):
    """Gaussian policy network: obs -> (mean, log_std) of the pre-tanh action."""

    hidden: Sequence[int] = (64, 64)
    action_size: int = 4
    init_log_std: float = -1.5
    """Initial log std (the log-std head starts at zero weights and this bias)."""

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = obs
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        # Small initial mean: the policy starts by holding the PWMs (near hover).
        mean = nn.Dense(self.action_size, kernel_init=nn.initializers.variance_scaling(1e-4, "fan_in", "uniform"),
                        name="mean")(x)
        log_std = nn.Dense(self.action_size, kernel_init=nn.initializers.zeros,
                           bias_init=nn.initializers.constant(self.init_log_std), name="log_std")(x)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class Critic(nn.Module):
    """Twin Q networks; returns Q values of shape (..., 2)."""

    hidden: Sequence[int] = (64, 64, 64)

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        def q_net(x):
            for width in self.hidden:
                x = nn.relu(nn.Dense(width)(x))
            return nn.Dense(1)(x)[..., 0]

        x = jnp.concatenate([obs, action], axis=-1)
        twin = nn.vmap(lambda mdl, y: q_net(y), variable_axes={"params": 0}, split_rngs={"params": True},
                       in_axes=None, out_axes=-1, axis_size=2)
        return twin(self, x)


def tanh_gaussian(mean: jax.Array, log_std: jax.Array) -> distrax.Distribution:
    """tanh-squashed diagonal Gaussian over actions in (-1, 1).

    Use `sample_and_log_prob`: it computes log pi from the pre-tanh sample and
    never inverts tanh (which loses precision near +-1)."""
    base = distrax.MultivariateNormalDiag(mean, jnp.exp(log_std))
    return distrax.Transformed(base, distrax.Block(distrax.Tanh(), ndims=1))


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
