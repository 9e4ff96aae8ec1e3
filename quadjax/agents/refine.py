"""Refine a trained policy by gradient descent through the differentiable simulator.

SAC's deterministic policy is an integrator on the PWMs (the action is a PWM
increment), and it comes to rest wherever its output crosses zero: a few
centimetres off the goal, the same offset for every seed. The simulator is pure
JAX, so the closed loop (vehicle + policy) is differentiable, and the error itself
can be descended: each iteration flies a batch of vehicles for `refine.horizon`
steps with the deterministic policy and takes an Adam step on

    mean over steps and vehicles of  huber(|p_goal - p|) + refine.smoothness * sum_i (u_i,t - u_i,t-1)^2

(m^2; huber is the square up to `refine.huber` m and linear beyond; the second term
keeps the PWMs from chattering; with `refine.relative_floor` > 0 each vehicle's mean over
the steps is weighted by 1 / (floor + that mean), so vehicles pull by their relative error
and a precise one is not drowned by one far off), back-propagated through the
dynamics of the window (truncated backpropagation through time). The flights go on
from one window to the next and restart with fresh draws when they end, so the
windows cover the whole episode: the transient after the failure and the long hover.

Those flights spend most of their time hovering, so a policy that diverges in the
spin-up after the failure from a few starts would keep crashing there. With
`refine.transient_envs > 0` each step also flies that many fresh failures for
`refine.transient_horizon` steps and adds the same mean with the plain squared error
(no Huber cap, so a vehicle drifting off weighs in proportion), times
`refine.transient_weight` (why it is needed, with the measurements: docs/training.md).

The task is the training config's own (rotors, goals, wind, start states, vehicle
randomisation), with `refine.episode_length`-step episodes.

Only the actor's weights change; the exported policy has the same format.
`make_refiner` builds the jitted step (`refine.chunk` iterations in one `lax.scan`).
`quadjax.runs.training.train` runs it after SAC when `refine.iterations > 0`
(`refine_run`: evaluations, the log and the exported files); `python -m quadjax refine`
(`quadjax.cli.refine`) refines an existing run or policy file.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from quadjax.agents.config import TrainConfig
from quadjax.policy.networks import Actor, deterministic_action
from quadjax.task.env import QuadrotorEnv
from quadjax.task.wrappers import wrap_for_training

__all__ = ["RefineSettings", "RefineState", "Refiner", "make_refiner", "refine_env", "refine_params", "trainer_refiner",
           "actor_params_from_policy", "policy_action_fn"]


@struct.dataclass
class RefineState:
    """What one refinement chunk carries to the next: the actor, its optimiser and the flights."""
    actor: Any
    """Actor parameters (flax `sac.Actor`), the policy being refined."""
    opt_state: Any
    env_state: Any
    """The batch of flights, continued from one window to the next."""
    iterations: jax.Array
    key: jax.Array
    """Draws the fresh failures of the transient flights."""


def _huber_squared(dist: jax.Array, delta: jax.Array, delta_squared: jax.Array) -> jax.Array:
    """dist^2 up to `delta`, then growing linearly (2 delta dist - delta^2): far-off vehicles
    (transients, sharp turns of a path) pull on the policy no harder than one at `delta`."""
    return jnp.where(dist <= delta, dist * dist, 2.0 * delta * dist - delta_squared)


class RefineSettings(NamedTuple):
    """The refinement's numeric settings, handed to its jitted programs as values (so a new
    value is not a new compile); the sizes (flights, horizons, chunk) and the PWM clip's
    gradient stay constants of the programs. `of(config)` reads them from a training config."""

    lr: float
    grad_clip: float
    huber: float
    huber_squared: float
    """huber^2 in float64, as a constant of the program would be, then rounded to float32."""
    smoothness: float
    transient_weight: float
    relative_floor: float
    crash_distance: float
    crash_distance_squared: float

    @classmethod
    def of(cls, config: TrainConfig) -> RefineSettings:
        r, crash = config.refine, config.task.crash_distance
        return cls(lr=r.lr, grad_clip=r.grad_clip, huber=r.huber, huber_squared=r.huber * r.huber,
                   smoothness=r.smoothness, transient_weight=r.transient_weight, relative_floor=r.relative_floor,
                   crash_distance=crash, crash_distance_squared=crash * crash)


def refine_env(config: TrainConfig, base: QuadrotorEnv) -> Any:
    """The training task with `refine.episode_length`-step episodes, vmapped and auto-resetting,
    its PWM clip passing `refine.clip_gradient` where it clips."""
    env_config = dataclasses.replace(config.task, episode_length=config.refine.episode_length,
                                     pwm_clip_gradient=config.refine.clip_gradient)
    return wrap_for_training(QuadrotorEnv(env_config, base.params, randomize_params=base.randomize_params))


@dataclasses.dataclass(frozen=True)
class Refiner:
    """The jitted pieces of the refinement (see `make_refiner`), with the numeric settings they use."""

    init: Callable[[Any, jax.Array], RefineState]
    jit_chunk: Callable[..., tuple[RefineState, dict]]
    """The jitted chunk and one window's loss terms with the loss's gradient, each taking the settings
    as its last argument."""
    jit_terms_and_grad: Callable[..., tuple[dict, Any]]
    settings: RefineSettings
    """The numeric settings `chunk`, `loss_and_grad` and `loss_terms` use (`with_settings` for others)."""

    def with_settings(self, settings: RefineSettings) -> Refiner:
        """The same compiled programs with other numeric settings."""
        return dataclasses.replace(self, settings=settings)

    def chunk(self, state: RefineState) -> tuple[RefineState, dict]:
        return self.jit_chunk(state, self.settings)

    def loss_and_grad(self, actor_params: Any, env_state: Any, key: jax.Array | None = None) -> tuple[jax.Array, Any]:
        terms, grads = self.jit_terms_and_grad(actor_params, env_state, _default_key(key), self.settings)
        return terms["loss"], grads

    def loss_terms(self, actor_params: Any, env_state: Any, key: jax.Array | None = None) -> dict:
        return self.jit_terms_and_grad(actor_params, env_state, _default_key(key), self.settings)[0]


def _default_key(key: jax.Array | None) -> jax.Array:
    return jax.random.PRNGKey(0) if key is None else key


def make_refiner(config: TrainConfig, base: QuadrotorEnv, policy: Callable[[Any, jax.Array], jax.Array]) -> Refiner:
    """`init(actor_params, key) -> RefineState`; `chunk(state) -> (state, metrics)`, which runs
    `refine.chunk` iterations and returns their mean loss, squared error (m^2) and |PWM
    change| per step; `loss_and_grad(actor_params, env_state, key)`: one window's loss and its
    gradient; `loss_terms(actor_params, env_state, key)`: the same window's loss with its
    continuing-flight (Huber) and fresh-failure (plain) squared errors and each continuing
    flight's cost (`vehicle_costs`). Both are one jitted program (the terms are the value whose
    gradient `loss_and_grad` returns), for inspection and tests; the refinement runs `chunk`.
    All jitted; `chunk`, `loss_and_grad` and `loss_terms` use the config's numeric settings
    (`RefineSettings`), and `Refiner.with_settings` runs the same compiled programs with others.
    `policy(actor_params, raw_obs) -> action` is the deterministic, exported behaviour
    (`quadjax.policy.networks.deterministic_action`)."""
    env = refine_env(config, base)
    r = config.refine

    def optimizer(s: RefineSettings) -> optax.GradientTransformation:
        return optax.chain(optax.clip_by_global_norm(s.grad_clip), optax.adam(s.lr))

    def fly(actor_params, env_state, horizon: int, delta, delta_squared):
        """`horizon` closed-loop steps; per step and vehicle: (huber error, squared PWM change, |PWM change|)."""
        def body(state, _):
            new = env.step(state, policy(actor_params, state.obs))
            error = new.pipeline_state.quad.position - new.info["goal"]
            du = new.pipeline_state.pwm - state.pipeline_state.pwm
            live = 1.0 - new.done  # the step that ends an episode (and restarts it) is left out
            dist = jnp.sqrt(jnp.sum(error * error, axis=-1) + 1e-12)
            return new, (_huber_squared(dist, delta, delta_squared) * live, jnp.sum(du * du, axis=-1) * live,
                         jnp.sum(jnp.abs(du), axis=-1) * live)

        return jax.lax.scan(body, env_state, None, length=horizon)

    def continuing_term(costs, floor):
        """The plain mean of the vehicles' costs, or (relative floor > 0) their mean weighted by
        1 / (floor + cost), the weights scaled to mean 1 and held constant."""
        w = jax.lax.stop_gradient(1.0 / (jnp.where(floor > 0, floor, 1.0) + costs))
        return jnp.where(floor > 0, jnp.sum(w * costs) / jnp.sum(w), jnp.mean(costs))

    def window(actor_params, env_state, key, s: RefineSettings):
        final, (sq, smooth, du_abs) = fly(actor_params, env_state, r.horizon, s.huber, s.huber_squared)
        costs = jnp.mean(sq + s.smoothness * smooth, axis=0)  # each vehicle's mean cost over the window
        loss = continuing_term(costs, s.relative_floor)
        transient_sq = jnp.zeros(())
        if r.transient_envs:
            # Fresh failures, flown through the spin-up; squared error up to the crash distance.
            fresh = env.reset(jax.random.split(key, r.transient_envs))
            _, (tsq, tsmooth, _) = fly(actor_params, fresh, r.transient_horizon, s.crash_distance,
                                       s.crash_distance_squared)
            loss = loss + s.transient_weight * jnp.mean(tsq + s.smoothness * tsmooth)
            transient_sq = jnp.mean(tsq)
        return loss, (jax.lax.stop_gradient(final), jnp.mean(sq), jnp.mean(du_abs), transient_sq, costs)

    def spread_phases(actor_params, env_state, key):
        """Flight i flown by `actor_params` for its first `offsets[i]` steps (uniform in 0 to
        `episode_length` - 1) and held after: the flights at their own points of their episodes."""
        offsets = jax.random.randint(key, (r.envs,), 0, r.episode_length)

        def body(state, step):
            moved = env.step(state, policy(actor_params, state.obs))
            move = step < offsets
            return jax.tree.map(lambda new, old: jnp.where(move.reshape(move.shape + (1,) * (new.ndim - 1)), new, old),
                                moved, state), None

        return jax.lax.scan(body, env_state, jnp.arange(r.episode_length - 1))[0]

    def init(actor_params, key: jax.Array) -> RefineState:
        key, reset_key = jax.random.split(key)
        env_state = env.reset(jax.random.split(reset_key, r.envs))
        if r.random_phases:
            key, phase_key = jax.random.split(key)
            env_state = spread_phases(actor_params, env_state, phase_key)
        # Adam's state does not depend on the settings' values.
        return RefineState(actor=actor_params, opt_state=optimizer(RefineSettings.of(config)).init(actor_params),
                           env_state=env_state, iterations=jnp.zeros((), jnp.int32), key=key)

    def chunk(state: RefineState, s: RefineSettings) -> tuple[RefineState, dict]:
        opt = optimizer(s)

        def one(state: RefineState, _):
            key, sub = jax.random.split(state.key)
            (loss, (env_state, sq, du, tsq, _)), grads = jax.value_and_grad(window, has_aux=True)(
                state.actor, state.env_state, sub, s)
            updates, opt_state = opt.update(grads, state.opt_state, state.actor)
            new = RefineState(actor=optax.apply_updates(state.actor, updates), opt_state=opt_state,
                              env_state=env_state, iterations=state.iterations + 1, key=key)
            metrics = {"loss": loss, "squared_error": sq, "pwm_change": du}
            if r.transient_envs:
                metrics["transient_squared_error"] = tsq
            return new, metrics

        state, metrics = jax.lax.scan(one, state, None, length=r.chunk)
        return state, jax.tree.map(jnp.mean, metrics)

    def terms_and_grad(actor_params, env_state, key, s: RefineSettings) -> tuple[dict, Any]:
        (loss, (_, sq, _, tsq, costs)), grads = jax.value_and_grad(window, has_aux=True)(
            actor_params, env_state, key, s)
        return {"loss": loss, "squared_error": sq, "transient_squared_error": tsq, "vehicle_costs": costs}, grads

    return Refiner(init=jax.jit(init), jit_chunk=jax.jit(chunk, donate_argnums=0),
                   jit_terms_and_grad=jax.jit(terms_and_grad), settings=RefineSettings.of(config))


def trainer_refiner(trainer: Any) -> Refiner:
    """`make_refiner` for a `quadjax.agents.sac.trainer.Trainer`: its task, and its actor's exported behaviour."""
    def policy(params, obs):
        return deterministic_action(trainer.actor, params, obs, trainer.obs_mean, trainer.obs_std)
    return make_refiner(trainer.config, trainer.env, policy)


def refine_params(trainer: Any, actor_params: Any, steps: int, seed: int = 0, cache: dict | None = None,
                  stop: Callable[[Any], bool] | None = None) -> Any:
    """`actor_params` refined for `steps` steps on the trainer's task, with no evaluation of its
    own (the caller judges the result, for example by the hover check). With `stop`, the caller
    judges the iterate (host parameters) every `refine.eval_every` chunks and after the last, and
    the refinement ends at the first iterate `stop` accepts, as `eval.stop_on_pass` ends a run's.
    `cache` (a dict kept by the caller) holds the compiled refiner between calls."""
    config = trainer.config
    cache = {} if cache is None else cache
    if "refiner" not in cache:
        cache["refiner"] = trainer_refiner(trainer)
    refiner = cache["refiner"]
    state = refiner.init(actor_params, jax.random.PRNGKey(seed + 3_000_017))
    chunks = -(-steps // config.refine.chunk)
    for c in range(chunks):
        state, _ = refiner.chunk(state)
        if stop is not None and ((c + 1) % config.refine.eval_every == 0 or c == chunks - 1):
            params = jax.device_get(state.actor)
            if stop(params):
                return params
    return jax.device_get(state.actor)


def actor_params_from_policy(policy: Any, init_log_std: float = -1.5) -> dict:
    """Flax `sac.Actor` parameters holding an exported policy's layers (its log-std head,
    which the export drops, set to the initial constant)."""
    layers = list(zip(policy.weights, policy.biases, strict=True))
    params = {f"Dense_{i}": {"kernel": jnp.asarray(w), "bias": jnp.asarray(b)} for i, (w, b) in enumerate(layers[:-1])}
    w, b = layers[-1]
    params["mean"] = {"kernel": jnp.asarray(w), "bias": jnp.asarray(b)}
    params["log_std"] = {"kernel": jnp.zeros_like(w), "bias": jnp.full(b.shape, init_log_std, np.float32)}
    return {"params": params}


def policy_action_fn(policy: Any) -> Callable[[jax.Array], jax.Array]:
    """An exported policy's deterministic action tanh(mean) as a traceable function of raw
    observations, on its own networks and observation scaling (`Policy.__call__` in JAX)."""
    net = Actor(hidden=tuple(int(w.shape[1]) for w in policy.weights[:-1]))
    params = actor_params_from_policy(policy)
    mean, std = jnp.asarray(policy.obs_mean), jnp.asarray(policy.obs_std)
    return lambda obs: deterministic_action(net, params, obs, mean, std)

