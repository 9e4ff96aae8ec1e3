"""The env with JAX and Brax machinery: jax.vmap, Brax's training wrappers, the JAX that Brax's
trainers need (Brax's SAC training on the env: tests/test_peers.py, its Brax run)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training

from quadjax.task.env import EnvConfig, QuadrotorEnv

N, L = 4, 5
ENV = QuadrotorEnv(EnvConfig(failed_rotors=(1, 2, 3, 4), episode_length=L))


def test_env_under_jax_vmap():
    @jax.jit
    def run(keys, actions):
        s = jax.vmap(ENV.reset)(keys)

        def body(s, a):
            s = jax.vmap(ENV.step)(s, a)
            return s, (s.obs, s.reward, s.done)

        return jax.lax.scan(body, s, actions)[1]

    keys = jax.random.split(jax.random.PRNGKey(0), N)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (L, N, 4), minval=-1, maxval=1)
    obs, rew, done = run(keys, actions)
    assert obs.shape == (L, N, 22) and rew.shape == (L, N) and done.shape == (L, N)
    assert bool(jnp.all(jnp.isfinite(obs))) and bool(jnp.all(jnp.isfinite(rew)))
    np.testing.assert_array_equal(np.asarray(done[-1]), 1.0)
    # Envs of the batch are independent draws.
    assert len(np.unique(np.asarray(obs[0, :, 0]))) == N


@pytest.fixture(scope="module")
def brax_wrapped():
    """Three episodes per slot through Brax's own EpisodeWrapper + VmapWrapper + AutoResetWrapper."""
    # The env leaves the time limit to Brax's EpisodeWrapper (episode_length=None).
    unlimited = QuadrotorEnv(EnvConfig(failed_rotors=(1, 2, 3, 4), episode_length=None, crash_penalty_steps=L))
    env = brax_training.wrap(unlimited, episode_length=L, action_repeat=1)

    @jax.jit
    def run(keys):
        s = env.reset(keys)

        def body(s, _):
            s = env.step(s, jnp.zeros((N, 4)))
            return s, (s.obs, s.reward, s.done, s.info["truncation"], s.info["steps"])

        return jax.lax.scan(body, s, None, length=3 * L)[1]

    return jax.tree.map(np.asarray, run(jax.random.split(jax.random.PRNGKey(0), N)))


def test_brax_training_wrap_runs(brax_wrapped):
    obs, rew, done, trunc, steps = brax_wrapped
    assert obs.shape == (3 * L, N, 22)
    assert np.isfinite(obs).all() and np.isfinite(rew).all()
    assert done[L - 1].all(), "the first episode ends at the time limit"


def test_brax_training_wrap_keeps_episode_lengths_and_truncation(brax_wrapped):
    """Under Brax's wrap every episode lasts L steps and its time-limit end is a truncation
    (bootstrapped), not a termination."""
    obs, rew, done, trunc, steps = brax_wrapped
    ends = np.nonzero(done[:, 0])[0].tolist()
    assert ends == [L - 1, 2 * L - 1, 3 * L - 1], f"episode ends at steps {ends}"
    assert trunc[L - 1].all(), "time-limit end reported as truncation"


def test_brax_training_runs_on_the_pinned_jax():
    """brax 0.14's trainers call jax.device_put_replicated, which JAX 0.10 removed: the
    installed JAX must be one they run on (pyproject pins it; reinstall if this fails)."""
    from brax.training import pmap

    assert hasattr(jax, "device_put_replicated"), f"JAX {jax.__version__} lacks device_put_replicated"
    out = pmap.bcast_local_devices(jnp.ones(3), 1)
    assert out.shape == (1, 3)
