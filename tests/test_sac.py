"""Unit tests of the SAC pieces in quadjax.agents.sac.losses (pure functions, small shapes)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.agents.sac import losses as sac


def test_critic_target_matches_formula_and_stops_at_termination():
    reward = jnp.array([-1.0, -2.0])
    terminal = jnp.array([0.0, 1.0])
    next_q = jnp.array([[3.0, 5.0], [7.0, 1.0]])
    next_logp = jnp.array([0.5, -0.5])
    y = sac.critic_target(reward, 0.9 * (1.0 - terminal), next_q, next_logp, alpha=0.2)
    expected0 = -1.0 + 0.9 * (3.0 - 0.2 * 0.5)  # min of the twins, soft value
    np.testing.assert_allclose(y, [expected0, -2.0], rtol=1e-6)


def test_critic_loss_is_half_squared_error_summed_over_twins():
    q = jnp.array([[1.0, 2.0]])
    target = jnp.array([0.0])
    assert float(sac.critic_loss(q, target)) == pytest.approx(0.5 * (1.0 + 4.0))
    # The target is held fixed: no gradient flows into it.
    g = jax.grad(lambda t: sac.critic_loss(q, t))(target)
    assert float(g[0]) == 0.0


def test_alpha_loss_raises_alpha_when_entropy_below_target():
    target_entropy = -4.0
    low_entropy_logp = jnp.array([10.0])  # entropy -10 < -4: alpha must grow
    grad = jax.grad(sac.alpha_loss)(jnp.log(0.1), low_entropy_logp, target_entropy)
    assert grad < 0  # gradient descent increases log_alpha
    high_entropy_logp = jnp.array([-10.0])
    assert jax.grad(sac.alpha_loss)(jnp.log(0.1), high_entropy_logp, target_entropy) > 0


def test_actor_loss_uses_min_of_twins_and_detached_alpha():
    logp = jnp.array([1.0, 2.0])
    q = jnp.array([[3.0, 1.0], [0.0, 4.0]])
    assert float(sac.actor_loss(logp, q, 0.5)) == pytest.approx(np.mean([0.5 - 1.0, 1.0 - 0.0]))
    assert float(jax.grad(lambda a: sac.actor_loss(logp, q, a))(0.5)) == 0.0


def test_polyak_update():
    target = {"w": jnp.array([0.0, 10.0])}
    online = {"w": jnp.array([1.0, 0.0])}
    out = sac.polyak_update(target, online, 0.05)
    np.testing.assert_allclose(out["w"], [0.05, 9.5], rtol=1e-6)
    # The trainer's actor average passes float32 tau and keep = 1 - tau rounded once from float64:
    # the same bits as the constants 1 - tau and tau of a program.
    tau = 1.0 - 0.999
    for w in (jnp.array([0.3, -7.1]), jnp.array([1e-3, 123.4])):
        as_values = jax.jit(sac.polyak_update)({"w": w}, online, jnp.float32(tau), jnp.float32(0.999))
        as_constants = jax.jit(lambda t, o: sac.polyak_update(t, o, tau))({"w": w}, online)
        np.testing.assert_array_equal(as_values["w"], as_constants["w"])


def test_tanh_gaussian_log_prob_matches_direct_formula():
    key = jax.random.PRNGKey(0)
    mean = jnp.array([[0.3, -0.2, 0.0, 1.0]])
    log_std = jnp.array([[-1.0, -0.5, 0.0, 0.2]])
    dist = sac.tanh_gaussian(mean, log_std)
    action, logp = dist.sample_and_log_prob(seed=key)
    # Direct: u ~ N(mean, std), a = tanh(u), log pi(a) = log N(u) - sum log(1 - tanh(u)^2).
    u = np.arctanh(np.asarray(action, np.float64))
    std = np.exp(np.asarray(log_std, np.float64))
    log_normal = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    direct = np.sum(log_normal - np.log(1 - np.tanh(u) ** 2), axis=-1)
    np.testing.assert_allclose(logp, direct, rtol=1e-4, atol=1e-4)
    assert np.all(np.abs(action) < 1)


def test_actor_heads_and_initial_log_std():
    actor = sac.Actor(hidden=(8, 8), init_log_std=-1.5)
    params = actor.init(jax.random.PRNGKey(0), jnp.zeros((1, 22)))
    mean, log_std = actor.apply(params, jnp.ones((3, 22)))
    assert mean.shape == (3, 4) and log_std.shape == (3, 4)
    np.testing.assert_allclose(log_std, -1.5)
    assert float(jnp.max(jnp.abs(mean))) < 0.05  # starts near "hold the PWMs"


def test_twin_critics_are_independent():
    critic = sac.Critic(hidden=(8, 8, 8))
    params = critic.init(jax.random.PRNGKey(0), jnp.zeros((1, 22)), jnp.zeros((1, 4)))
    q = critic.apply(params, jnp.ones((5, 22)), jnp.ones((5, 4)))
    assert q.shape == (5, 2)
    assert not np.allclose(q[:, 0], q[:, 1])


def _block(start, n):
    x = jnp.arange(start, start + n, dtype=jnp.float32)
    return sac.Transition(obs=jnp.tile(x[:, None], (1, 2)), action=jnp.zeros((n, 1)), reward=x,
                          next_obs=jnp.zeros((n, 2)), terminal=jnp.zeros(n), discount=jnp.zeros(n))


def test_buffer_wraps_around_in_place():
    buf = sac.buffer_init(capacity=6, obs_size=2, action_size=1)
    insert = jax.jit(sac.buffer_insert)
    for start in (0, 2, 4, 6):  # the fourth block overwrites the oldest slots
        buf = insert(buf, _block(start, 2))
    np.testing.assert_array_equal(buf.data.reward, [6, 7, 2, 3, 4, 5])
    assert int(buf.size) == 6 and int(buf.insert_position) == 2


def test_buffer_samples_only_filled_part():
    buf = sac.buffer_insert(sac.buffer_init(capacity=8, obs_size=2, action_size=1), _block(100, 2))
    sample = sac.buffer_sample(buf, jax.random.PRNGKey(0), 64)
    assert set(np.asarray(sample.reward).tolist()) <= {100.0, 101.0}


def test_buffer_rejects_block_that_does_not_divide_capacity():
    buf = sac.buffer_init(capacity=7, obs_size=2, action_size=1)
    with pytest.raises(AssertionError, match="a block of 2 transitions must divide the replay capacity 7"):
        sac.buffer_insert(buf, _block(0, 2))


def _direct_n_step(rewards, terminals, dones, gamma, n, t):
    """The n-step return of step t from the rewards of one env, by its definition."""
    ret, m = 0.0, 0
    for k in range(n):
        ret += gamma**k * rewards[t + k]
        m = k + 1
        if dones[t + k]:
            return ret, (0.0 if terminals[t + k] else gamma**m), t + k
    return ret, gamma**m, t + n - 1


@pytest.mark.parametrize("n", [1, 3])
def test_n_step_transition_matches_direct_sum_and_stops_at_episode_end(n):
    rng = np.random.default_rng(0)
    length, envs, gamma = 12, 3, 0.9
    rewards = rng.normal(size=(length, envs)).astype(np.float32)
    dones = np.zeros((length, envs), np.float32)
    terminals = np.zeros((length, envs), np.float32)
    dones[4, 0] = terminals[4, 0] = 1.0  # env 0 crashes at step 4
    dones[6, 1] = 1.0  # env 1 reaches its time limit at step 6 (bootstraps)
    next_obs = np.arange(length * envs, dtype=np.float32).reshape(length, envs, 1)
    for t in range(length - n + 1):
        window = sac.EnvStep(obs=jnp.asarray(next_obs[t:t + n] - 1), action=jnp.zeros((n, envs, 1)),
                             reward=jnp.asarray(rewards[t:t + n]), next_obs=jnp.asarray(next_obs[t:t + n]),
                             terminal=jnp.asarray(terminals[t:t + n]), done=jnp.asarray(dones[t:t + n]))
        tr = sac.n_step_transition(window, gamma)
        for e in range(envs):
            ret, discount, last = _direct_n_step(rewards[:, e], terminals[:, e], dones[:, e], gamma, n, t)
            np.testing.assert_allclose(float(tr.reward[e]), ret, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(float(tr.discount[e]), discount, rtol=1e-6)
            assert float(tr.next_obs[e, 0]) == next_obs[last, e, 0]
            assert float(tr.obs[e, 0]) == next_obs[t, e, 0] - 1


def test_one_step_transition_is_the_plain_sac_target():
    window = sac.EnvStep(obs=jnp.zeros((1, 2, 1)), action=jnp.zeros((1, 2, 1)), reward=jnp.array([[-1.0, -2.0]]),
                         next_obs=jnp.ones((1, 2, 1)), terminal=jnp.array([[0.0, 1.0]]), done=jnp.array([[1.0, 1.0]]))
    tr = sac.n_step_transition(window, 0.99)
    np.testing.assert_array_equal(tr.reward, [-1.0, -2.0])
    np.testing.assert_array_equal(tr.discount, np.float32([0.99, 0.0]))


def test_buffer_insert_not_valid_is_not_counted_and_is_overwritten():
    buf = sac.buffer_init(capacity=8, obs_size=2, action_size=1)
    buf = sac.buffer_insert(buf, _block(100, 2), valid=False)
    assert int(buf.size) == 0 and int(buf.insert_position) == 0
    buf = sac.buffer_insert(buf, _block(5, 2))
    np.testing.assert_array_equal(buf.data.reward[:2], [5, 6])
    assert int(buf.size) == 2


def test_layer_norm_critic_normalises_hidden_features():
    critic = sac.Critic(hidden=(8, 8), layer_norm=True)
    params = critic.init(jax.random.PRNGKey(0), jnp.zeros((1, 22)), jnp.zeros((1, 4)))
    assert "LayerNorm_0" in str(jax.tree_util.tree_structure(params))
    # The first Dense has zero bias at init, so scaling its input by 100 leaves the LayerNorm'd
    # features, and Q, unchanged but for LayerNorm's epsilon; without LayerNorm Q would scale.
    q_small = critic.apply(params, jnp.ones((5, 22)), jnp.ones((5, 4)) * 0.01)
    q_large = critic.apply(params, jnp.ones((5, 22)) * 100.0, jnp.ones((5, 4)))
    np.testing.assert_allclose(q_small, q_large, rtol=1e-3, atol=1e-4)
    plain = sac.Critic(hidden=(8, 8))
    plain_params = plain.init(jax.random.PRNGKey(0), jnp.zeros((1, 22)), jnp.zeros((1, 4)))
    q_plain = [plain.apply(plain_params, jnp.ones((5, 22)) * c, jnp.ones((5, 4)) * c / 100) for c in (1.0, 100.0)]
    assert not np.allclose(q_plain[0], q_plain[1], rtol=1e-2)
