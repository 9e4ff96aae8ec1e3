"""quadjax against the golden trajectories of an independent float64 implementation.

tests/data/golden (copied from shared/golden; README there): float64 RK4 with 20
substeps, so at `num_substeps=20` in float64 the whole state must agree to ~1e-9. In
float32 at the default substeps positions agree to ~1e-4 m over the 100-step cases;
the 1000-step spin case is compared by its settled yaw rate (19.92 rad/s). The env's
`observation` and `reward` functions are checked on the golden states.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import GOLDEN_CASES, SPIN_CASE, WALK_CASES, alive_of, simulate_np

from quadjax.sim import dynamics
from quadjax.sim.params import make_params
from quadjax.task.env import EnvConfig, observation, reward


def _simulate(case, params):
    return simulate_np(params, case["state"][0], case["u"][1:], case["wind"], alive_of(int(case["failed"])))


def test_golden_files_are_consistent(golden):
    assert set(golden) == set(GOLDEN_CASES)
    for name, case in golden.items():
        steps = 1000 if name == SPIN_CASE else 100
        assert case["state"].shape == (steps + 1, 21) and case["u"].shape == (steps + 1, 4)
        assert case["obs"].shape == (steps + 1, 22) and case["reward"].shape == (steps,)
        assert float(case["dt"]) == 0.01


@pytest.mark.parametrize("name", GOLDEN_CASES)
def test_float64_at_golden_substeps_matches_whole_state(name, golden, x64):
    case = golden[name]
    xs = _simulate(case, make_params(num_substeps=20))
    ref = case["state"]
    # Rotor accelerations reach ~1e5 rad/s^2: compare relative to each component's scale.
    scale = np.maximum(1.0, np.max(np.abs(ref), axis=0))
    err = np.max(np.abs(xs - ref) / scale, axis=0)
    assert np.all(err < 1e-9), f"worst component {int(np.argmax(err))}: {err.max():.2e}"


@pytest.mark.parametrize("name", WALK_CASES)
def test_float32_default_substeps_positions(name, golden):
    case = golden[name]
    xs = _simulate(case, make_params())
    pos = np.max(np.linalg.norm(xs[:, :3] - case["state"][:, :3], axis=-1))
    assert pos < 1e-4, f"{name}: {pos:.2e} m"
    quat = np.max(np.abs(xs[:, 3:7] - case["state"][:, 3:7]))
    assert quat < 1e-3, f"{name}: quaternion {quat:.2e}"


def test_float32_spin_case_yaw_rate(golden):
    case = golden[SPIN_CASE]
    xs = _simulate(case, make_params())
    r, r_ref = xs[:, 12], case["state"][:, 12]
    assert r_ref[-1] == pytest.approx(19.92, abs=0.005)
    assert r[-1] == pytest.approx(r_ref[-1], abs=2e-3)
    # The whole spin-up (motor transient and approach) follows the golden one.
    np.testing.assert_allclose(r, r_ref, atol=2e-2)
    # Failed rotor 1 stays exactly stopped; rotor 3 is commanded to 0 and spins down.
    assert np.all(xs[:, 13] == 0.0) and xs[-1, 15] < 1e-3


@jax.jit
def _obs_batch(states, u):
    quad = dynamics.QuadState.from_vector(states)
    return jax.vmap(observation)(quad, jnp.zeros_like(states[:, :3]), u)


_reward_batch = jax.jit(jax.vmap(lambda e, u, u_prev: reward(EnvConfig(), e, u, u_prev)))


@pytest.mark.parametrize("name", GOLDEN_CASES)
def test_observation_on_golden_states(name, golden):
    case = golden[name]
    obs = np.asarray(_obs_batch(jnp.asarray(case["state"], jnp.float32), jnp.asarray(case["u"], jnp.float32)))
    assert obs.dtype == np.float32 and obs.shape == case["obs"].shape
    scale = np.maximum(1.0, np.abs(case["obs"]))
    np.testing.assert_array_less(np.abs(obs - case["obs"]) / scale, 2e-6)


@pytest.mark.parametrize("name", GOLDEN_CASES)
def test_reward_on_golden_states(name, golden):
    case = golden[name]
    states, u = case["state"], case["u"]
    error = jnp.asarray(-states[1:, :3], jnp.float32)  # goal at the origin
    r = np.asarray(_reward_batch(error, jnp.asarray(u[1:], jnp.float32), jnp.asarray(u[:-1], jnp.float32)))
    np.testing.assert_allclose(r, case["reward"], rtol=1e-5, atol=1e-5)


def test_the_projects_copies_of_the_shared_contract_agree_with_it():
    """docs/SPEC.md and tests/data/golden are copies (a clone has no shared folder); where the
    shared folder sits beside the checkout, they must be the same files."""
    root = Path(__file__).resolve().parents[1]
    shared = root.parent / "shared"
    if not (shared / "SPEC.md").is_file():
        pytest.skip(f"no shared contract at {shared} to compare the copies with")
    assert (root / "docs" / "SPEC.md").read_bytes() == (shared / "SPEC.md").read_bytes(), \
        "docs/SPEC.md differs from the shared SPEC.md: copy the shared one over it"
    for path in sorted((shared / "golden").iterdir()):
        assert (root / "tests" / "data" / "golden" / path.name).read_bytes() == path.read_bytes(), path.name
