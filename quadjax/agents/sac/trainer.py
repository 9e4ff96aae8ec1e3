"""End-to-end jitted SAC on vmapped quadrotor environments.

`make_trainer(config)` does the Python-side setup (env, networks, optimisers,
device mesh) and returns a `Trainer` with three pure, jitted functions:

- `init(key) -> TrainState`: networks, optimisers, replay buffer, env batch;
- `chunk(state) -> (state, metrics)`: `config.run.chunk_steps` vectorised env
  steps, each followed by `sac.updates_per_step` gradient updates, as one XLA
  program (`lax.scan`), with the state donated so buffers are updated in place;
  `metrics` is a dict of named scalars, logged as they are. SAC's numeric settings
  (`SACSettings`: learning rates, warm-up, the actor average) are values of that
  program, not constants, so runs that differ only in them, or in the run's bookkeeping,
  share one traced and compiled program (`program_config`);
- `evaluate(actor_params, key) -> dict`: deterministic hover runs (SPEC seeds,
  `config.eval.duration` long, flown by `quadjax.rollout.engine.fly`) with the hover
  check's rmse (`make_evaluator`, which also evaluates actors that another learner
  trains, such as a distilled student).

A population (`config.run.num_seeds` = K > 1) is K independent learners in one program: `init`,
`chunk` and `evaluate_members` are vmapped over a leading member axis of every leaf (member i seeded with
`run.seed + i`), metrics come back per member (shape (K,)), and `Trainer.member` takes one
member's state out. On several devices a population shares out every member's envs (as below),
or, with `run.population_split = "members"`, whole members: each device trains its own members
as single-device learners (their device axis of size 1 bound by `vmap`), with no communication.

Data parallelism: the state is split into `replicated` (parameters, optimiser
states: identical on every device) and `local` (env batch, replay buffer, keys:
one shard per device, leading axis = device). `chunk` runs under `shard_map`
over all `jax.devices()`; each device steps its own environments, samples its
own share of the batch, and gradients are averaged with `lax.pmean`, so the
update equals a single-device update on the whole batch. On one device this is
plain SPMD with no communication.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from quadjax.agents.config import EvalConfig, RefineConfig, RunConfig, SACConfig, TrainConfig
from quadjax.agents.sac import losses as sac
from quadjax.policy.networks import deterministic_action
from quadjax.rollout.engine import fly, jax_controller
from quadjax.sim.params import make_params
from quadjax.sim.randomization import SPEC_START
from quadjax.sim.trajectories import HOLD_TIME
from quadjax.task.env import REWARD_METRICS, QuadrotorEnv, observation_normalization
from quadjax.task.wrappers import wrap_for_training

__all__ = ["Trainer", "TrainState", "SACSettings", "LOSS_METRICS", "make_trainer", "make_evaluator",
           "deterministic_action", "all_finite", "describe_throughput"]

AXIS = "devices"
"""The mesh axis the envs, replay buffer and batch are sharded over (data parallelism)."""
MEMBERS = "members"
"""The mesh axis a population's members are placed on (run.population_split = "members")."""


@struct.dataclass
class Replicated:
    """Learner state that is the same on every device."""

    actor: Any
    actor_average: Any
    """Exponential moving average of the actor's parameters (config.sac.actor_average);
    the policy that is evaluated and exported. Equal to `actor` when the average is off."""
    critic: Any
    target_critic: Any
    log_alpha: jax.Array
    actor_opt: Any
    critic_opt: Any
    alpha_opt: Any
    env_steps: jax.Array
    """Vectorised env steps done so far (all devices step together)."""
    updates: jax.Array
    """Gradient updates done so far."""


@struct.dataclass
class Local:
    """Per-device state; every leaf has a leading device axis."""

    env_state: Any
    buffer: sac.ReplayBuffer
    episode_return: jax.Array
    key: jax.Array
    recent: Any = None
    """With sac.n_step = n > 1: the last n - 1 env steps (`sac.EnvStep`, oldest first), whose
    oldest becomes an n-step transition once the next step is taken; None with one-step returns."""


@struct.dataclass
class TrainState:
    """The whole SAC state between chunks: `replicated` on every device, `local` sharded over them."""
    replicated: Replicated
    local: Local


LOSS_METRICS = {
    "q_loss": "critic loss (twin critics' half squared TD errors, summed)",
    "actor_loss": "policy loss (alpha log pi - min Q)",
    "alpha": "entropy temperature",
    "entropy": "-mean log pi of the sampled actions",
    "q_mean": "mean Q of the batch",
}
"""What each gradient update reports, by name; a chunk logs their means over its updates (0
during the warm-up). A new term is logged by adding it here and to the update's `stats`."""


class SACSettings(NamedTuple):
    """The SAC settings that the trainer's chunk takes as values (a new value is not a new compile);
    sizes, widths, the n-step length, the schedule's shape, gamma and tau stay constants of the
    program. `of(config)` reads them from a training config."""

    actor_lr: float
    critic_lr: float
    actor_lr_end: float
    """actor_lr * sac.lr_end_fraction: where the linear decay ends (unused when the fraction is 1)."""
    critic_lr_end: float
    alpha_lr: float
    learning_starts: int
    actor_average: float
    """The actor average's decay per update (sac.actor_average)."""
    actor_average_step: float
    """1 - actor_average, in float64 as a constant of the program would be, then rounded to float32."""
    random_warmup: bool
    """Random actions during the warm-up: true unless the run is warm-started (run.init_from)."""

    @classmethod
    def of(cls, config: TrainConfig) -> SACSettings:
        s = config.sac
        return cls(actor_lr=s.actor_lr, critic_lr=s.critic_lr, actor_lr_end=s.actor_lr * s.lr_end_fraction,
                   critic_lr_end=s.critic_lr * s.lr_end_fraction, alpha_lr=s.alpha_lr,
                   learning_starts=s.learning_starts, actor_average=s.actor_average,
                   actor_average_step=1.0 - s.actor_average, random_warmup=config.run.init_from is None)

    def on_mesh(self, mesh: Mesh) -> SACSettings:
        """The settings as the chunk's argument: float32, int32 and bool scalars, strongly typed (the
        program is the same whatever the values), replicated over `mesh` (every process's devices)."""
        replicated = NamedSharding(mesh, PartitionSpec())
        typed = [np.bool_(v) if isinstance(v, bool) else np.int32(v) if isinstance(v, int) else np.float32(v)
                 for v in self]
        return SACSettings(*(jax.make_array_from_callback((), replicated, lambda _, v=v: v) for v in typed))


@dataclasses.dataclass
class Trainer:
    """Jitted training functions and the objects they were built from."""

    config: TrainConfig
    env: QuadrotorEnv
    actor: sac.Actor
    critic: sac.Critic
    mesh: Mesh
    init: Callable[[jax.Array], TrainState]
    """`init(key)`: the initial state; for a population, `key` holds one key per member
    (`initial_key` gives the run's)."""
    jit_chunk: Callable[[TrainState, SACSettings], tuple[TrainState, dict[str, jax.Array]]]
    """The jitted chunk, taking the numeric settings as its second argument (`chunk` gives it
    `settings`); its state argument is donated."""
    settings: SACSettings
    """The numeric settings `chunk` runs with (`SACSettings.of(config)`)."""
    evaluate: Callable[[Any, jax.Array], dict]
    """`evaluate(actor_params, key)`: one learner's evaluation (`make_evaluator`)."""
    obs_mean: jax.Array
    obs_std: jax.Array
    evaluate_members: Callable[[Any, jax.Array], dict] | None = None
    """For a population: `evaluate` of every member at once (parameters and figures with a
    leading member axis); None for a single learner."""

    def chunk(self, state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """One chunk (`state` is donated) and its metrics: `LOSS_METRICS`' means over its updates;
        the chunk's mean reward per step and env (`step_reward`) and of each of its terms (the env's
        `REWARD_METRICS`: `reward_distance`, ...); `episode_return` (mean return of the episodes
        that ended in it, NaN if none), `episodes` and `crashes` (counts, int32); and
        `first_bad_update`, the update count at the first non-finite loss or parameter in the
        chunk, -1 if none (a signal, not a figure). Averaged or summed over devices."""
        return self.jit_chunk(state, self.settings.on_mesh(self.mesh))

    def compiled_chunk(self, state: TrainState) -> Callable[[TrainState], tuple[TrainState, dict[str, jax.Array]]]:
        """`chunk`, compiled now for `state`'s shapes (ahead of a run whose processes must not
        compile at different times, `quadjax.runs.distributed`)."""
        settings = self.settings.on_mesh(self.mesh)
        compiled = self.jit_chunk.lower(state, settings).compile()
        return lambda state: compiled(state, settings)

    @property
    def num_devices(self) -> int:
        """Devices the batch (or, with run.population_split = "members", the population) is sharded over."""
        return self.mesh.devices.size

    @property
    def population(self) -> int:
        """Learners trained together (config.run.num_seeds); every state leaf has a leading
        axis of this size when it is above 1."""
        return self.config.run.num_seeds

    def initial_key(self) -> jax.Array:
        """The key `init` takes for this run: PRNGKey(run.seed), or one PRNGKey(run.seed + i) per
        member of a population (member i starts as the single run of seed + i does)."""
        seed = self.config.run.seed
        if self.population == 1:
            return jax.random.PRNGKey(seed)
        return jnp.stack([jax.random.PRNGKey(seed + i) for i in range(self.population)])

    def member(self, tree: Any, index: int) -> Any:
        """Member `index`'s part of a population's state, parameters or metrics (the tree itself
        for a single learner)."""
        return tree if self.population == 1 else jax.tree.map(lambda x: x[index], tree)

    @staticmethod
    def policy_params(state: TrainState) -> Any:
        """The actor parameters to evaluate and export (the moving average when on)."""
        return state.replicated.actor_average


def _optimizer(lr: float | jax.Array, clip: float | None, lr_end: float | jax.Array | None = None,
               decay_updates: int = 1) -> optax.GradientTransformation:
    """Adam, with the learning rate decaying linearly from `lr` to `lr_end` over `decay_updates`
    updates (constant when lr_end is None)."""
    schedule = lr if lr_end is None else optax.linear_schedule(lr, lr_end, max(decay_updates, 1))
    adam = optax.adam(schedule)
    return optax.chain(optax.clip_by_global_norm(clip), adam) if clip else adam


def _strongly_typed(x: jax.Array) -> jax.Array:
    """`x` with JAX's weak type dropped (same dtype, same values). The vehicle parameters are Python
    floats, so a fresh env batch holds weakly typed arrays; a state restored from a checkpoint
    (NumPy) holds strong ones. `init` returns strong types throughout, so a resumed run's chunk is
    the fresh run's program (one compilation-cache entry, not two)."""
    return jax.lax.convert_element_type(x, x.dtype)


def all_finite(tree: Any) -> jax.Array:
    """True when every leaf of `tree` is finite (a traced or concrete boolean)."""
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)]
    return jnp.all(jnp.stack(leaves))


def make_trainer(config: TrainConfig, devices: list | None = None) -> Trainer:
    """Build the env, networks and jitted functions for `config` (validated first).

    The jitted functions of the last few configs are kept: another trainer for the same config
    and devices in this process (a resumed run, a second run in a notebook), or for a config that
    differs only in fields no program is built from (`program_config`: a longer run, another seed,
    other learning rates), runs the programs the first one traced and compiled. Each call returns
    its own `Trainer`, with its own `config` and `settings`."""
    devices = tuple(devices or jax.devices())
    config.validate(num_devices=len(devices), num_processes=jax.process_count())
    built = _built_trainer(program_config(config), devices)
    return dataclasses.replace(built, config=config, settings=SACSettings.of(config))


def program_config(config: TrainConfig) -> TrainConfig:
    """`config` with every field that no program of the trainer is built from set to its default:
    the run's bookkeeping (seed, length, checkpoints, logging, a warm start), when and how often it
    evaluates and what it does after SAC (the refinement), and the `SACSettings` the chunk takes as
    values. Trainers of configs with the same program config share their traced and compiled
    functions (`make_trainer`). The run's length and the warm-up stay when the learning rates decay
    over the run (their schedule's length is a constant of the chunk)."""
    run, sac_defaults = RunConfig(), SACConfig()
    decays = config.sac.lr_end_fraction != 1.0
    run = dataclasses.replace(run, chunk_steps=config.run.chunk_steps, num_seeds=config.run.num_seeds,
                              population_split=config.run.population_split,
                              total_steps=config.run.total_steps if decays else run.total_steps)
    sac = dataclasses.replace(config.sac, actor_lr=sac_defaults.actor_lr, critic_lr=sac_defaults.critic_lr,
                              alpha_lr=sac_defaults.alpha_lr,
                              learning_starts=config.sac.learning_starts if decays else sac_defaults.learning_starts,
                              actor_average=0.5 if config.sac.actor_average > 0 else 0.0)  # whether one is kept
    evaluation = dataclasses.replace(EvalConfig(), seeds=config.eval.seeds, duration=config.eval.duration,
                                     trajectory=config.eval.trajectory)
    return dataclasses.replace(config, run=run, sac=sac, eval=evaluation, refine=RefineConfig())


@functools.lru_cache(maxsize=4)
def _built_trainer(config: TrainConfig, devices: tuple) -> Trainer:
    """`make_trainer`'s work, once per (program config, devices): it reads only the fields
    `program_config` keeps."""
    # The devices share out the envs (AXIS), or a population's whole members (MEMBERS): then each
    # member is one learner on one device.
    by_member = config.splits_members
    n_dev = 1 if by_member else len(devices)
    mesh = Mesh(np.asarray(devices), (MEMBERS if by_member else AXIS,))

    randomizer = config.vehicle.randomizer()
    env = QuadrotorEnv(config.task, make_params(config.vehicle.preset), randomize_params=randomizer)
    train_env = wrap_for_training(env)
    actor = sac.Actor(hidden=config.sac.actor_hidden, action_size=env.action_size, init_log_std=config.sac.init_log_std)
    critic = sac.Critic(hidden=config.sac.critic_hidden, layer_norm=config.sac.critic_layer_norm)
    decay_updates = max(config.run.total_steps - config.sac.learning_starts, 1) * config.sac.updates_per_step
    decays = config.sac.lr_end_fraction != 1.0

    def optimizers(s: SACSettings) -> tuple[optax.GradientTransformation, ...]:
        """The actor's, critics' and temperature's Adam with `s`'s learning rates (their states'
        structure does not depend on the values, so `init` builds them from the config's)."""
        return (_optimizer(s.actor_lr, config.sac.grad_clip, s.actor_lr_end if decays else None, decay_updates),
                _optimizer(s.critic_lr, config.sac.grad_clip, s.critic_lr_end if decays else None, decay_updates),
                optax.adam(s.alpha_lr))

    actor_opt, critic_opt, alpha_opt = optimizers(SACSettings.of(config))
    obs_mean, obs_std = observation_normalization(config.sac.obs_error_scale, config.sac.obs_velocity_scale)
    normalize = lambda o: (o - obs_mean) / obs_std

    n_local = config.sac.num_envs // n_dev
    batch_local = config.sac.batch_size // n_dev
    capacity_local = config.sac.buffer_size // n_dev
    target_entropy = config.sac.resolved_target_entropy
    gamma, tau, scale = config.sac.gamma, config.sac.tau, config.sac.reward_scale
    n_step, actor_every = config.sac.n_step, config.sac.actor_update_every

    # -- init -----------------------------------------------------------------
    def init(key: jax.Array) -> TrainState:
        k_actor, k_critic, k_env, k_loop = jax.random.split(key, 4)
        obs0 = jnp.zeros((1, env.observation_size))
        actor_params = actor.init(k_actor, obs0)
        critic_params = critic.init(k_critic, obs0, jnp.zeros((1, env.action_size)))
        log_alpha = jnp.log(jnp.asarray(config.sac.init_alpha, jnp.float32))
        replicated = Replicated(
            actor=actor_params, actor_average=actor_params, critic=critic_params, target_critic=critic_params,
            log_alpha=log_alpha,
            actor_opt=actor_opt.init(actor_params), critic_opt=critic_opt.init(critic_params),
            alpha_opt=alpha_opt.init(log_alpha), env_steps=jnp.zeros((), jnp.int32),
            updates=jnp.zeros((), jnp.int32),
        )

        def local_init(k_env, k_loop):
            env_state = train_env.reset(jax.random.split(k_env, n_local))
            recent = None
            if n_step > 1:
                z = lambda *shape: jnp.zeros((n_step - 1, n_local, *shape), jnp.float32)
                recent = sac.EnvStep(obs=z(env.observation_size), action=z(env.action_size), reward=z(),
                                     next_obs=z(env.observation_size), terminal=z(), done=z())
            return Local(env_state=env_state,
                         buffer=sac.buffer_init(capacity_local, env.observation_size, env.action_size),
                         episode_return=jnp.zeros(n_local, jnp.float32), key=k_loop, recent=recent)

        local = jax.vmap(local_init)(jax.random.split(k_env, n_dev), jax.random.split(k_loop, n_dev))
        return jax.tree.map(_strongly_typed, TrainState(replicated=replicated, local=local))

    # -- one gradient update (per device, gradients averaged over devices) ------
    def update(rep: Replicated, batch: sac.Transition, key: jax.Array, s: SACSettings):
        actor_opt, critic_opt, alpha_opt = optimizers(s)
        k_next, k_pi = jax.random.split(key)
        alpha = jnp.exp(rep.log_alpha)

        mean_n, log_std_n = actor.apply(rep.actor, normalize(batch.next_obs))
        next_action, next_logp = sac.tanh_gaussian(mean_n, log_std_n).sample_and_log_prob(seed=k_next)
        next_q = critic.apply(rep.target_critic, normalize(batch.next_obs), next_action)
        target = sac.critic_target(batch.reward, batch.discount, next_q, next_logp, alpha)

        def q_loss_fn(cp):
            q = critic.apply(cp, normalize(batch.obs), batch.action)
            return sac.critic_loss(q, target), q

        (q_loss, q), q_grads = jax.value_and_grad(q_loss_fn, has_aux=True)(rep.critic)
        q_grads = jax.lax.pmean(q_grads, AXIS)
        c_updates, critic_opt_state = critic_opt.update(q_grads, rep.critic_opt, rep.critic)
        critic_params = optax.apply_updates(rep.critic, c_updates)

        def pi_loss_fn(ap):
            mean, log_std = actor.apply(ap, normalize(batch.obs))
            action, logp = sac.tanh_gaussian(mean, log_std).sample_and_log_prob(seed=k_pi)
            q_pi = critic.apply(critic_params, normalize(batch.obs), action)
            return sac.actor_loss(logp, q_pi, alpha), logp

        def actor_step(rep):
            (pi_loss, logp), pi_grads = jax.value_and_grad(pi_loss_fn, has_aux=True)(rep.actor)
            pi_grads = jax.lax.pmean(pi_grads, AXIS)
            a_updates, actor_opt_state = actor_opt.update(pi_grads, rep.actor_opt, rep.actor)
            actor_params = optax.apply_updates(rep.actor, a_updates)

            al_loss, al_grad = jax.value_and_grad(sac.alpha_loss)(rep.log_alpha, logp, target_entropy)
            al_grad = jax.lax.pmean(al_grad, AXIS)
            al_updates, alpha_opt_state = alpha_opt.update(al_grad, rep.alpha_opt, rep.log_alpha)
            log_alpha = optax.apply_updates(rep.log_alpha, al_updates)
            return actor_params, actor_opt_state, log_alpha, alpha_opt_state, pi_loss, logp

        if actor_every == 1:
            actor_params, actor_opt_state, log_alpha, alpha_opt_state, pi_loss, logp = actor_step(rep)
        else:  # delayed: the actor and temperature step on every actor_every-th update only
            def hold(rep):
                mean, log_std = actor.apply(rep.actor, normalize(batch.obs))
                _, logp = sac.tanh_gaussian(mean, log_std).sample_and_log_prob(seed=k_pi)
                return rep.actor, rep.actor_opt, rep.log_alpha, rep.alpha_opt, jnp.zeros((), jnp.float32), logp
            actor_params, actor_opt_state, log_alpha, alpha_opt_state, pi_loss, logp = jax.lax.cond(
                rep.updates % actor_every == 0, actor_step, hold, rep)

        actor_average = (sac.polyak_update(rep.actor_average, actor_params, s.actor_average_step, s.actor_average)
                         if config.sac.actor_average > 0 else actor_params)
        new = rep.replace(
            actor=actor_params, actor_average=actor_average, critic=critic_params,
            target_critic=sac.polyak_update(rep.target_critic, critic_params, tau), log_alpha=log_alpha,
            actor_opt=actor_opt_state, critic_opt=critic_opt_state, alpha_opt=alpha_opt_state,
            updates=rep.updates + 1,
        )
        stats = {"q_loss": q_loss, "actor_loss": pi_loss, "alpha": alpha, "entropy": -jnp.mean(logp),
                 "q_mean": jnp.mean(q)}
        # Carried through the chunk as one vector in LOSS_METRICS' order (named again at its end): summed
        # that way the figures keep their bits (a dict of scalars compiles to other roundings).
        return new, jax.lax.pmean(jnp.stack([stats[name] for name in LOSS_METRICS]), AXIS)

    # -- one vectorised env step followed by K updates -------------------------
    def env_step(s: SACSettings, carry, _):
        rep, loc, acc = carry
        key, k_act, k_rand, k_mask, k_upd = jax.random.split(loc.key, 5)
        obs = loc.env_state.obs

        mean, log_std = actor.apply(rep.actor, normalize(obs))
        policy_action = sac.tanh_gaussian(mean, log_std).sample(seed=k_act)
        random_action = jax.random.uniform(k_rand, policy_action.shape, minval=-1.0, maxval=1.0)
        explore = jax.random.uniform(k_mask, (n_local, 1)) < config.sac.random_action_prob
        warmup = rep.env_steps < s.learning_starts
        # A warm-started run fills its buffer with its own (already flying) policy's actions.
        random_warmup = jnp.logical_and(warmup, s.random_warmup)
        action = jnp.where(jnp.logical_or(explore, random_warmup), random_action, policy_action)

        next_state = train_env.step(loc.env_state, action)
        step = sac.EnvStep(obs=obs, action=action, reward=next_state.reward * scale,
                           next_obs=next_state.info["final_obs"], terminal=next_state.info["crashed"],
                           done=next_state.done)
        if n_step == 1:
            recent = None
            buffer = sac.buffer_insert(loc.buffer, sac.n_step_transition(jax.tree.map(lambda x: x[None], step), gamma))
        else:  # the oldest of the last n steps becomes an n-step transition once n steps are known
            window = jax.tree.map(lambda old, new: jnp.concatenate([old, new[None]]), loc.recent, step)
            recent = jax.tree.map(lambda x: x[1:], window)
            buffer = sac.buffer_insert(loc.buffer, sac.n_step_transition(window, gamma),
                                       valid=rep.env_steps >= n_step - 1)

        # Episode bookkeeping (returns are unscaled rewards).
        ret = loc.episode_return + next_state.reward
        done = next_state.done
        sums = acc["sums"]
        sums = {
            "return_sum": sums["return_sum"] + jnp.sum(ret * done),
            "episodes": sums["episodes"] + jnp.sum(done),
            "crashes": sums["crashes"] + jnp.sum(next_state.info["crashed"]),
            "step_reward": sums["step_reward"] + jnp.sum(next_state.reward),
            **{name: sums[name] + jnp.sum(next_state.metrics[name]) for name in REWARD_METRICS},
        }
        acc = {**acc, "sums": sums}
        loc = loc.replace(env_state=next_state, buffer=buffer, episode_return=ret * (1.0 - done), key=key,
                          recent=recent)

        def do_updates(rep):
            def one(rep, k):
                batch = sac.buffer_sample(buffer, k, batch_local)
                return update(rep, batch, k, s)
            return jax.lax.scan(one, rep, jax.random.split(k_upd, config.sac.updates_per_step))

        def skip(rep):
            return rep, jnp.zeros((config.sac.updates_per_step, len(LOSS_METRICS)), jnp.float32)

        rep, stats = jax.lax.cond(warmup, skip, do_updates, rep)
        ok = jnp.logical_and(jnp.all(jnp.isfinite(stats)), all_finite((rep.actor, rep.critic, rep.log_alpha)))
        first_bad = jnp.where((acc["first_bad"] < 0) & ~ok, rep.updates, acc["first_bad"])
        acc = {**acc, "stats_sum": acc["stats_sum"] + jnp.sum(stats, axis=0),
               "stat_count": acc["stat_count"] + jnp.where(warmup, 0, config.sac.updates_per_step),
               "first_bad": first_bad}
        rep = rep.replace(env_steps=rep.env_steps + 1)
        return (rep, loc, acc), None

    def local_chunk(rep: Replicated, loc: Local, s: SACSettings):
        loc = jax.tree.map(lambda x: x[0], loc)  # drop the device axis of this shard
        zero = jnp.zeros((), jnp.float32)
        acc = {"sums": {name: zero for name in ("return_sum", "episodes", "crashes", "step_reward", *REWARD_METRICS)},
               "stats_sum": jnp.zeros(len(LOSS_METRICS), jnp.float32), "stat_count": jnp.zeros((), jnp.int32),
               "first_bad": jnp.asarray(-1, jnp.int32)}
        (rep, loc, acc), _ = jax.lax.scan(functools.partial(env_step, s), (rep, loc, acc), None,
                                          length=config.run.chunk_steps)
        sums = jax.lax.psum(acc["sums"], AXIS)
        nan = jnp.asarray(jnp.nan, jnp.float32)
        steps = config.run.chunk_steps * config.sac.num_envs
        stats = acc["stats_sum"] / jnp.maximum(acc["stat_count"], 1)
        metrics = {
            "episode_return": jnp.where(sums["episodes"] > 0, sums["return_sum"] / jnp.maximum(sums["episodes"], 1.0),
                                        nan),
            "episodes": sums["episodes"].astype(jnp.int32), "crashes": sums["crashes"].astype(jnp.int32),
            "step_reward": sums["step_reward"] / steps, **{name: sums[name] / steps for name in REWARD_METRICS},
            **{name: stats[i] for i, name in enumerate(LOSS_METRICS)},
            "first_bad_update": jax.lax.pmax(acc["first_bad"], AXIS),
        }
        return rep, jax.tree.map(lambda x: x[None], loc), metrics

    rep_spec = PartitionSpec()
    loc_spec = PartitionSpec(AXIS)
    if by_member:  # one learner per device: its device axis (size 1) is bound by vmap, not by the mesh
        def sharded_chunk(rep: Replicated, loc: Local, s: SACSettings):
            def one(loc):
                return local_chunk(rep, jax.tree.map(lambda x: x[None], loc), s)
            first = functools.partial(jax.tree.map, lambda x: x[0])
            rep, loc, metrics = jax.vmap(one, axis_name=AXIS)(loc)
            return first(rep), first(loc), first(metrics)
    else:
        sharded_chunk = jax.shard_map(local_chunk, mesh=mesh, in_specs=(rep_spec, loc_spec, PartitionSpec()),
                                      out_specs=(rep_spec, loc_spec, rep_spec), check_vma=False)

    def chunk(state: TrainState, s: SACSettings) -> tuple[TrainState, dict[str, jax.Array]]:
        rep, loc, metrics = sharded_chunk(state.replicated, state.local, s)
        return TrainState(replicated=rep, local=loc), metrics

    population = config.run.num_seeds
    if population > 1:  # K learners: every leaf gets a leading member axis
        rep_spec, loc_spec = PartitionSpec(None), PartitionSpec(None, AXIS)
        single_init, single_chunk = init, chunk

        def init(keys: jax.Array) -> TrainState:
            return jax.vmap(single_init)(keys)

        def chunk(state: TrainState, s: SACSettings) -> tuple[TrainState, dict[str, jax.Array]]:
            return jax.vmap(single_chunk, in_axes=(0, None))(state, s)

        if by_member:  # each device vmaps its own members; nothing crosses between devices
            rep_spec = loc_spec = PartitionSpec(MEMBERS)
            chunk = jax.shard_map(chunk, mesh=mesh, in_specs=(rep_spec, PartitionSpec()),
                                  out_specs=(rep_spec, rep_spec), check_vma=False)

    shardings = TrainState(replicated=NamedSharding(mesh, rep_spec), local=NamedSharding(mesh, loc_spec))
    jit_init = jax.jit(init, out_shardings=shardings)
    # The chunk hands its state back with `init`'s shardings: on one device XLA would otherwise return
    # the envs' shards unsharded, and each run's second call would be another signature for JAX.
    jit_chunk = jax.jit(chunk, donate_argnums=0, out_shardings=(shardings, None))

    evaluate = make_evaluator(config, env, actor, obs_mean, obs_std)
    members = make_evaluator(config, env, actor, obs_mean, obs_std, population=population,
                             mesh=mesh if by_member else None) if population > 1 else None
    return Trainer(config=config, env=env, actor=actor, critic=critic, mesh=mesh, init=jit_init,
                   jit_chunk=jit_chunk, settings=SACSettings.of(config), evaluate=evaluate, obs_mean=obs_mean,
                   obs_std=obs_std, evaluate_members=members)


def make_evaluator(config: TrainConfig, env: QuadrotorEnv, actor: sac.Actor, obs_mean: jax.Array, obs_std: jax.Array,
                   population: int = 1, mesh: Mesh | None = None) -> Callable[[Any, jax.Array], dict]:
    """The jitted `evaluate(actor_params, key) -> dict` of `Trainer`: `config.eval.seeds`
    deterministic flights of `actor` (observations scaled by `obs_mean`, `obs_std`), one
    episode each, `config.eval.duration` long, from the SPEC section 5 seeds with `env`'s
    rotors, wind and vehicles (its `randomize_params`) and `config.eval.trajectory`'s goal,
    flown by `quadjax.rollout.engine.fly`; returns, by name, the mean return (`eval_return`),
    the crashes (`eval_crashes`) and the mean and worst rmse over t >= 5 s (`eval_rmse_mean`,
    `eval_rmse_worst`; inf for a crashed flight). With `population` > 1 the actor parameters have a
    leading member axis and each figure is one per member, every member flying the same starts;
    with a `mesh` of MEMBERS, each device flies its own members."""
    eval_steps = int(round(config.eval.duration / float(env.params.dt)))
    # Evaluations start from the SPEC section 5 seeds, with the training task's rotors, wind and vehicles.
    spec = SPEC_START
    eval_config = dataclasses.replace(config.task, episode_length=eval_steps, trajectories=(config.eval.trajectory,),
                                      tilt_deg=(spec.tilt_min_deg, spec.tilt_max_deg), body_rate_max=spec.body_rate_max,
                                      velocity_max=spec.velocity_max, pwm_noise=spec.pwm_noise)
    eval_env = QuadrotorEnv(eval_config, env.params, randomize_params=env.randomize_params)
    window = (_first_step_at(HOLD_TIME, float(env.params.dt)), eval_steps)

    def evaluate(actor_params, key: jax.Array) -> dict:
        states = jax.vmap(eval_env.reset)(jax.random.split(key, config.eval.seeds))
        controller = jax_controller(lambda obs, _: deterministic_action(actor, actor_params, obs, obs_mean, obs_std))
        acc = fly(eval_env, controller, states, eval_steps, window=window, window_error="distance",
                  freeze=False).accumulators
        rmse = jnp.sqrt(acc["sq"] / jnp.maximum(acc["count"], 1))
        rmse = jnp.where(acc["crashed"] > 0, jnp.inf, rmse)
        return {"eval_return": jnp.mean(acc["return"]), "eval_crashes": jnp.sum(acc["crashed"]),
                "eval_rmse_mean": jnp.mean(rmse), "eval_rmse_worst": jnp.max(rmse)}

    if population == 1:
        return jax.jit(evaluate)
    members = jax.vmap(evaluate, in_axes=(0, None))
    if mesh is not None:
        members = jax.shard_map(members, mesh=mesh, in_specs=(PartitionSpec(MEMBERS), PartitionSpec()),
                                out_specs=PartitionSpec(MEMBERS), check_vma=False)
    return jax.jit(members)


def _first_step_at(seconds: float, dt: float) -> int:
    """The first step count whose time, float32 step * dt as the env's clock computes it, is >= `seconds`."""
    dt32 = np.float32(dt)
    step = max(int(seconds / dt) - 2, 0)
    while np.float32(step) * dt32 < np.float32(seconds):
        step += 1
    return step


def describe_throughput(config: TrainConfig, seconds: float) -> dict[str, float]:
    """env-steps/s and updates/s of one chunk that took `seconds`."""
    env_steps = config.run.chunk_steps * config.sac.num_envs
    updates = config.run.chunk_steps * config.sac.updates_per_step
    return {"env_steps_per_s": env_steps / seconds, "updates_per_s": updates / seconds} if seconds > 0 else {
        "env_steps_per_s": math.nan, "updates_per_s": math.nan}
