"""The one closed-loop flight engine: `fly`, and the recorded batch flight `rollout` built on it.

`fly(env, controller, state, steps, record=..., window=...)` flies a batch of vehicles,
already reset to `state`, for `steps` control steps in one `lax.scan` of a vmapped
`env.step`, without automatic resets: each episode runs once, and after it ends (crash,
landing) its state is frozen and `active` is 0. It returns a `Flight`: the whole trajectory
of the vehicles named by `record` (the arrays `RECORD` lists, (T + 1, R, ...) with row 0 the
reset) and, given a metric `window`, the SPEC section 5 accumulators of every vehicle, summed
inside the scan (a 40 s flight of thousands of vehicles would not fit in memory as a full
record). `vehicle_metrics` turns those into the named per-vehicle figures `VEHICLE_METRICS`;
`record_metrics` computes the same figures from a full record. `fly` is traceable, not
jitted: callers jit it together with their reset. Everything that flies a controller for
evaluation, the suite, figures, videos and `python -m quadjax render` goes through `fly`
(`quadjax.rollout.evaluation.run_cases` and `run_maneuver`), and so does the trainer's
evaluation between chunks (`quadjax.agents.sac.trainer.make_evaluator`, also used by
refinement and distillation).

A `Controller` may keep memory between steps (`init(n)`, `step(memory, obs) -> (action,
memory)`); `numpy_controller` wraps a stateless NumPy policy (called once per step on the
whole batch through `jax.pure_callback`, by way of a `HostPolicy`, so that one compiled flight
serves every NumPy policy) and `jax_controller` a traceable `fn(obs, key)`.
`rollout(env, policy, key, num_envs, num_steps)` resets `num_envs` episodes and records all
of them (`Rollout`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from collections.abc import Callable, Iterator, Mapping
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from quadjax.sim import trajectories
from quadjax.task._brax import Env, State

__all__ = ["Rollout", "rollout", "rollout_program", "zero_policy", "fly", "Flight", "Controller", "numpy_controller",
           "NumpyController", "HostPolicy",
           "jax_controller", "RECORD", "VEHICLE_METRICS", "vehicle_metrics", "record_metrics", "window_rows"]

Policy = Callable[[jax.Array, jax.Array], jax.Array]
"""`policy(obs, key) -> action` on a batch: obs (N, 22) -> action (N, 4) in [-1, 1]."""
NumpyPolicy = Callable[[np.ndarray], np.ndarray]
"""A NumPy policy on a batch: obs (N, 22) -> action (N, 4)."""

RECORD = ("position", "goal", "velocity", "quaternion", "body_rates", "pwm", "rotor_speed", "wind", "reward",
          "active", "crashed")
"""The arrays a recorded flight holds per row (see `Rollout` for their meaning)."""

VEHICLE_METRICS = {
    "crashed": "the vehicle crashed (non-finite state or goal error above 3 m)",
    "rmse": "root mean square goal error (m) over the metric window (NaN: the flight ended before it)",
    "max_err": "largest goal error (m) over the metric window",
    "yaw_rate": "mean |yaw rate| (rad/s) over the metric window",
    "touchdown_speed": "vertical speed (m/s, NED: down > 0) at the last row of the episode",
    "touchdown_horizontal": "horizontal goal error (m) at the last row of the episode",
}
"""Per-vehicle figures of a flight, by name (`vehicle_metrics`, `record_metrics`); the SPEC section 5
summary of a case (`quadjax.rollout.evaluation.summarize_seeds`) is made of them."""


@struct.dataclass
class Rollout:
    """Recorded batch of episodes; arrays are (T + 1, N, ...) with row 0 the reset."""

    time: jax.Array
    """Time (s), (T + 1,)."""
    position: jax.Array
    """p, world NED (m)."""
    goal: jax.Array
    """p_goal (m)."""
    velocity: jax.Array
    """v, world NED (m/s)."""
    quaternion: jax.Array
    """q, scalar first."""
    body_rates: jax.Array
    """omega (rad/s); [..., 2] is the yaw rate r."""
    pwm: jax.Array
    """u of rotors 1..4 (the failed one stays 0)."""
    rotor_speed: jax.Array
    """w of rotors 1..4 (rad/s)."""
    wind: jax.Array
    """Wind velocity (m/s) during the step that ends at this row."""
    reward: jax.Array
    """Reward of the step that ends at this row (0 at row 0)."""
    active: jax.Array
    """1 while the episode runs; this row belongs to the episode if active."""
    crashed: jax.Array
    """1 from the step the episode crashed on."""
    failed_rotor: jax.Array
    """(N,) failed rotor 1..4, 0 for none."""

    @property
    def yaw_rate(self) -> jax.Array:
        """Body yaw rate r (rad/s), (T + 1, N)."""
        return self.body_rates[..., 2]

    @property
    def error(self) -> jax.Array:
        """Goal error norm |p_goal - p| (m), (T + 1, N)."""
        return jnp.linalg.norm(self.goal - self.position, axis=-1)


# -- Controllers -------------------------------------------------------------------------------


class Controller(Protocol):
    """A batch controller with memory: raw SPEC observations (N, 22) in, actions (N, 4) out.

    Both methods must be traceable by JAX (`step` runs inside the simulator's scan)."""

    def init(self, num: int) -> Any:
        """Memory of `num` vehicles before their first step (a pytree of (num, ...) arrays)."""

    def step(self, state: Any, obs: jax.Array) -> tuple[jax.Array, Any]:
        """Action for each vehicle, and the new memory."""


class HostPolicy:
    """The NumPy policy behind a compiled flight's host callback (`jax.pure_callback`).

    The callback calls this object, not a policy, so that one compiled flight serves every NumPy
    policy flown at its sizes: `with host.flying(policy): ...` puts `policy` in for the calls
    made inside the block (one flight at a time, under a lock). A compiled program with a host
    callback is never written to JAX's persistent compilation cache, so without this each
    evaluation of another policy (a scenario report of three policies, a benchmark's repeated
    hover checks) compiled the whole flight again."""

    def __init__(self, policy: NumpyPolicy | None = None):
        self._policy = policy
        self._lock = threading.RLock()
        self._error: Exception | None = None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if self._policy is None:
            raise RuntimeError("this compiled flight has no NumPy policy: call it inside `with host.flying(policy)`")
        obs = np.asarray(obs)
        try:
            actions = np.asarray(self._policy(obs), np.float32)
            if actions.shape != obs.shape[:-1] + (4,):
                raise ValueError(f"the NumPy policy gave actions of shape {actions.shape} for observations of shape "
                                 f"{obs.shape}; expected {obs.shape[:-1] + (4,)}")
        except Exception as err:
            self._error = err  # JAX hands it on wrapped: `flying` raises it as it was
            raise
        return actions

    @contextlib.contextmanager
    def flying(self, policy: NumpyPolicy) -> Iterator[None]:
        """The block's calls of the compiled flight run `policy`. An error the policy raised there
        comes out of the block as itself (from the error JAX wraps it in)."""
        with self._lock:
            previous, self._policy, self._error = self._policy, policy, None
            try:
                yield
            except Exception as err:  # JaxRuntimeError, or a ValueError once the program has run before
                if self._error is None or err is self._error:
                    raise
                raise self._error from err
            finally:
                self._policy, self._error = previous, None


def _host_actions(policy: NumpyPolicy | HostPolicy, obs: jax.Array) -> jax.Array:
    """The NumPy policy's actions for `obs` (N, 22), through a host callback to a `HostPolicy`."""
    host = policy if isinstance(policy, HostPolicy) else HostPolicy(policy)
    shape = jax.ShapeDtypeStruct(obs.shape[:-1] + (4,), jnp.float32)
    return jax.pure_callback(host, shape, obs, vmap_method="broadcast_all")


def _numpy_policy_fn(policy: NumpyPolicy | HostPolicy) -> Policy:
    """A NumPy policy as a traceable `fn(obs, key)` (the key is not used)."""
    return lambda obs, key: _host_actions(policy, obs)


@dataclasses.dataclass(frozen=True)
class _StatelessController:
    fn: Policy
    seed: int = 0

    def init(self, num: int) -> jax.Array:
        return jnp.zeros((num,), jnp.uint32)  # a step counter: fresh policy keys per step

    def step(self, state: jax.Array, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        key = jax.random.fold_in(jax.random.PRNGKey(self.seed), state[0])
        return self.fn(obs, key), state + 1


@dataclasses.dataclass(frozen=True)
class _KeyedPolicy:
    """A stateless `fn(obs, key)` given `keys[k]` on step k (the keys of `rollout`)."""

    fn: Policy
    keys: jax.Array

    def init(self, num: int) -> jax.Array:
        return jnp.zeros((num,), jnp.int32)

    def step(self, state: jax.Array, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        return self.fn(obs, self.keys[state[0]]), state + 1


@dataclasses.dataclass(frozen=True)
class NumpyController:
    """A stateless NumPy policy obs (N, 22) -> action (N, 4) as a `Controller`, called once per
    step on the whole batch through `jax.pure_callback`. `quadjax.rollout.evaluation.run_cases`
    flies every NumPy controller at the same sizes through one compiled program (`HostPolicy`)."""

    policy: NumpyPolicy

    def init(self, num: int) -> jax.Array:
        return jnp.zeros((num,), jnp.uint32)

    def step(self, state: jax.Array, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        return _host_actions(self.policy, obs), state + 1


def numpy_controller(policy: NumpyPolicy) -> NumpyController:
    """A stateless NumPy policy obs (N, 22) -> action (N, 4) as a `Controller`,
    called once per step on the whole batch through `jax.pure_callback`."""
    return NumpyController(policy)


def jax_controller(fn: Policy, seed: int = 0) -> Controller:
    """A traceable stateless policy `fn(obs, key) -> action` as a `Controller`."""
    return _StatelessController(fn, seed)


def zero_policy(obs: jax.Array, key: jax.Array) -> jax.Array:
    """Hold the PWMs (action 0): the open-loop baseline."""
    return jnp.zeros(obs.shape[:-1] + (4,), obs.dtype)


# -- The flight --------------------------------------------------------------------------------


@struct.dataclass
class Flight:
    """What `fly` returns."""

    record: dict[str, jax.Array] | None
    """The `RECORD` arrays of the recorded vehicles, (T + 1, R, ...) with row 0 the reset; None if none asked."""
    accumulators: dict[str, jax.Array] | None
    """Per-vehicle sums over the metric window, (N,) each (None without a window): `sq` (squared goal
    error), `count` (rows), `max` (largest error), `yaw` (|yaw rate|), `crashed`, and at the last row
    of the episode `vz` (vertical speed) and `horiz` (horizontal error). `vehicle_metrics` names them.
    `return` is the sum of the episode's rewards, over every step (not only the window)."""
    state: State
    """The vehicles' state after the flight (frozen at the end of each episode)."""


def _row(state: State, wind: jax.Array, active: jax.Array) -> dict[str, jax.Array]:
    quad = state.pipeline_state.quad
    return {
        "position": quad.position,
        "goal": state.info["goal"],
        "velocity": quad.velocity,
        "quaternion": quad.quaternion,
        "body_rates": quad.body_rates,
        "pwm": state.pipeline_state.pwm,
        "rotor_speed": quad.rotor_speed,
        "wind": wind,
        "reward": state.reward,
        "active": active,
        "crashed": state.info["crashed"],
    }


def fly(env: Env, controller: Controller, state: State, steps: int, *, record: Any = None,
        window: tuple[Any, Any] | None = None, window_error: str | None = None, freeze: bool = True) -> Flight:
    """Fly the batch `state` (N vehicles, already reset) for `steps` control steps under `controller`.

    `record`: the vehicles whose whole trajectory is kept: an index array (R,), `slice(None)`
    for all, None for none. `window`: (first, last) step index (inclusive; scalars or (N,)
    arrays) of the metric window; the accumulators are summed only with one. `window_error`:
    the `state.metrics` entry to take as the goal error (m) in the window's accumulators (the
    trainer's evaluation takes the env's own `distance`); None: |p_goal - p| from the state.
    `freeze=False` lets a vehicle fly on after its episode ended instead of holding its state (its
    figures still stop at the end; the trainer's evaluation flies so, which keeps its figures' bits).
    Traceable: call it inside `jax.jit`."""
    num = state.obs.shape[0]
    step = jax.vmap(env.step)
    dt = env.params.dt

    def wind_of(state: State) -> jax.Array:
        t = state.pipeline_state.step.astype(jnp.float32) * dt
        return jax.vmap(trajectories.wind_velocity)(state.info["wind_level"], state.info["wind_direction"], t)

    def keep_rows(row: dict) -> dict | None:
        if record is None:
            return None
        if isinstance(record, slice) and record == slice(None):
            return row
        return jax.tree.map(lambda a: a[record], row)

    active = jnp.ones(num, jnp.float32)
    row0 = keep_rows(_row(state, wind_of(state) * 0.0, active))
    acc = None
    if window is not None:
        zeros = jnp.zeros(num, jnp.float32)
        acc = {"sq": zeros, "count": zeros, "max": zeros, "yaw": zeros, "crashed": zeros, "vz": zeros,
               "horiz": zeros, "return": zeros}

    def body(carry, i):
        state, cstate, active, acc = carry
        action, cstate = controller.step(cstate, state.obs)
        wind = wind_of(state)
        new = step(state, action)
        keep = active > 0.5
        if freeze:
            new = jax.tree.map(lambda a, b: jnp.where(keep.reshape(keep.shape + (1,) * (a.ndim - 1)), a, b),
                               new, state)
        if acc is not None:
            acc = _accumulate(acc, new, active, i, window, window_error)
        row = keep_rows(_row(new, wind, active))
        active = active * (1.0 - new.done)
        return (new, cstate, active, acc), row

    carry = (state, controller.init(num), active, acc)
    (final, _, _, acc), rows = jax.lax.scan(body, carry, jnp.arange(1, steps + 1))
    full = None if row0 is None else jax.tree.map(lambda a, b: jnp.concatenate([a[None], b], axis=0), row0, rows)
    return Flight(record=full, accumulators=acc, state=final)


def _accumulate(acc: dict, new: State, active: jax.Array, i: jax.Array, window: tuple[Any, Any],
                error: str | None) -> dict:
    first, last = window
    keep = active > 0.5
    quad = new.pipeline_state.quad
    e = new.info["goal"] - quad.position
    err = jnp.linalg.norm(jnp.nan_to_num(e), axis=-1) if error is None else jnp.nan_to_num(new.metrics[error])
    win = keep & (i >= first) & (i <= last)
    crashed = jnp.maximum(acc["crashed"], jnp.where(keep, new.info["crashed"], 0.0))
    return {
        "sq": acc["sq"] + jnp.where(win, err * err, 0.0),
        "count": acc["count"] + win,
        "max": jnp.maximum(acc["max"], jnp.where(win, err, 0.0)),
        "yaw": acc["yaw"] + jnp.where(win, jnp.abs(jnp.nan_to_num(quad.body_rates[:, 2])), 0.0),
        "crashed": crashed,
        "vz": jnp.where(keep, quad.velocity[:, 2], acc["vz"]),
        "horiz": jnp.where(keep, jnp.linalg.norm(jnp.nan_to_num(e[:, :2]), axis=-1), acc["horiz"]),
        "return": acc["return"] + new.reward * active,
    }


def rollout(env: Env, policy: Policy, key: jax.Array, num_envs: int, num_steps: int) -> Rollout:
    """Run `num_envs` episodes of `num_steps` steps (or until each ends) under
    `policy` in one jitted scan (`fly`), recording everything `Rollout` lists."""
    return rollout_program(env, policy, num_envs, num_steps)(key)


def rollout_program(env: Env, policy: Policy, num_envs: int, num_steps: int) -> Callable[[jax.Array], Rollout]:
    """`rollout` as a function of its key alone: `rollout_program(...)(key)` is `rollout(..., key, ...)`,
    and every call runs the one jitted flight (a caller keeps it to fly other keys without a compile)."""

    @jax.jit
    def run(k_reset, k_policy):
        state = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))
        controller = _KeyedPolicy(policy, jax.random.split(k_policy, num_steps))
        flight = fly(env, controller, state, num_steps, record=slice(None))
        return flight.record, state.info["failed_rotor"]

    def flown(key: jax.Array) -> Rollout:
        rows, failed = run(*jax.random.split(key))
        time = jnp.arange(num_steps + 1) * env.params.dt
        return Rollout(time=time, failed_rotor=failed, **rows)
    return flown


# -- Metrics -----------------------------------------------------------------------------------


def window_rows(rows: np.ndarray, crashed: np.ndarray) -> np.ndarray:
    """Each vehicle's rows in the metric window, as the divisor of its means: NaN for a flight that
    ended before the window (t >= 5 s) without crashing, which has no metrics (never a perfect 0);
    at least 1 otherwise (a crash's rmse counts as inf in the summary anyway)."""
    return np.where((rows == 0) & ~crashed, np.nan, np.maximum(rows, 1))


def vehicle_metrics(acc: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The named per-vehicle figures (`VEHICLE_METRICS`) from `Flight.accumulators` (NumPy, (N,) each)."""
    crashed = np.asarray(acc["crashed"]) > 0.5
    count = window_rows(np.asarray(acc["count"]), crashed)
    return {
        "crashed": crashed,
        "rmse": np.sqrt(np.asarray(acc["sq"]) / count),
        "max_err": np.where(np.isnan(count), np.nan, np.asarray(acc["max"])),
        "yaw_rate": np.asarray(acc["yaw"]) / count,
        "touchdown_speed": np.asarray(acc["vz"]),
        "touchdown_horizontal": np.asarray(acc["horiz"]),
    }


def record_metrics(run: Rollout, first: int, last: int | None) -> dict[str, np.ndarray]:
    """The per-vehicle figures (`VEHICLE_METRICS`) of a full record, over the rows `first`..`last`
    (inclusive; None: to the end) that belong to the episode."""
    active = np.asarray(run.active) > 0.5
    err = np.asarray(run.error)
    crashed = np.asarray(run.crashed).max(axis=0) > 0.5
    crashed |= ~np.all(np.isfinite(np.asarray(run.position)), axis=(0, 2))
    rows = np.arange(err.shape[0])
    window = (rows >= first)[:, None] & active
    if last is not None:
        window &= (rows <= last)[:, None]
    n = window_rows(window.sum(axis=0), crashed)
    err0 = np.where(window, np.nan_to_num(err), 0.0)
    end = np.clip(active.sum(axis=0) - 1, 0, err.shape[0] - 1)  # last row of each episode
    idx = np.arange(err.shape[1])
    return {
        "crashed": crashed,
        "rmse": np.sqrt((err0**2).sum(axis=0) / n),
        "max_err": np.where(np.isnan(n), np.nan, err0.max(axis=0)),
        "yaw_rate": np.where(window, np.abs(np.nan_to_num(np.asarray(run.yaw_rate))), 0.0).sum(axis=0) / n,
        "touchdown_speed": np.asarray(run.velocity)[end, idx, 2],
        "touchdown_horizontal": np.linalg.norm((np.asarray(run.goal) - np.asarray(run.position))[end, idx, :2],
                                               axis=-1),
    }
