"""The policy and value networks (Haarnoja et al. 2018, arXiv:1812.05905; SPEC section 7).

- `Actor`: hidden ReLU layers, then two heads at the same level for the mean and log
  standard deviation of each action; the Gaussian sample is squashed by tanh
  (`tanh_gaussian`, a distrax `Transformed`).
- `Critic`: twin Q networks (hidden ReLU layers each, optionally LayerNorm), evaluated together.
- `deterministic_action`: tanh(mean) on raw observations, the behaviour a policy file exports.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import distrax
import flax.linen as nn
import jax
import jax.numpy as jnp

__all__ = ["Actor", "Critic", "tanh_gaussian", "deterministic_action", "LOG_STD_MIN", "LOG_STD_MAX"]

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
    layer_norm: bool = False
    """LayerNorm after each hidden Dense layer, before the ReLU (as in FastTD3 / FastSAC): it
    keeps the features' scale fixed while the value targets grow, which steadies the TD fit."""

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        def q_net(x):
            for width in self.hidden:
                x = nn.Dense(width)(x)
                x = nn.relu(nn.LayerNorm()(x) if self.layer_norm else x)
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


def deterministic_action(actor: Actor, params: Any, obs: jax.Array, obs_mean: jax.Array,
                         obs_std: jax.Array) -> jax.Array:
    """tanh(mean) of the policy on raw observations: the exported behaviour."""
    mean, _ = actor.apply(params, (obs - obs_mean) / obs_std)
    return jnp.tanh(mean)
