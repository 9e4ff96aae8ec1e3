"""The single-rotor-failure task through Gymnasium's API, for users of other RL libraries.

    import gymnasium as gym
    import quadjax.task.gymnasium_env  # registers the ids below

    env = gym.make("quadjax/SingleRotorFailure-v0")                 # one vehicle, NumPy in and out
    envs = gym.make_vec("quadjax/SingleRotorFailure-v0", num_envs=256)   # the jitted batch

* `QuadrotorGymEnv` is a `gymnasium.Env` around one `QuadrotorEnv`: `reset(seed=, options=)`
  returns `(obs, info)`, `step(action)` returns `(obs, reward, terminated, truncated, info)`,
  with the SPEC section 4 observation (22, float32) and action in [-1, 1]^4 (float32).
  Each call runs one jitted JAX function and moves one small array to the host.
* `QuadrotorVectorEnv` is a `gymnasium.vector.VectorEnv` whose `num_envs` vehicles advance in
  one jitted, vmapped step (the batch the quadjax trainer learns from), with Gymnasium 1.x
  autoreset modes: `NEXT_STEP` (Gymnasium's default: the step after an episode ends returns
  the next episode's first observation, reward 0, and ignores that env's action),
  `SAME_STEP` (the episode that ended is replaced within the same step; its last observation
  is in `info["final_obs"]`, as `quadjax.task.wrappers.wrap_for_training` does it) and `DISABLED`
  (reset finished envs with `reset(options={"reset_mask": mask})`).

Episode ends, as in `QuadrotorEnv`: `terminated` is a crash (non-finite state, or the goal
error above `EnvConfig.crash_distance`); `truncated` is the time limit
(`EnvConfig.episode_length`, 1000 steps = 10 s by default) or the end of the maneuver (land).
The env applies its own time limit, so no `TimeLimit` wrapper is registered. Bootstrap
through `truncated`, never through `terminated`. A crash's reward is the crash penalty of
SPEC section 4 (a crash never pays the agent).

`info`: `distance` (goal error norm, m), `failed_rotor` (1..4, 0 for none) and `time` (s since
the failure). For the vector env each is an (N,) array with Gymnasium's `_key` mask beside it.

Seeding follows Gymnasium: `reset(seed=s)` seeds `self.np_random`, and each reset's JAX key
(two uint32 words) is drawn from it, so `reset()` after a seeded reset is deterministic too.
The vector env's `reset(seed=s)` seeds env i with s + i, as `QuadrotorGymEnv.reset(seed=s + i)`
does (the same first episode, to float32 rounding: they are different compiled programs); a
list seeds each env. Episodes that a vector env starts on its own (autoreset) draw their key
on the device from the ended episode's key, the rule of `quadjax.task.wrappers.AutoResetWrapper`;
in `SAME_STEP` mode the vector env reproduces `wrap_for_training`'s batch (the same episodes,
observations and ends).

The observation space is unbounded where the state is (goal error, velocity, body rates;
`check_env` warns about those infinite bounds), [-1, 1] for R(q) up to float32 rounding (also
left unbounded so a rounding excess is never outside the space) and [0, 1] for the PWMs.
No rendering (`render_mode` must be None); `quadjax.report.mjcf` has a MuJoCo model of the vehicle.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from quadjax.sim.params import QuadParams
from quadjax.task._brax import State
from quadjax.task.env import ACTION_SIZE, OBSERVATION_SIZE, EnvConfig, QuadrotorEnv

__all__ = ["QuadrotorGymEnv", "QuadrotorVectorEnv", "ENV_ID", "observation_space", "action_space", "make_vector_env"]

ENV_ID = "quadjax/SingleRotorFailure-v0"
"""Gymnasium id of the task (`gymnasium.make(ENV_ID, config=..., params=...)`); registered on import."""

# Layout of the one float32 row per env that each jitted call hands to the host.
_OBS = slice(0, OBSERVATION_SIZE)
_REWARD, _TERMINATED, _TRUNCATED, _DISTANCE, _FAILED, _TIME = range(OBSERVATION_SIZE, OBSERVATION_SIZE + 6)
_ROW = OBSERVATION_SIZE + 6


def observation_space() -> spaces.Box:
    """Box of the SPEC section 4 observation: PWMs in [0, 1], everything else unbounded."""
    low = np.full(OBSERVATION_SIZE, -np.inf, np.float32)
    high = np.full(OBSERVATION_SIZE, np.inf, np.float32)
    low[18:22], high[18:22] = 0.0, 1.0
    return spaces.Box(low, high, dtype=np.float32)


def action_space() -> spaces.Box:
    """Box [-1, 1]^4 float32: each rotor's PWM change in units of `EnvConfig.action_scale`."""
    return spaces.Box(-1.0, 1.0, (ACTION_SIZE,), dtype=np.float32)


def _row(state) -> jax.Array:
    """The host-bound float32 row of one env's Brax `State` (see the slots above)."""
    info = state.info
    t = state.pipeline_state.step.astype(jnp.float32) * info["params"].dt
    extra = jnp.stack([state.reward, info["crashed"], info["truncation"], state.metrics["distance"],
                       info["failed_rotor"].astype(jnp.float32), jnp.asarray(t, jnp.float32)])
    return jnp.concatenate([state.obs, extra.astype(jnp.float32)])


class _Packed:
    """Packs a pytree of 32- and 64-bit arrays into one uint32 array (and back) inside jit.

    A jitted call pays a dispatch cost per argument leaf; the env's Brax `State` has about 40
    leaves (the parameters, the trajectory, ...), which made one Gymnasium step take 5 to 10
    times longer than passing the same 100-odd numbers as one array. Leaves keep
    `batch_ndim` leading axes; 64-bit leaves (under `jax_enable_x64`) take two words."""

    def __init__(self, example, batch_ndim: int = 0):
        leaves, self.treedef = jax.tree.flatten(example)
        self.batch_ndim = batch_ndim
        self.specs = [(tuple(x.shape[batch_ndim:]), jnp.dtype(x.dtype)) for x in leaves]

    def pack(self, tree) -> jax.Array:
        parts = []
        for x, (_, dtype) in zip(jax.tree.leaves(tree), self.specs, strict=True):
            x = jnp.asarray(x, dtype)
            batch = x.shape[:self.batch_ndim]
            if dtype == jnp.bool_:
                x = x.astype(jnp.uint32)
            if x.dtype.itemsize not in (4, 8):
                raise TypeError(f"cannot pack a {x.dtype} leaf")
            parts.append(jax.lax.bitcast_convert_type(x, jnp.uint32).reshape(batch + (-1,)))  # 8 bytes: 2 words
        return jnp.concatenate(parts, axis=-1)

    def unpack(self, packed: jax.Array):
        batch, leaves, at = packed.shape[:-1], [], 0
        for shape, dtype in self.specs:
            size = int(np.prod(shape, dtype=int))
            wide = jnp.dtype(dtype).itemsize == 8
            words = packed[..., at:at + size * (2 if wide else 1)]
            at += words.shape[-1]
            if wide:
                x = jax.lax.bitcast_convert_type(words.reshape(batch + shape + (2,)), dtype)
            elif dtype == jnp.bool_:
                x = words.reshape(batch + shape) > 0
            else:
                x = jax.lax.bitcast_convert_type(words.reshape(batch + shape), dtype)
            leaves.append(x)
        return jax.tree.unflatten(self.treedef, leaves)


def _key_from(rng: np.random.Generator) -> np.ndarray:
    """A JAX PRNG key (raw uint32[2], the format of `jax.random.PRNGKey`) drawn from `rng`."""
    return rng.integers(0, 2**32, size=2, dtype=np.uint32)


def _check_action(action, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(action, np.float32)
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {a.shape}")
    return a


_COMPILED: dict = {}


def _cached(env: QuadrotorEnv, what: tuple, build):
    """Jitted functions of `env`, shared by every env of the same task: each new Gymnasium env
    (gym.make, make_vec_env's copies) would otherwise trace and compile its own."""
    params = tuple((str(np.asarray(x).dtype), np.asarray(x).tobytes()) for x in jax.tree.leaves(env.params))
    key = (type(env), env.config, params, env.randomize_params, what)
    if key not in _COMPILED:
        _COMPILED[key] = build()
    return _COMPILED[key]


def _build_env(env: QuadrotorEnv | None, config: EnvConfig | None, params: QuadParams | None,
               randomize_params) -> QuadrotorEnv:
    if env is not None:
        if config is not None or params is not None or randomize_params is not None:
            raise ValueError("pass either env or config/params/randomize_params, not both")
        return env
    env = QuadrotorEnv(config, params, randomize_params)
    if env.config.episode_length is None:
        raise ValueError("EnvConfig.episode_length=None has no time limit: Gymnasium episodes need one")
    return env


class QuadrotorGymEnv(gymnasium.Env):
    """One quadrotor with a failed rotor as a `gymnasium.Env` (see the module docstring).

    Args:
      config: task settings (`EnvConfig`); default: rotor 1 fails, hover goal, 1000-step episodes.
      params: vehicle parameters; default `make_params("paper")`.
      randomize_params: optional domain randomisation, as in `QuadrotorEnv`.
      env: an existing `QuadrotorEnv` instead of the three above.
      render_mode: must be None (no rendering).
    """

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None, params: QuadParams | None = None, randomize_params=None, *,
                 env: QuadrotorEnv | None = None, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported (no rendering)")
        self.env = _build_env(env, config, params, randomize_params)
        self.observation_space = observation_space()
        self.action_space = action_space()
        self.render_mode = None
        self._packer, self._reset_fn, self._step_fn = _cached(self.env, ("single",), lambda: self._build(self.env))
        self._state = None

    @staticmethod
    def _build(inner: QuadrotorEnv):
        packer = _Packed(jax.eval_shape(inner.reset, jax.ShapeDtypeStruct((2,), jnp.uint32)))

        def reset(key):
            state = inner.reset(key)
            return packer.pack(state), _row(state)

        def step(packed, action):
            state = inner.step(packer.unpack(packed), action)
            return packer.pack(state), _row(state)

        return packer, jax.jit(reset), jax.jit(step)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode (new failure draw, perturbation, goal and wind); `options` is unused."""
        super().reset(seed=seed)
        self._state, row = self._reset_fn(_key_from(self.np_random))
        row = np.asarray(row)
        return row[_OBS].copy(), self._info(row)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One 0.01 s control step; obs and reward from the new state (SPEC section 4)."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        self._state, row = self._step_fn(self._state, _check_action(action, (ACTION_SIZE,)))
        row = np.asarray(row)
        return (row[_OBS].copy(), float(row[_REWARD]), bool(row[_TERMINATED] > 0.5), bool(row[_TRUNCATED] > 0.5),
                self._info(row))

    @staticmethod
    def _info(row: np.ndarray) -> dict[str, Any]:
        return {"distance": float(row[_DISTANCE]), "failed_rotor": int(row[_FAILED]), "time": float(row[_TIME])}

    @property
    def state(self) -> State | None:
        """The current Brax `State` of the underlying `QuadrotorEnv` (JAX arrays), or None before reset."""
        return None if self._state is None else self._packer.unpack(self._state)


class QuadrotorVectorEnv(VectorEnv):
    """`num_envs` quadrotors stepped together by one jitted, vmapped step (see the module docstring).

    Args:
      num_envs: vehicles in the batch.
      config, params, randomize_params, env: as `QuadrotorGymEnv`.
      autoreset_mode: `AutoresetMode` (or its value string): NEXT_STEP (default), SAME_STEP or DISABLED.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, config: EnvConfig | None = None, params: QuadParams | None = None,
                 randomize_params=None, *, env: QuadrotorEnv | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported (no rendering)")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.env = _build_env(env, config, params, randomize_params)
        self.num_envs = int(num_envs)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.render_mode = None
        self.single_observation_space = observation_space()
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        what = ("vector", self.num_envs, self.autoreset_mode)
        self._packer, self._reset_fn, self._step_fn = _cached(self.env, what,
                                                              lambda: self._build(self.env, self.autoreset_mode))
        self._state = None
        self._autoreset = np.zeros(self.num_envs, bool)

    @staticmethod
    def _build(inner: QuadrotorEnv, mode: AutoresetMode):
        """Jitted batched reset and step (each returns the new state and the (N, row) host rows)."""
        packer = _Packed(jax.eval_shape(jax.vmap(inner.reset), jax.ShapeDtypeStruct((1, 2), jnp.uint32)), 1)
        vreset, vstep = jax.vmap(inner.reset), jax.vmap(inner.step)

        def select(mask, new, old):
            def pick(a, b):
                return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)
            return jax.tree.map(pick, new, old)

        def fresh_from(state):
            # The AutoResetWrapper rule: the next episode's key is split from the ended one's.
            keys = jax.vmap(jax.random.split)(state.info["rng"])
            return vreset(keys[:, 0])

        def reset(packed, keys, mask):
            """Reset where mask (all envs when packed is None)."""
            new = vreset(keys)
            new = new if packed is None else select(mask, new, packer.unpack(packed))
            return packer.pack(new), jax.vmap(_row)(new)

        def step(packed, action, autoreset):
            state = packer.unpack(packed)
            stepped = vstep(state, action)
            rows = jax.vmap(_row)(stepped)
            final_rows = rows
            if mode == AutoresetMode.NEXT_STEP:
                # Envs whose episode ended on the previous step start the next one now; their
                # action is ignored, reward and flags are 0 (Gymnasium's NEXT_STEP convention).
                # The reset is computed only on steps where some env needs it.
                def restart(_):
                    fresh = fresh_from(state)
                    new = select(autoreset, fresh, stepped)
                    return new, jnp.where(autoreset[:, None], jax.vmap(_row)(fresh).at[:, _REWARD:_TRUNCATED + 1]
                                          .set(0.0), rows)

                stepped, rows = jax.lax.cond(jnp.any(autoreset), restart, lambda _: (stepped, rows), None)
                final_rows = rows
            elif mode == AutoresetMode.SAME_STEP:
                # wrap_for_training's rule, step for step: the key chain advances every step, and
                # an env that ended starts its next episode from the first half of the split.
                done = stepped.done > 0.5
                keys = jax.vmap(jax.random.split)(stepped.info["rng"])
                stepped = stepped.replace(info={**stepped.info, "rng": keys[:, 1]})

                def replace(stepped):
                    fresh = vreset(keys[:, 0])
                    new = select(done, fresh, stepped)
                    # The fresh episode's obs and info; the ended step's reward and flags.
                    keep = jnp.zeros(_ROW, bool).at[_REWARD:_TRUNCATED + 1].set(True)
                    return new, jnp.where(done[:, None] & ~keep, jax.vmap(_row)(new), rows)

                stepped, rows = jax.lax.cond(jnp.any(done), replace, lambda s: (s, rows), stepped)
            return packer.pack(stepped), rows, final_rows

        reset_all = jax.jit(lambda keys: reset(None, keys, None))
        reset_some = jax.jit(reset)
        step_fn = jax.jit(step)

        def reset_fn(state, keys, mask):
            return reset_all(keys) if state is None else reset_some(state, keys, mask)

        return packer, reset_fn, step_fn

    def _keys(self, seed) -> np.ndarray:
        """(N, 2) uint32 reset keys: env i seeded with seed + i (or seed[i]) as QuadrotorGymEnv would be."""
        if seed is None:
            if self._np_random is None:
                self._np_random, self._np_random_seed = seeding.np_random()
            return self.np_random.integers(0, 2**32, size=(self.num_envs, 2), dtype=np.uint32)
        seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int | np.integer) else list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed list has {len(seeds)} entries, expected num_envs={self.num_envs}")
        # Later unseeded resets continue from the vector env's own generator, seeded by the first seed.
        self._np_random, self._np_random_seed = seeding.np_random(seeds[0])
        return np.stack([_key_from(seeding.np_random(s)[0]) for s in seeds])

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env, or those of `options["reset_mask"]` (a (num_envs,) bool array)."""
        mask = None if options is None else options.get("reset_mask")
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), "
                                 f"got {mask.dtype} {mask.shape}")
        if isinstance(seed, list) and None in seed:
            fill = np.random.SeedSequence().generate_state(len(seed))
            seed = [int(f) if s is None else s for s, f in zip(seed, fill)]
        keys = self._keys(seed)
        if self._state is None or mask is None:
            mask = np.ones(self.num_envs, bool)
            self._state, rows = self._reset_fn(None, keys, None)
        else:
            self._state, rows = self._reset_fn(self._state, keys, mask)
        rows = np.asarray(rows)
        self._autoreset = self._autoreset & ~mask
        return rows[:, _OBS].copy(), self._infos(rows)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env (see the autoreset modes in the module docstring)."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        actions = _check_action(actions, (self.num_envs, ACTION_SIZE))
        self._state, rows, final_rows = self._step_fn(self._state, actions, self._autoreset)
        rows = np.asarray(rows)
        terminated, truncated = rows[:, _TERMINATED] > 0.5, rows[:, _TRUNCATED] > 0.5
        infos = self._infos(rows)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._autoreset = terminated | truncated
        elif self.autoreset_mode == AutoresetMode.SAME_STEP:
            ended = terminated | truncated
            if ended.any():
                final = np.asarray(final_rows)
                final_obs = np.full(self.num_envs, None, dtype=object)
                for i in np.flatnonzero(ended):
                    final_obs[i] = final[i, _OBS].copy()
                infos["final_obs"], infos["_final_obs"] = final_obs, ended.copy()
                final_info = self._infos(final)
                for key in ("distance", "failed_rotor", "time"):
                    final_info[f"_{key}"] = ended.copy()
                infos["final_info"], infos["_final_info"] = final_info, ended.copy()
        return rows[:, _OBS].copy(), rows[:, _REWARD].copy(), terminated, truncated, infos

    def _infos(self, rows: np.ndarray) -> dict[str, Any]:
        n = self.num_envs
        return {"distance": rows[:, _DISTANCE].copy(), "_distance": np.ones(n, bool),
                "failed_rotor": rows[:, _FAILED].astype(np.int32), "_failed_rotor": np.ones(n, bool),
                "time": rows[:, _TIME].copy(), "_time": np.ones(n, bool)}

    @property
    def state(self) -> State | None:
        """The current batched Brax `State` (JAX arrays, leading axis num_envs), or None before reset."""
        return None if self._state is None else self._packer.unpack(self._state)


def make_vector_env(num_envs: int = 1, **kwargs: Any) -> QuadrotorVectorEnv:
    """`gymnasium.make_vec(ENV_ID, num_envs, vectorization_mode="vector_entry_point")` without the registry."""
    kwargs.pop("vectorization_mode", None)
    return QuadrotorVectorEnv(num_envs, **kwargs)


if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point=QuadrotorGymEnv, vector_entry_point=make_vector_env,
                       nondeterministic=False, disable_env_checker=False)
