"""Batching and automatic resets that draw a fresh episode every time.

Brax's `AutoResetWrapper` stores the first state of each slot and restores it
on every `done`, so each slot would replay the same failed rotor, wind and
trajectory forever. `AutoResetWrapper` here calls the environment's `reset`
with a new key instead, and keeps the observation the episode ended on in
`info["final_obs"]` so a learner can bootstrap through time-limit ends.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from quadjax.task._brax import Env, State, VmapWrapper, Wrapper

__all__ = ["AutoResetWrapper", "VmapWrapper", "wrap_for_training"]


class AutoResetWrapper(Wrapper):
    """Resets finished episodes with a fresh `reset(key)` draw (single env; vmap outside).

    After a step that ended an episode, `state.obs` is the first observation of
    the next episode, `state.done` and `state.info["truncation"]` describe the
    episode that ended, and `state.info["final_obs"]` is its last observation.
    `state.info["steps"]` counts the running episode's steps, as Brax's
    wrappers do, so Brax's trainers and EvalWrapper can use this wrapper.
    """

    def reset(self, rng: jax.Array) -> State:
        """Reset, with the auto-reset's bookkeeping (`final_obs`, `steps`) started."""
        state = self.env.reset(rng)
        state.info["final_obs"] = state.obs
        state.info["steps"] = jnp.zeros((), jnp.float32)
        return state

    def step(self, state: State, action: jax.Array) -> State:
        """Step; where an episode ended, continue from a freshly drawn reset."""
        state = self.env.step(state, action)
        key_reset, key_next = jax.random.split(state.info["rng"])
        fresh = self.reset(key_reset)
        done = state.done > 0.5

        def pick(new, old):
            return jnp.where(done, new, old) if hasattr(old, "shape") else old

        final_obs = state.obs
        # Keep the finished episode's done/reward/truncation; swap in the fresh
        # physics, observation and per-episode draws.
        state.info.setdefault("steps", jnp.zeros((), jnp.float32))
        merged_info = jax.tree.map(pick, fresh.info, state.info)
        merged_info["truncation"] = state.info["truncation"]
        merged_info["crashed"] = state.info["crashed"]
        merged_info["final_obs"] = final_obs
        merged_info["rng"] = jnp.where(done, fresh.info["rng"], key_next)
        # Steps of the episode this step belongs to (its length on the step that ends it),
        # as Brax's EpisodeWrapper reports them; Brax's evaluator reads it there.
        merged_info["steps"] = state.pipeline_state.step.astype(jnp.float32)
        return state.replace(
            pipeline_state=jax.tree.map(pick, fresh.pipeline_state, state.pipeline_state),
            obs=pick(fresh.obs, state.obs),
            info=merged_info,
        )


def wrap_for_training(env: Env, episode_length: int | None = None, action_repeat: int = 1,
                      randomization_fn: Callable | None = None) -> Env:
    """Vmapped, fresh-auto-resetting env; a drop-in for Brax's `envs.training.wrap`.

    The quadrotor env keeps its own episode length (`EnvConfig.episode_length`);
    `episode_length` is accepted for Brax's signature and must agree if given.
    Brax's `randomization_fn` acts on Brax systems and is not supported here:
    randomise vehicle parameters with `QuadrotorEnv(randomize_params=...)`.
    """
    if action_repeat != 1:
        raise ValueError(f"action_repeat must be 1 for the quadrotor env (fixed control period), got {action_repeat}")
    if randomization_fn is not None:
        raise ValueError("randomization_fn (Brax systems) is not supported; pass randomize_params to QuadrotorEnv")
    own = getattr(getattr(env, "config", None), "episode_length", None)
    if episode_length is not None and own is not None and episode_length != own:
        raise ValueError(f"episode_length {episode_length} differs from the env's EnvConfig.episode_length {own}")
    if own is None and hasattr(env, "config"):
        raise ValueError("the env has no time limit (EnvConfig.episode_length=None): use Brax's "
                         "envs.training.wrap, or set episode_length")
    return VmapWrapper(AutoResetWrapper(env))
