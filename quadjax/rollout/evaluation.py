"""Run controllers on the SPEC section 5 maneuvers and compute their metrics.

`run_maneuver(policy, "hover", seeds=100)` simulates `seeds` perturbed starts
in one jitted scan (the simulator in JAX); a NumPy policy (for example
`quadjax.policy.runtime.Policy`, exactly as a user imports it) is called once per
step on the whole batch through `jax.pure_callback`. `maneuver_metrics`
turns the recorded `Rollout` into SPEC section 5 figures; `hover_check` is
the pass/fail test of the trainer.

`run_cases(controller, cases, seeds)` runs many `Case`s (a maneuver, a wind
level, scaled vehicle parameters) at once: every case and seed is one vehicle
of a single vmapped batch, the metrics are accumulated inside the scan (a 40 s
run of thousands of vehicles would not fit in memory as a full record) and the
whole trajectory is kept only for the first `record` seeds of each case (for
figures). Seed i starts from the same perturbation and wind direction in every
case and for every controller. Both fly through `quadjax.rollout.engine.fly`, which also
holds the `Controller` interface (`numpy_controller`, `jax_controller`, re-exported here) and
the per-vehicle figures by name (`VEHICLE_METRICS`). How a maneuver ends (land: at 20 s, with
touchdown figures) is read from `quadjax.sim.trajectories.MANEUVER_REGISTRY`.

`check_policy` tells whether a policy was made for a parameter preset; `EvalError` is the
error of a bad evaluation request (the suite, the scenarios and their command lines raise it).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import math
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from quadjax.rollout.engine import (
    Controller,
    HostPolicy,
    NumpyController,
    NumpyPolicy,
    Rollout,
    _numpy_policy_fn,
    fly,
    jax_controller,
    numpy_controller,
    record_metrics,
    rollout,
    rollout_program,
    vehicle_metrics,
)
from quadjax.sim.params import QuadParams, check_rotor, make_params
from quadjax.sim.randomization import PARAM_TAGS, SPEC_START, UPSET_START, scale_params
from quadjax.sim.trajectories import HOLD_TIME, MANEUVERS, ends_on_the_ground, maneuver_end_time
from quadjax.task.env import EnvConfig, QuadrotorEnv

if TYPE_CHECKING:
    from quadjax.policy.runtime import Policy

__all__ = ["run_maneuver", "maneuver_metrics", "hover_check", "HOVER_CHECK_RMSE", "Case", "Controller",
           "numpy_controller", "jax_controller", "run_cases", "CaseRun", "summarize_seeds", "LAND_END_TIME",
           "EvalError", "check_policy"]

HOVER_CHECK_RMSE = 0.1
"""Worst-seed hover rmse (m) a policy must reach, with no crash, to pass."""
LAND_END_TIME = maneuver_end_time("land")
"""Land: the rotors are cut and the run ends at t = 20 s (SPEC section 5; `MANEUVER_REGISTRY`)."""


def _check_maneuver(maneuver: str) -> None:
    if maneuver not in MANEUVERS:
        raise ValueError(f"unknown maneuver {maneuver!r}; choose one of {list(MANEUVERS)}")


def run_maneuver(policy: NumpyPolicy | Callable, maneuver: str = "hover", seeds: int = 100, *,
                 wind_level: float = 0.0, failed_rotor: int = 1, duration_s: float = 40.0, seed: int = 0,
                 params: QuadParams | None = None, jax_policy: bool = False) -> Rollout:
    """Simulate `seeds` runs of a SPEC maneuver (failure at t = 0, perturbed starts).

    `policy` maps raw observations (N, 22) to actions (N, 4); it is NumPy code
    unless `jax_policy` is true, in which case it must be traceable `fn(obs, key)`.
    `failed_rotor` 0: no rotor fails (a nominal flight). Metrics need `duration_s` > 5 s
    (their window starts there); shorter flights serve videos and plots."""
    _check_maneuver(maneuver)
    if _is_controller(policy):
        raise TypeError(f"run_maneuver flies a policy (observations -> actions); {type(policy).__name__} is a "
                        "Controller (init and step): fly it with run_cases(controller, [Case(maneuver)])")
    if not callable(policy):
        raise TypeError(f"policy must be callable (a quadjax.policy.runtime.Policy, say), got {type(policy).__name__}"
                        + (": load a file with Policy.load(path)" if isinstance(policy, (str, Path)) else ""))
    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
        raise ValueError(f"seeds must be an integer >= 1, got {seeds!r}")
    check_rotor(failed_rotor, "failed_rotor", or_else=(0, "no failure"))
    if not (math.isfinite(wind_level) and wind_level >= 0):
        raise ValueError(f"wind_level must be finite and >= 0 m/s, got {wind_level!r}")
    params = params or make_params("paper")
    steps = _flight_steps(duration_s, float(params.dt))
    config = EnvConfig(failed_rotors=(failed_rotor,) if failed_rotor else (), trajectories=(maneuver,),
                       wind_range=(wind_level, wind_level), episode_length=steps)
    if jax_policy:
        return rollout(QuadrotorEnv(config, params), policy, jax.random.PRNGKey(seed), seeds, steps)
    flown, host = _numpy_maneuver_flight(config, params, seeds, steps)
    with host.flying(policy):  # the flight ends inside the block: its callbacks run `policy`
        return jax.block_until_ready(flown(jax.random.PRNGKey(seed)))


def _flight_steps(duration_s: float, dt: float) -> int:
    """Control steps of a flight of `duration_s` seconds; a non-finite or sub-step duration is an error."""
    try:  # a number or a 0-d array; a string is no duration
        seconds = math.nan if isinstance(duration_s, (str, bytes)) else float(duration_s)
    except (TypeError, ValueError):
        seconds = math.nan
    if not (math.isfinite(seconds) and round(seconds / dt) >= 1):
        raise ValueError(f"duration_s must be finite and at least one control step ({dt:g} s), got {duration_s!r}")
    return int(round(seconds / dt))


@functools.lru_cache(maxsize=16)
def _numpy_maneuver_flight(config: EnvConfig, params: QuadParams, seeds: int,
                           steps: int) -> tuple[Callable[[jax.Array], Rollout], HostPolicy]:
    """The compiled flight of `run_maneuver` for NumPy policies, one per task and size: every
    policy flown there runs the same program (its `HostPolicy` calls the policy of the moment)."""
    host = HostPolicy()
    return rollout_program(QuadrotorEnv(config, params), _numpy_policy_fn(host), seeds, steps), host


def _window_bounds(maneuver: str, dt: float) -> tuple[int, int | None]:
    """First and last row index (inclusive; None: to the end) of the metric window: from HOLD_TIME to the
    maneuver's end (`quadjax.sim.trajectories.maneuver_end_time`) or the end of the flight."""
    first = int(round(HOLD_TIME / dt))
    end = maneuver_end_time(maneuver)
    return first, (int(round(end / dt)) if np.isfinite(end) else None)


def summarize_seeds(maneuver: str, per_seed: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """SPEC section 5 summary of the per-seed figures of one case (`quadjax.rollout.engine.VEHICLE_METRICS`,
    arrays of shape (seeds,)).

    rmse of a crashed seed counts as inf in rmse_mean/rmse_worst (the trainer's
    pass test), and max_err_mean/max_err_worst take its error up to the crash (0 if it
    crashed before the window); `*_flown` figures are over the seeds that did not crash
    (nan if all crashed). Touchdown figures (a maneuver that ends on the ground: land) are over the
    seeds that did not crash."""
    crashed = np.asarray(per_seed["crashed"], bool)
    rmse = np.where(crashed, np.inf, np.asarray(per_seed["rmse"], float))
    max_err = np.asarray(per_seed["max_err"], float)
    yaw = per_seed["yaw_rate"]
    ok = ~crashed

    def over_ok(x: np.ndarray, fn) -> float:
        return float(fn(x[ok])) if ok.any() else float("nan")

    out: dict[str, Any] = {
        "seeds": int(crashed.size),
        "crashes": int(crashed.sum()),
        "success_rate": float(ok.mean()) if crashed.size else float("nan"),
        "rmse_mean": float(np.mean(rmse)),
        "rmse_worst": float(np.max(rmse)),
        "rmse_mean_flown": over_ok(rmse, np.mean),
        "rmse_worst_flown": over_ok(rmse, np.max),
        "max_err_mean": float(np.mean(max_err)),
        "max_err_worst": float(np.max(max_err)),
        "max_err_mean_flown": over_ok(max_err, np.mean),
        "max_err_worst_flown": over_ok(max_err, np.max),
        "yaw_rate_mean": float(np.mean(yaw)),
    }
    if ends_on_the_ground(maneuver):
        speed = np.abs(np.asarray(per_seed["touchdown_speed"], float))
        horiz = np.asarray(per_seed["touchdown_horizontal"], float)
        out["touchdown_speed_mean"] = over_ok(speed, np.mean)
        out["touchdown_speed_worst"] = over_ok(speed, np.max)
        out["touchdown_horizontal_error_mean"] = over_ok(horiz, np.mean)
        out["touchdown_horizontal_error_worst"] = over_ok(horiz, np.max)
    return out


def maneuver_metrics(run: Rollout, maneuver: str = "hover", dt: float = 0.01) -> dict[str, float]:
    """SPEC section 5 metrics over the seeds of one recorded maneuver.

    rmse and max_err use the rows with t in [5, 40] s (land: [5, 20] s) that
    belong to the episode; a crashed seed has rmse inf (see `summarize_seeds`).
    Returns crashes, rmse mean/worst, max_err mean/worst, mean yaw rate, and for
    land the touchdown vertical speed and horizontal error (the last row of the
    episode: the step on which the rotors are cut). A flight that ends before t = 5 s has no
    rows in the window: its figures are NaN (a UserWarning says so). `maneuver` must be the one
    flown (the run does not record it)."""
    _check_maneuver(maneuver)
    if (end := float(run.time[-1])) < HOLD_TIME:
        warnings.warn(f"the flight ends at {end:g} s, before the metric window opens at {HOLD_TIME:g} s: "
                      "its rmse, max_err and yaw figures are NaN", UserWarning, stacklevel=2)
    return summarize_seeds(maneuver, record_metrics(run, *_window_bounds(maneuver, dt)))


def hover_check(policy: NumpyPolicy, seeds: int = 100, threshold: float = HOVER_CHECK_RMSE,
                duration_s: float = 40.0, seed: int = 0) -> dict:
    """The trainer's pass test: SPEC hover, 40 s, `seeds` perturbed starts, no
    crash and worst-seed rmse <= threshold. Returns the metrics and `passed`."""
    metrics = maneuver_metrics(run_maneuver(policy, "hover", seeds, duration_s=duration_s, seed=seed), "hover")
    metrics["threshold"] = threshold
    metrics["passed"] = bool(metrics["crashes"] == 0 and metrics["rmse_worst"] <= threshold)
    return metrics



# -- Policies and presets ----------------------------------------------------------------


class EvalError(ValueError):
    """A bad evaluation request: missing or mismatched policy, unknown maneuver, bad option."""


def check_policy(policy: Policy, preset: str, params: Any, action_scale: float = 0.15) -> None:
    """The policy must have been made for this preset and the SPEC action convention."""
    if policy.preset != preset:
        raise EvalError(f"the policy was trained for parameter preset {policy.preset!r}, not {preset!r} "
                        f"(pass --vehicle.preset {policy.preset} to evaluate it there)")
    for name, got, want in (("action_scale", policy.action_scale, action_scale),
                            ("w_max", policy.w_max, float(params.w_max)),
                            ("u_hover", policy.u_hover, float(params.u_hover))):
        if not np.isclose(got, want, rtol=1e-5):
            raise EvalError(f"the policy's {name} {got} does not match preset {preset!r} ({want})")

# -- Many cases at once ------------------------------------------------------------------


_SCALES = tuple((f"{field}_scale", field, tag) for field, tag in PARAM_TAGS.items())
"""(Case field, QuadParams field, label tag) of each parameter scale."""
STARTS = {"spec": SPEC_START, "upset": UPSET_START}
"""Start distributions a Case can name: SPEC section 5 seeds, or a failure mid-flight."""


@dataclasses.dataclass(frozen=True)
class Case:
    """One evaluation condition: a SPEC maneuver, a wind level, the failed rotor, the start
    distribution and scaled vehicle parameters.

    The scales multiply the controller-independent *true* vehicle; controllers
    keep whatever model they were designed with (the robustness sweep)."""

    maneuver: str = "hover"
    wind_level: float = 0.0
    """Wind level V (m/s) of SPEC section 5."""
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    """Multiplies all three principal inertias."""
    k_thrust_scale: float = 1.0
    k_torque_scale: float = 1.0
    motor_tau_scale: float = 1.0
    k_yaw_scale: float = 1.0
    failed_rotor: int | None = None
    """Rotor that fails at t = 0 (1..4; 0: none, a nominal flight); None: the one `run_cases` is given."""
    start: str = "spec"
    """State at the failure: "spec" (SPEC section 5 seeds) or "upset" (`randomization.UPSET_START`)."""

    def __post_init__(self) -> None:
        _check_maneuver(self.maneuver)
        if not (np.isfinite(self.wind_level) and self.wind_level >= 0):
            raise ValueError(f"Case.wind_level must be >= 0, got {self.wind_level}")
        for name, _, _ in _SCALES:
            if not getattr(self, name) > 0:
                raise ValueError(f"Case.{name} must be > 0, got {getattr(self, name)}")
        if self.failed_rotor is not None:
            check_rotor(self.failed_rotor, "Case.failed_rotor", or_else=(0, "no failure; or None: the run's"))
        if self.start not in STARTS:
            raise ValueError(f"Case.start must be one of {sorted(STARTS)}, got {self.start!r}")

    @property
    def label(self) -> str:
        """Short unique name, e.g. `hover`, `saddle_wind2`, `hover_mass0.8`, `circle_xy_rotor3_upset`,
        `hover_nofailure`."""
        parts = [self.maneuver]
        if self.wind_level:
            parts.append(f"wind{self.wind_level:g}")
        if self.failed_rotor is not None:
            parts.append(f"rotor{self.failed_rotor}" if self.failed_rotor else "nofailure")
        if self.start != "spec":
            parts.append(self.start)
        for name, _, tag in _SCALES:
            if getattr(self, name) != 1.0:
                parts.append(f"{tag}{getattr(self, name):g}")
        return "_".join(parts)

    def vehicle(self, params: QuadParams) -> QuadParams:
        """`params` with this case's scales applied."""
        return scale_params(params, {field: float(getattr(self, name)) for name, field, _ in _SCALES})


@dataclasses.dataclass
class CaseRun:
    """Result of `run_cases`."""

    cases: list[Case]
    metrics: list[dict[str, Any]]
    """SPEC section 5 summary of each case (`summarize_seeds`), in `cases` order."""
    per_seed: dict[str, np.ndarray]
    """Per-vehicle figures by name (`quadjax.rollout.engine.VEHICLE_METRICS`), (cases, seeds) each."""
    record: Rollout
    """Whole trajectories of the first `record` seeds of each case, (T + 1, cases * record, ...)."""
    record_per_case: int
    seconds: float
    """Wall time of the simulation (compile included)."""
    compile_seconds: float
    """Of which tracing and compiling the scan."""

    def recorded(self, case_index: int, seed_index: int = 0) -> Rollout:
        """The recorded trajectory of one case and seed, as a one-vehicle Rollout."""
        i = case_index * self.record_per_case + seed_index
        return jax.tree.map(lambda a: a[:, i:i + 1] if a.ndim > 1 else a, self.record).replace(
            failed_rotor=self.record.failed_rotor[i:i + 1])


def _stack_params(items: list[QuadParams]) -> QuadParams:
    return jax.tree.map(lambda *xs: jnp.asarray(np.stack([np.asarray(x, np.float32) for x in xs])), *items)


def _is_controller(obj: Any) -> bool:
    """Whether `obj` has the `Controller` methods (init, step), as BaselineController does."""
    return callable(getattr(obj, "init", None)) and callable(getattr(obj, "step", None))


def run_cases(controller: Controller | NumpyPolicy, cases: list[Case], seeds: int = 100, *, duration_s: float = 40.0,
              seed: int = 0, params: QuadParams | None = None, failed_rotor: int = 1,
              record: int = 1) -> CaseRun:
    """Run every case with `seeds` perturbed starts, all in one jitted, vmapped scan (`engine.fly`).

    SPEC section 5: failure of `failed_rotor` at t = 0, `duration_s` s (land ends at
    20 s), crash when the state is non-finite or the goal error exceeds 3 m. Returns
    the metrics of each case and the trajectories of its first `record` seeds. `controller` is a
    `Controller` (BaselineController, `jax_controller(fn)`) or a NumPy policy obs (N, 22) ->
    actions (N, 4), such as a loaded Policy, which flies through `numpy_controller`."""
    if not cases:
        raise ValueError("run_cases needs at least one Case")
    bad = [c for c in cases if not isinstance(c, Case)]
    if bad:
        raise TypeError(f"cases must be Case objects (Case('hover'), Case('saddle', wind_level=2.0)), got {bad[0]!r}")
    if not _is_controller(controller):
        if not callable(controller):
            raise TypeError(f"controller must be a Controller or a NumPy policy, got {type(controller).__name__}")
        controller = numpy_controller(controller)
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    check_rotor(failed_rotor, "failed_rotor", or_else=(0, "no failure"))
    t_start = time.perf_counter()
    base = params or make_params("paper")
    dt = float(base.dt)
    steps = _flight_steps(duration_s, dt)
    record = max(0, min(record, seeds))
    n_cases = len(cases)
    config = EnvConfig(failed_rotors=(failed_rotor,) if failed_rotor else (), trajectories=("hover",),
                       episode_length=steps)

    case_of = np.repeat(np.arange(n_cases), seeds)
    vehicles = _stack_params([c.vehicle(base) for c in cases])
    vehicles = jax.tree.map(lambda a: a[case_of], vehicles)
    kinds = jnp.asarray([MANEUVERS.index(c.maneuver) for c in cases], jnp.int32)[case_of]
    winds = jnp.asarray([c.wind_level for c in cases], jnp.float32)[case_of]
    first = int(round(HOLD_TIME / dt))
    last_row = jnp.asarray([_window_bounds(c.maneuver, dt)[1] or steps for c in cases], jnp.int32)[case_of]
    seed_keys = jax.random.split(jax.random.PRNGKey(seed), seeds)
    keys = seed_keys[np.tile(np.arange(seeds), n_cases)]
    rec_idx = jnp.asarray((np.arange(n_cases)[:, None] * seeds + np.arange(record)[None]).ravel(), jnp.int32)

    rotors = jnp.asarray([failed_rotor if c.failed_rotor is None else c.failed_rotor for c in cases],
                         jnp.int32)[case_of]
    starts = jax.tree.map(lambda *xs: jnp.asarray(np.asarray(xs, np.float32))[case_of],
                          *(STARTS[c.start] for c in cases))

    args = (keys, vehicles, kinds, winds, last_row, rotors, starts)
    t_compile = time.perf_counter()
    if isinstance(controller, NumpyController):  # one program for every NumPy policy at these sizes
        compiled, host = _numpy_cases_flight(config, base, steps, first, rec_idx, args)
        flying = host.flying(controller.policy)
    else:
        env = QuadrotorEnv(config, base, randomize_params=_case_params)
        compiled = _cases_flight(env, controller, steps, first, rec_idx).lower(*args).compile()
        flying = contextlib.nullcontext()
    compile_seconds = time.perf_counter() - t_compile
    with flying:
        acc, rows, failed = jax.device_get(compiled(*args))
    per_seed = {name: value.reshape(n_cases, seeds) for name, value in vehicle_metrics(acc).items()}
    metrics = []
    for c, case in enumerate(cases):
        m = summarize_seeds(case.maneuver, {name: value[c] for name, value in per_seed.items()})
        metrics.append({"case": case.label, **dataclasses.asdict(case), **m})
    rec = Rollout(time=np.arange(steps + 1) * dt, failed_rotor=np.asarray(failed), **rows)
    return CaseRun(cases=list(cases), metrics=metrics, per_seed=per_seed, record=rec, record_per_case=record,
                   seconds=time.perf_counter() - t_start, compile_seconds=compile_seconds)


def _cases_flight(env: QuadrotorEnv, controller: Controller, steps: int, first: int, rec_idx: jax.Array) -> Callable:
    """`run_cases`' jitted flight: reset each vehicle to its case, fly, and keep the metric
    accumulators and the recorded vehicles' rows (`rec_idx`). `env` steps each vehicle with its
    own parameters (`info["params"]`, from `reset_to`)."""
    def reset_one(key, vehicle, kind, wind, rotor, start):
        return env.reset_to(key, params=vehicle, failed_rotor=rotor, trajectory_kind=kind, wind_level=wind,
                            start=start)

    @jax.jit
    def run(keys, vehicles, kinds, winds, last_row, rotors, starts):
        state = jax.vmap(reset_one)(keys, vehicles, kinds, winds, rotors, starts)
        flight = fly(env, controller, state, steps, record=rec_idx, window=(first, last_row))
        return flight.accumulators, flight.record, state.info["failed_rotor"][rec_idx]
    return run


_NUMPY_CASES_FLIGHTS: collections.OrderedDict = collections.OrderedDict()
"""`_numpy_cases_flight`'s compiled programs, least recently used first (at most 16 kept)."""


def _numpy_cases_flight(config: EnvConfig, base: QuadParams, steps: int, first: int, rec_idx: jax.Array,
                        args: tuple) -> tuple[Any, HostPolicy]:
    """`_cases_flight` compiled for NumPy policies, once per task, length, recorded rows and
    argument shapes: every NumPy policy flown there runs this program (its `HostPolicy`)."""
    key = (config, base, steps, first, tuple(np.asarray(rec_idx).tolist()),
           tuple((x.shape, x.dtype) for x in jax.tree.leaves(args)))
    if key not in _NUMPY_CASES_FLIGHTS:
        host = HostPolicy()
        env = QuadrotorEnv(config, base, randomize_params=_case_params)
        run = _cases_flight(env, NumpyController(host), steps, first, rec_idx)
        _NUMPY_CASES_FLIGHTS[key] = (run.lower(*args).compile(), host)
        while len(_NUMPY_CASES_FLIGHTS) > 16:
            _NUMPY_CASES_FLIGHTS.popitem(last=False)
    _NUMPY_CASES_FLIGHTS.move_to_end(key)
    return _NUMPY_CASES_FLIGHTS[key]


def _case_params(key: jax.Array, params: QuadParams) -> QuadParams:
    """`run_cases`' env draws no parameters: each vehicle's come with its case (`reset_to`)."""
    return params
