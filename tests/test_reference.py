"""quadjax RK4 against the independent SciPy DOP853 reference (SPEC section 3 accuracy).

After 1 s (100 steps) of the random PWM walk, for no failure and each rotor failed,
with and without wind, the default `num_substeps` must be within 1 mm in position and
1e-3 in the quaternion of DOP853 at rtol 1e-10, in float32 and in float64.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
import reference
from helpers import derivative, max_errors, simulate_np

from quadjax.sim.params import make_params

POS_TOL, QUAT_TOL = 1e-3, 1e-3
CASES = reference.accuracy_cases(steps=100)
IDS = [c["name"] for c in CASES]


@pytest.fixture(scope="module")
def dop853():
    """Reference trajectories, one per case (about 1 s of SciPy each, computed once)."""
    P = reference.paper_params()
    return {c["name"]: reference.integrate_ivp(c["x0"], c["u"], c["wind"], c["alive"], P) for c in CASES}


def _run(case):
    return simulate_np(make_params(), case["x0"], case["u"], case["wind"], case["alive"])


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_rk4_matches_dop853_float32(case, dop853):
    xs = _run(case)
    pos, quat = max_errors(xs, dop853[case["name"]])
    assert pos < POS_TOL and quat < QUAT_TOL, f"{case['name']}: position {pos:.2e} m, quaternion {quat:.2e}"


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_rk4_matches_dop853_float64(case, dop853, x64):
    xs = _run(case)
    pos, quat = max_errors(xs, dop853[case["name"]])
    assert pos < POS_TOL and quat < QUAT_TOL, f"{case['name']}: position {pos:.2e} m, quaternion {quat:.2e}"


def test_reference_cases_exercise_the_model(dop853):
    """The walk must actually move the vehicle (a frozen simulator would pass trivially)."""
    for case in CASES:
        ref = dop853[case["name"]]
        moved = np.linalg.norm(ref[-1, 0:3])
        assert moved > 0.01, f"{case['name']} barely moved ({moved:.3g} m)"
        if case["failed"] > 0:
            k = case["failed"] - 1
            assert np.all(case["u"][:, k] == 0.0) and np.all(ref[:, 13 + k] == 0.0)


def test_derivative_matches_reference_at_random_states(x64):
    """The right-hand side itself, at random states (incl. speeds above w_max), in float64."""
    rng = np.random.default_rng(7)
    P = reference.paper_params()
    params = make_params()
    for i in range(20):
        x = np.concatenate([
            rng.normal(size=3), rng.normal(size=4), rng.normal(size=3) * 3, rng.normal(size=3) * 4,
            rng.uniform(0.0, 1000.0, size=4), rng.normal(size=4) * 1e4])
        x[3:7] /= np.linalg.norm(x[3:7])
        alive = np.ones(4)
        if i % 5:
            alive[i % 5 - 1] = 0.0
            x[13 + i % 5 - 1] = 0.0
            x[17 + i % 5 - 1] = 0.0
        w_cmd, wind = rng.uniform(0, 900, size=4), rng.normal(size=3) * 3
        got = np.asarray(derivative(params, jnp.asarray(x), jnp.asarray(w_cmd), jnp.asarray(wind),
                                    jnp.asarray(alive)))
        want = reference.derivative(x, w_cmd, wind, alive, P)
        assert got.dtype == np.float64
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-9, err_msg=f"state {i}")

