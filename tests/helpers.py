"""Shared jitted helpers for the tests (importable as `helpers`; tests/ is on sys.path).

Every helper is jitted once at module level and called with few distinct shapes, so a
compile is paid once per (shape, dtype, num_substeps) for the whole session. Long
simulations are run as chained 100-step chunks of `simulate` (same compiled function).
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from quadjax.sim import dynamics

DATA = Path(__file__).parent / "data"
GOLDEN_DIR = DATA / "golden"
WALK_CASES = ("nominal_walk", "rotor1_walk_wind", "rotor2_walk", "rotor3_walk", "rotor4_walk_wind")
SPIN_CASE = "rotor1_birotor_spin"
GOLDEN_CASES = WALK_CASES + (SPIN_CASE,)
CHUNK = 100
"""Steps per `simulate` call: every dynamics test uses this one scan length."""


def load_golden(name: str) -> dict[str, np.ndarray]:
    with np.load(GOLDEN_DIR / f"{name}.npz", allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def alive_of(failed: int) -> np.ndarray:
    """Working-rotor mask from a SPEC rotor number (1..4) or -1/0 for none."""
    alive = np.ones(4)
    if 1 <= failed <= 4:
        alive[failed - 1] = 0.0
    return alive


def float_dtype():
    """The JAX default float dtype under the current x64 setting."""
    return jnp.result_type(float)


@jax.jit
def simulate(params, x0, u, wind, alive):
    """States (T+1, 21) from x0 under PWM commands u (T, 4) (w_cmd = u w_max), constant wind."""
    def body(x, ui):
        s = dynamics.rk4_step(params, dynamics.QuadState.from_vector(x), ui * params.w_max, wind, alive)
        x = s.to_vector()
        return x, x

    _, xs = jax.lax.scan(body, x0, u)
    return jnp.concatenate([x0[None], xs], axis=0)


def simulate_np(params, x0, u, wind, alive) -> np.ndarray:
    """`simulate` in the current default precision, as float64 NumPy, in CHUNK-step pieces."""
    dt = float_dtype()
    u = np.asarray(u)
    assert u.shape[0] % CHUNK == 0, u.shape
    x = jnp.asarray(x0, dt)
    wind, alive = jnp.asarray(wind, dt), jnp.asarray(alive, dt)
    out = [np.asarray(x, np.float64)[None]]
    for i in range(0, u.shape[0], CHUNK):
        xs = simulate(params, x, jnp.asarray(u[i:i + CHUNK], dt), wind, alive)
        out.append(np.asarray(xs[1:], np.float64))
        x = xs[-1]
    return np.concatenate(out, axis=0)


@jax.jit
def derivative(params, x, w_cmd, wind, alive):
    """`dynamics.state_derivative` on flat state vectors."""
    return dynamics.state_derivative(params, dynamics.QuadState.from_vector(x), w_cmd, wind, alive).to_vector()


def max_errors(xs: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """(max position error (m), max quaternion component error) over a trajectory."""
    pos = np.max(np.linalg.norm(xs[:, 0:3] - ref[:, 0:3], axis=-1))
    quat = np.max(np.abs(xs[:, 3:7] - ref[:, 3:7]))
    return float(pos), float(quat)
