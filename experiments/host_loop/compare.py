"""A NumPy policy flown by a Python loop over a jitted step (no host callback), against
`run_maneuver`'s compiled scan with a host callback: the recorded flights' bits, and the time of
each flight in a fresh process (its compiles included). See README.md.

    python experiments/host_loop/compare.py SEEDS SECONDS scan|loop
"""

import os
import sys
import time

os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")  # the test suite's level

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from quadjax.inference import Policy  # noqa: E402
from quadjax.rollout import engine  # noqa: E402
from quadjax.rollout.evaluation import _flight_steps, maneuver_metrics, run_maneuver  # noqa: E402
from quadjax.sim import trajectories  # noqa: E402
from quadjax.sim.params import make_params  # noqa: E402
from quadjax.task.env import EnvConfig, QuadrotorEnv  # noqa: E402


def loop_flight(policy, seeds: int, steps: int, params) -> engine.Rollout:
    """`rollout_program`'s flight for a NumPy policy, stepped from Python: the same reset, step,
    freeze and rows as `engine.fly`, one jitted call per control step."""
    config = EnvConfig(failed_rotors=(1,), trajectories=("hover",), wind_range=(0.0, 0.0), episode_length=steps)
    env = QuadrotorEnv(config, params)
    dt = env.params.dt

    def wind_of(state):
        t = state.pipeline_state.step.astype(jnp.float32) * dt
        return jax.vmap(trajectories.wind_velocity)(state.info["wind_level"], state.info["wind_direction"], t)

    @jax.jit
    def reset(key):
        k_reset, _ = jax.random.split(key)  # as rollout_program splits its key
        state = jax.vmap(env.reset)(jax.random.split(k_reset, seeds))
        return state, engine._row(state, wind_of(state) * 0.0, jnp.ones(seeds, jnp.float32))

    @jax.jit
    def step(state, active, action):
        wind = wind_of(state)
        new = jax.vmap(env.step)(state, action)
        keep = active > 0.5
        new = jax.tree.map(lambda a, b: jnp.where(keep.reshape(keep.shape + (1,) * (a.ndim - 1)), a, b), new, state)
        return new, active * (1.0 - new.done), engine._row(new, wind, active)

    state, row = reset(jax.random.PRNGKey(0))
    active, rows = jnp.ones(seeds, jnp.float32), [row]
    for _ in range(steps):
        state, active, row = step(state, active, policy(np.asarray(state.obs)).astype(np.float32))
        rows.append(row)
    rows = jax.tree.map(lambda *xs: np.stack(xs), *jax.device_get(rows))
    return engine.Rollout(time=jnp.arange(steps + 1) * dt, failed_rotor=state.info["failed_rotor"], **rows)


def main(seeds: int, seconds: float, mode: str) -> None:
    policy = Policy.load("policies/paper_hover.npz")
    params = make_params("paper")
    wall, cpu = time.perf_counter(), time.process_time()
    if mode == "scan":
        run = run_maneuver(policy, "hover", seeds, duration_s=seconds)
    else:
        run = loop_flight(policy, seeds, _flight_steps(seconds, float(params.dt)), params)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    m = maneuver_metrics(run, "hover")
    out = f"/tmp/host_loop_{mode}_{seeds}_{seconds:g}.npz"
    np.savez(out, **{k: np.asarray(getattr(run, k)) for k in ("position", "pwm", "reward")})
    print(f"{mode}: {wall:.1f} s wall, {cpu:.1f} s CPU; crashes {m['crashes']}, rmse mean {m['rmse_mean']!r}, "
          f"worst {m['rmse_worst']!r} -> {out}")


if __name__ == "__main__":
    main(int(sys.argv[1]), float(sys.argv[2]), sys.argv[3])
