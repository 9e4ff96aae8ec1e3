"""The env with JAX and Brax machinery: jax.vmap, Brax's training wrappers, Brax's SAC."""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training

from quadjax.task import wrappers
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


def _device_put_replicated(x, devices):
    """Public-API stand-in for jax.device_put_replicated (removed in JAX 0.10, still called
    by brax 0.14's SAC): one stacked copy per device, as pmap expects."""
    return jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)


def test_brax_training_runs_on_the_pinned_jax():
    """brax 0.14's trainers call jax.device_put_replicated, which JAX 0.10 removed: the
    installed JAX must be one they run on (pyproject pins it; reinstall if this fails)."""
    from brax.training import pmap

    assert hasattr(jax, "device_put_replicated"), f"JAX {jax.__version__} lacks device_put_replicated"
    out = pmap.bcast_local_devices(jnp.ones(3), 1)
    assert out.shape == (1, 3)


def test_brax_sac_trains_on_the_env(monkeypatch):
    """Brax's SAC, a few iterations on a tiny setup, with quadjax's fresh-reset training wrapper."""
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    if not hasattr(jax, "device_put_replicated"):  # see test_brax_training_runs_on_the_pinned_jax
        monkeypatch.setattr(jax, "device_put_replicated", _device_put_replicated, raising=False)
    episode_length = 50
    env = QuadrotorEnv(EnvConfig(failed_rotors=(1,), episode_length=episode_length))
    progress = []
    t0 = time.time()
    make_policy, params, metrics = sac.train(
        environment=env, num_timesteps=2000, episode_length=episode_length, num_envs=8, num_eval_envs=8,
        batch_size=32, num_evals=2, min_replay_size=0, max_replay_size=2000, grad_updates_per_step=1,
        network_factory=functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=(16, 16)),
        wrap_env_fn=wrappers.wrap_for_training, progress_fn=lambda step, m: progress.append((step, dict(m))),
        seed=0)
    elapsed = time.time() - t0
    assert [step for step, _ in progress][-1] >= 2000
    leaves = jax.tree.leaves(params)
    assert leaves and all(np.isfinite(np.asarray(x)).all() for x in leaves)
    for key in ("eval/episode_reward", "training/critic_loss", "training/actor_loss", "training/alpha"):
        assert np.isfinite(float(metrics[key])), key
    assert float(metrics["eval/episode_reward"]) < 0, "every reward is negative"
    policy = make_policy(params, deterministic=True)
    obs = jax.random.normal(jax.random.PRNGKey(0), (3, env.observation_size))
    action, _ = jax.jit(policy)(obs, jax.random.PRNGKey(1))
    assert action.shape == (3, 4) and bool(jnp.all(jnp.abs(action) <= 1.0))
    print(f"brax SAC: {elapsed:.1f} s")
