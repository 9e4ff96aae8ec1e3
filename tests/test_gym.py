"""The Gymnasium interface: Gymnasium's own checker, agreement with the Brax env, the vector
env's autoreset modes and seeding."""

from __future__ import annotations

import warnings

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

from quadjax.task import gymnasium_env as ge
from quadjax.task.env import EnvConfig, QuadrotorEnv
from quadjax.task.wrappers import wrap_for_training

L = 6  # short episodes: time limits within a few steps
CONFIG = EnvConfig(failed_rotors=(1, 2, 3, 4), trajectories=("hover", "circle_xy"), episode_length=L)
# Crash within a few steps: the initial velocity (up to 0.125 m/s) moves the vehicle past 2 mm.
CRASHY = EnvConfig(failed_rotors=(1,), episode_length=L, crash_distance=0.002)


def _actions(steps: int, n: int | None = None, seed: int = 0) -> np.ndarray:
    shape = (steps, 4) if n is None else (steps, n, 4)
    return np.random.default_rng(seed).uniform(-1, 1, shape).astype(np.float32)


def test_check_env_passes():
    """Gymnasium's checker, on the env as built and as gym.make builds it; the only warnings it may
    give are the infinite bounds of the unbounded observation entries."""
    for env in (ge.QuadrotorGymEnv(CONFIG), gym.make(ge.ENV_ID, config=CONFIG).unwrapped):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env, skip_render_check=True)
        other = [str(w.message) for w in caught if "infinity" not in str(w.message)]
        assert not other, other


def test_spaces_and_types():
    env = ge.QuadrotorGymEnv(CONFIG)
    assert env.observation_space.shape == (22,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (4,) and env.action_space.dtype == np.float32
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs in env.observation_space
    assert set(info) == {"distance", "failed_rotor", "time"} and info["time"] == 0.0
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert info["failed_rotor"] in (1, 2, 3, 4) and info["time"] == pytest.approx(0.01)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(RuntimeError, match="reset"):
        ge.QuadrotorGymEnv(CONFIG).step(np.zeros(4, np.float32))


def _brax_run(env: QuadrotorEnv, key, actions):
    """The Brax env stepped with the same actions: obs, reward, crashed, truncation per step."""
    state = jax.jit(env.reset)(jnp.asarray(key))
    out = [(np.asarray(state.obs), 0.0, 0.0, 0.0)]
    step = jax.jit(env.step)
    for a in actions:
        state = step(state, jnp.asarray(a))
        out.append((np.asarray(state.obs), float(state.reward), float(state.info["crashed"]),
                    float(state.info["truncation"])))
        if state.done:
            break
    return out


@pytest.mark.parametrize("config", [CONFIG, CRASHY], ids=["time_limit", "crash"])
def test_matches_brax_env(config):
    """Same key (drawn from the seeded np_random) and actions: the same observations and rewards
    as the Brax env (to one float32 ulp: each side is its own compiled program); a crash is
    `terminated`, the time limit `truncated`."""
    env = ge.QuadrotorGymEnv(config)
    obs, _ = env.reset(seed=7)
    key = ge._key_from(seeding.np_random(7)[0])
    ref = _brax_run(env.env, key, _actions(L))
    np.testing.assert_array_equal(obs, ref[0][0])
    for i, a in enumerate(_actions(L)):
        obs, reward, terminated, truncated, info = env.step(a)
        r_obs, r_rew, r_crash, r_trunc = ref[i + 1]
        np.testing.assert_array_equal(obs, r_obs)
        assert reward == pytest.approx(r_rew, rel=1e-6)  # one ulp: another compiled program
        assert terminated == (r_crash > 0.5) and truncated == (r_trunc > 0.5)
        if terminated or truncated:
            break
    if config is CRASHY:
        assert terminated and not truncated, "a crash terminates"
        assert reward <= config.worst_step_reward, "the crash pays the penalty"
    else:
        assert truncated and not terminated and i == L - 1, "the time limit truncates after L steps"


def test_seeded_resets_are_reproducible():
    env = ge.QuadrotorGymEnv(CONFIG)
    first = [env.reset(seed=3)[0], env.reset()[0], env.reset()[0]]
    again = [env.reset(seed=3)[0], env.reset()[0], env.reset()[0]]
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[0], first[1]), "an unseeded reset draws a new episode"
    assert not np.array_equal(first[0], env.reset(seed=4)[0])


def test_vector_env_is_the_single_env_batched():
    """reset(seed=s) seeds env i as QuadrotorGymEnv.reset(seed=s + i): the same first episodes."""
    n = 4
    venv = ge.QuadrotorVectorEnv(n, CONFIG)
    assert venv.observation_space.shape == (n, 22) and venv.action_space.shape == (n, 4)
    assert venv.single_observation_space == ge.observation_space()
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    actions = _actions(L, n)
    obs, infos = venv.reset(seed=10)
    assert obs.dtype == np.float32 and obs in venv.observation_space
    assert infos["_distance"].all() and infos["distance"].shape == (n,)
    vec = [venv.step(a) for a in actions]
    env = ge.QuadrotorGymEnv(CONFIG)
    for i in range(n):
        o, _ = env.reset(seed=10 + i)
        np.testing.assert_array_equal(obs[i], o)
        for t in range(L):
            o, r, term, trunc, _ = env.step(actions[t, i])
            np.testing.assert_array_equal(vec[t][0][i], o)
            assert vec[t][1][i] == pytest.approx(r, rel=1e-6) and vec[t][2][i] == term and vec[t][3][i] == trunc
    assert vec[-1][3].all(), "every env truncates at the time limit"


def test_vector_next_step_autoreset():
    """Gymnasium's default: the step after an episode ends starts the next one (reward 0, flags
    false, action ignored); the new episode is a fresh draw."""
    n = 4  # as in the test above: the same compiled programs
    venv = ge.QuadrotorVectorEnv(n, CONFIG, autoreset_mode="NextStep")
    first, _ = venv.reset(seed=0)
    for a in _actions(L, n):
        _, _, term, trunc, _ = venv.step(a)
    assert trunc.all()
    obs, reward, term, trunc, infos = venv.step(np.ones((n, 4), np.float32))
    np.testing.assert_array_equal(reward, 0.0)
    assert not term.any() and not trunc.any()
    np.testing.assert_array_equal(infos["time"], 0.0)
    np.testing.assert_array_equal(obs[:, 18:22], np.asarray(venv.state.obs)[:, 18:22])
    assert not np.array_equal(obs, first), "a new episode, not a replay of the first"
    _, reward, _, _, infos = venv.step(np.zeros((n, 4), np.float32))
    assert (reward < 0).all()
    np.testing.assert_allclose(infos["time"], 0.01)


def test_vector_same_step_reproduces_wrap_for_training():
    """SAME_STEP is quadjax's training batch: obs, rewards and ends equal wrap_for_training's,
    bitwise, through several episodes with crashes; info["final_obs"] holds each ended
    episode's last observation."""
    n, steps = 4, 3 * L
    cfg = EnvConfig(failed_rotors=(1, 2, 3, 4), episode_length=L, crash_distance=0.004)
    venv = ge.QuadrotorVectorEnv(n, cfg, autoreset_mode=AutoresetMode.SAME_STEP)
    batch = wrap_for_training(QuadrotorEnv(cfg))
    keys = np.stack([ge._key_from(seeding.np_random(5 + i)[0]) for i in range(n)])
    state = jax.jit(batch.reset)(jnp.asarray(keys))
    step = jax.jit(batch.step)
    obs, _ = venv.reset(seed=5)
    np.testing.assert_array_equal(obs, np.asarray(state.obs))
    ends = 0
    for a in _actions(steps, n, seed=2):
        obs, reward, term, trunc, infos = venv.step(a)
        state = step(state, jnp.asarray(a))
        np.testing.assert_array_equal(obs, np.asarray(state.obs))
        np.testing.assert_allclose(reward, np.asarray(state.reward), rtol=1e-6)
        np.testing.assert_array_equal(term | trunc, np.asarray(state.done) > 0.5)
        np.testing.assert_array_equal(trunc, np.asarray(state.info["truncation"]) > 0.5)
        ended = term | trunc
        if ended.any():
            ends += ended.sum()
            np.testing.assert_array_equal(infos["_final_obs"], ended)
            for i in np.flatnonzero(ended):
                np.testing.assert_array_equal(infos["final_obs"][i], np.asarray(state.info["final_obs"])[i])
            assert all(infos["final_obs"][i] is None for i in np.flatnonzero(~ended))
            np.testing.assert_array_equal(infos["time"][ended], 0.0)
        else:
            assert "final_obs" not in infos
    assert ends >= 2 * n


def test_vector_disabled_autoreset_and_reset_mask():
    n = 4  # as in the tests above: the same compiled reset
    venv = ge.QuadrotorVectorEnv(n, CONFIG, autoreset_mode=AutoresetMode.DISABLED)
    venv.reset(seed=1)
    for a in _actions(L, n):
        obs, *_ = venv.step(a)
    mask = np.array([True, False, True, False])
    new, infos = venv.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(new[~mask], obs[~mask])
    assert not (new[mask] == obs[mask]).all(axis=1).any(), "the masked envs start new episodes"
    np.testing.assert_allclose(infos["time"], [0.0, L * 0.01, 0.0, L * 0.01], rtol=1e-6)
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.ones(3, bool)})


def test_make_vec_and_seed_lists():
    envs = gym.make_vec(ge.ENV_ID, num_envs=4, config=CONFIG)  # 4: the vector tests' compiled reset
    assert isinstance(envs.unwrapped, ge.QuadrotorVectorEnv)
    obs, _ = envs.reset(seed=[11, 12, 13, 14])
    np.testing.assert_array_equal(obs[1], ge.QuadrotorGymEnv(CONFIG).reset(seed=12)[0])
    with pytest.raises(ValueError, match="num_envs"):
        envs.reset(seed=[1, 2, 3])


def test_packing_round_trip():
    """The one-array state carry keeps every leaf bitwise, 64-bit and bool leaves included."""
    with jax.enable_x64(True):
        tree = {"f64": jnp.arange(6.0).reshape(2, 3) / 7, "i32": jnp.array([[1], [-2]], jnp.int32),
                "b": jnp.array([True, False]), "u": jnp.array([[3, 4], [5, 6]], jnp.uint32)}
        packer = ge._Packed(tree, batch_ndim=1)
        packed = jax.jit(packer.pack)(tree)
        assert packed.dtype == jnp.uint32 and packed.shape == (2, 3 * 2 + 1 + 1 + 2)
        back = jax.jit(packer.unpack)(packed)
        for k in tree:
            assert back[k].dtype == tree[k].dtype
            np.testing.assert_array_equal(np.asarray(back[k]), np.asarray(tree[k]))
