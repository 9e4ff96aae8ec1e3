"""One policy for any failed rotor, distilled from a rotor-1 policy through the vehicle's symmetries.

A rotor-1 policy already flies any failed rotor when its observation and action are
mapped through `quadjax.task.symmetry` (a mirror or a half turn), but that composition is not
one network of the SPEC section 6 format: it has to know which rotor failed. Distillation
makes it one: a student `sac.Actor` learns to output the teacher's action

    teacher(obs, k) = action_from_rotor1(pi_1(observation_to_rotor1(obs, k)), k)

on the states the student itself visits (DAgger, Ross et al. 2011): a batch of vehicles of
the training task flies, each step driven by the teacher with probability beta (1 at first,
down to 0 after `beta_iterations`) and by the student otherwise; every visited observation
is stored with the teacher's action in a ring buffer in device memory, and the student takes
an Adam step on the squared action error of a random batch. All of it is one `lax.scan` per
`chunk` iterations. The student (its own widths) is then usually refined on the same task
(`quadjax.agents.refine`). The command (`quadjax.cli.distill`) evaluates the student as the
trainer evaluates its actor and exports it:

    python -m quadjax distill --teacher policies/paper_hover.npz --preset any_rotor_hover --out runs/distill

The teacher may also be a controller with memory (a `quadjax.rollout.evaluation.Controller` for
rotor 1, such as the relaxed-hover baseline, `--teacher baseline`): its memory is carried
for every vehicle, fed the rotor-1 view of each observation whoever drives, and reset when
the vehicle's episode restarts. The student only sees the observation, so it learns the
teacher's action as a function of it (what the memory adds is averaged over).

    python -m quadjax distill --teacher baseline --preset robust --out runs/distill-baseline
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from quadjax.agents.config import TrainConfig
from quadjax.agents.sac import losses as sac
from quadjax.rollout.evaluation import jax_controller
from quadjax.task.env import QuadrotorEnv
from quadjax.task.symmetry import action_from_rotor1, observation_to_rotor1
from quadjax.task.wrappers import wrap_for_training

__all__ = ["DistillConfig", "DistillState", "make_distiller"]


@dataclasses.dataclass(frozen=True)
class DistillConfig:
    """Settings of the distillation (the task comes from a TrainConfig)."""

    iterations: int = 3000
    """Student gradient steps."""
    num_envs: int = 256
    """Vehicles flying at once."""
    steps_per_iteration: int = 2
    """Env steps of every vehicle per gradient step."""
    buffer_size: int = 131_072
    """Observations (with the teacher's actions) kept for regression (a multiple of num_envs)."""
    batch_size: int = 1024
    """Observations per student gradient step."""
    lr: float = 1e-3
    """Initial Adam learning rate of the student (cosine decay to 1% over the iterations)."""
    beta_iterations: int = 1000
    """Iterations over which the teacher's share of the driving falls linearly from 1 to 0."""
    student_hidden: tuple[int, ...] = (128, 128)
    """Student hidden layer widths."""
    chunk: int = 100
    """Iterations per jitted call."""
    seed: int = 0
    """Seed of the student's initialisation and of the flights."""

    def __post_init__(self) -> None:
        for name in ("iterations", "num_envs", "steps_per_iteration", "buffer_size", "batch_size", "chunk"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"distill.{name} must be an integer >= 1, got {getattr(self, name)!r}")
        if self.buffer_size % self.num_envs:
            raise ValueError(f"distill.buffer_size must be a multiple of distill.num_envs ({self.num_envs}), "
                             f"got {self.buffer_size!r}")
        if not self.lr > 0:
            raise ValueError(f"distill.lr must be > 0, got {self.lr!r}")
        if not (isinstance(self.beta_iterations, int) and self.beta_iterations >= 0):
            raise ValueError(f"distill.beta_iterations must be an integer >= 0, got {self.beta_iterations!r}")
        if not (self.student_hidden and all(isinstance(w, int) and w >= 1 for w in self.student_hidden)):
            raise ValueError(f"distill.student_hidden must be one or more positive widths, got {self.student_hidden!r}")


@struct.dataclass
class DistillState:
    """What one distillation chunk carries to the next: the student, its optimiser, the flights."""

    student: Any
    opt_state: Any
    env_state: Any
    obs: jax.Array
    """(buffer_size, 22) visited observations."""
    target: jax.Array
    """(buffer_size, 4) the teacher's actions there."""
    filled: jax.Array
    cursor: jax.Array
    key: jax.Array
    iterations: jax.Array
    teacher_state: Any = None
    """The teacher's memory of every vehicle."""


def _as_controller(teacher: Any) -> Any:
    """The teacher as a batch `Controller`: as it is if it has one's `init` and `step`; a
    memoryless `teacher(obs) -> action` of one vehicle vmapped (`evaluation.jax_controller`)."""
    if hasattr(teacher, "init") and hasattr(teacher, "step"):
        return teacher
    return jax_controller(lambda obs, key: jax.vmap(teacher)(obs))


def make_distiller(task: TrainConfig, config: DistillConfig, env: QuadrotorEnv,
                   teacher: Callable[[jax.Array], jax.Array], obs_mean: jax.Array,
                   obs_std: jax.Array) -> tuple[Any, Callable, Callable]:
    """(student actor module, init(key) -> DistillState, chunk(state) -> (state, metrics)), jitted.

    `teacher` is the rotor-1 teacher: a policy `teacher(obs) -> action` on the raw observation
    of one vehicle, or a `quadjax.rollout.evaluation.Controller` (`init(n)`, `step(memory, obs)` on
    batches) whose memory is carried per vehicle and reset with its episode."""
    student = sac.Actor(hidden=config.student_hidden, action_size=4, init_log_std=task.sac.init_log_std)
    train_env = wrap_for_training(env)
    # Adam with a cosine decay to 1% of lr over the run: the late steps fit the fine detail.
    optimizer = optax.adam(optax.cosine_decay_schedule(config.lr, config.iterations, alpha=0.01))
    n, cap = config.num_envs, config.buffer_size

    def act(params, obs):
        mean, _ = student.apply(params, (obs - obs_mean) / obs_std)
        return jnp.tanh(mean)

    controller = _as_controller(teacher)

    def teach(memory, obs, rotor):
        action, memory = controller.step(memory, jax.vmap(observation_to_rotor1)(obs, rotor))
        return jax.vmap(action_from_rotor1)(action, rotor), memory

    fresh = controller.init(n)

    def restart(memory, done):
        """Fresh memory for the vehicles whose episode just restarted."""
        return jax.tree.map(lambda new, old: jnp.where(done.reshape((-1,) + (1,) * (old.ndim - 1)) > 0.5, new, old),
                            fresh, memory)

    def init(key):
        k_net, k_env, k_loop = jax.random.split(key, 3)
        params = student.init(k_net, jnp.zeros((1, 22)))
        return DistillState(student=params, opt_state=optimizer.init(params),
                            env_state=train_env.reset(jax.random.split(k_env, n)),
                            obs=jnp.zeros((cap, 22), jnp.float32), target=jnp.zeros((cap, 4), jnp.float32),
                            filled=jnp.zeros((), jnp.int32), cursor=jnp.zeros((), jnp.int32), key=k_loop,
                            iterations=jnp.zeros((), jnp.int32), teacher_state=fresh)

    def one(state: DistillState, _):
        key, k_mix, k_batch = jax.random.split(state.key, 3)
        beta = jnp.clip(1.0 - state.iterations / max(config.beta_iterations, 1), 0.0, 1.0)

        def env_step(carry, k):
            env_state, memory, obs_buf, tgt_buf, cursor = carry
            obs = env_state.obs
            target, memory = teach(memory, obs, env_state.info["failed_rotor"])
            drive = jnp.where(jax.random.uniform(k, (n, 1)) < beta, target, act(state.student, obs))
            obs_buf = jax.lax.dynamic_update_slice(obs_buf, obs, (cursor, 0))
            tgt_buf = jax.lax.dynamic_update_slice(tgt_buf, target, (cursor, 0))
            env_state = train_env.step(env_state, drive)
            return (env_state, restart(memory, env_state.done), obs_buf, tgt_buf, (cursor + n) % cap), None

        carry = (state.env_state, state.teacher_state, state.obs, state.target, state.cursor)
        (env_state, memory, obs_buf, tgt_buf, cursor), _ = jax.lax.scan(
            env_step, carry, jax.random.split(k_mix, config.steps_per_iteration))
        filled = jnp.minimum(state.filled + n * config.steps_per_iteration, cap)
        idx = jax.random.randint(k_batch, (config.batch_size,), 0, filled)

        def loss_fn(params):
            return jnp.mean(jnp.sum((act(params, obs_buf[idx]) - tgt_buf[idx]) ** 2, axis=-1))

        loss, grads = jax.value_and_grad(loss_fn)(state.student)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.student)
        crashed = jnp.mean(env_state.info["crashed"])
        new = DistillState(student=optax.apply_updates(state.student, updates), opt_state=opt_state,
                           env_state=env_state, obs=obs_buf, target=tgt_buf, filled=filled, cursor=cursor, key=key,
                           iterations=state.iterations + 1, teacher_state=memory)
        return new, {"loss": loss, "beta": beta, "crash_rate": crashed}

    def chunk(state):
        state, metrics = jax.lax.scan(one, state, None, length=config.chunk)
        return state, jax.tree.map(jnp.mean, metrics)

    return student, jax.jit(init), jax.jit(chunk, donate_argnums=0)

