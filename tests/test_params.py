"""Parameter presets, derived hover values, validation and pytree behaviour (SPEC section 2)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import CHUNK, simulate

from quadjax.sim import dynamics
from quadjax.sim.params import PRESETS, ROTORS, QuadParams, check_rotor, make_params, validate_params

SPEC_TABLE = dict(mass=1.2, gravity=9.81, arm_x=0.16, arm_y=0.16, motor_height=0.05,
                  inertia=(0.0123, 0.0123, 0.0123), rotor_inertia=2.7e-5, k_thrust=1.076e-5,
                  k_torque=1.632e-7, w_max=900.0, w_min=0.0, drag=0.1, k_yaw=4.5e-4,
                  motor_tau=0.015, motor_zeta=1.0, dt=0.01)


def test_paper_preset_is_the_spec_table():
    p = make_params("paper")
    for name, value in SPEC_TABLE.items():
        assert getattr(p, name) == pytest.approx(value, rel=1e-12), name
    assert make_params() == p, "paper is the default preset"
    assert QuadParams() == p, "QuadParams defaults are the paper preset"


def test_paper_strict_only_drops_yaw_drag():
    strict, paper = make_params("paper_strict"), make_params("paper")
    assert strict.k_yaw == 0.0
    assert strict.replace(k_yaw=paper.k_yaw) == paper
    assert {"paper", "paper_strict"} <= set(PRESETS)


def test_overrides_apply_on_top_of_the_preset():
    p = make_params("paper_strict", mass=1.3, num_substeps=4)
    assert (p.mass, p.k_yaw, p.num_substeps) == (1.3, 0.0, 4)


def test_derived_hover():
    p = make_params()
    assert float(p.w_hover) == pytest.approx(522.98, abs=0.005)
    assert float(p.u_hover) == pytest.approx(0.5811, abs=5e-5)
    assert float(p.w_hover) == pytest.approx(math.sqrt(1.2 * 9.81 / (4 * 1.076e-5)), rel=1e-6)
    # Max thrust of the table: kT w_max^2 = 8.72 N per rotor.
    assert p.k_thrust * p.w_max**2 == pytest.approx(8.72, abs=0.005)
    # Hover depends on the mass of this parameter object, not on a module constant.
    assert float(p.replace(mass=2.4).w_hover) == pytest.approx(float(p.w_hover) * math.sqrt(2), rel=1e-6)


@pytest.mark.parametrize("call, field", [
    (lambda: make_params("paper_loose"), "paper_loose"),
    (lambda: make_params(masss=1.0), "masss"),
    (lambda: make_params(mass=-1.0), "mass"),
    (lambda: make_params(mass=0.0), "mass"),
    (lambda: make_params(mass=float("nan")), "mass"),
    (lambda: make_params(w_max=0.0), "w_max"),
    (lambda: make_params(w_max=-900.0), "w_max"),
    (lambda: make_params(inertia=(0.0123, 0.0123)), "inertia"),
    (lambda: make_params(inertia=(0.0123, 0.0123, 0.0123, 0.0123)), "inertia"),
    (lambda: make_params(inertia=(0.0123, -0.0123, 0.0123)), "inertia"),
    (lambda: make_params(inertia=np.diag([0.0123, 0.0123, 0.0123])), "inertia"),  # a 3x3 matrix
    (lambda: make_params(inertia=0.0123), "inertia"),  # a scalar
    (lambda: validate_params(QuadParams(inertia=jnp.ones(2) * 0.0123)), "inertia"),
    (lambda: make_params(drag=-0.1), "drag"),
    (lambda: make_params(num_substeps=0), "num_substeps"),
], ids=["preset", "unknown-field", "mass<0", "mass=0", "mass-nan", "w_max=0", "w_max<0", "inertia-2",
        "inertia-4", "inertia<0", "inertia-3x3", "inertia-scalar", "inertia-validate", "drag<0", "substeps=0"])
def test_invalid_values_raise_value_error_naming_the_field(call, field):
    with pytest.raises(ValueError, match=field):
        call()


def test_params_pass_through_jit_as_a_pytree():
    p = make_params()
    leaves = jax.tree_util.tree_leaves(p)
    assert len(leaves) == 18, "every float field (inertia as 3) is a leaf; num_substeps is static"
    hover = jax.jit(lambda q: q.w_hover)(p)
    assert float(hover) == pytest.approx(float(p.w_hover), rel=1e-6)
    # A traced mass flows into the derived values.
    w = jax.jit(lambda m: p.replace(mass=m).w_hover)(2.4)
    assert float(w) == pytest.approx(float(p.w_hover) * math.sqrt(2), rel=1e-6)


def test_num_substeps_is_static():
    p = make_params(num_substeps=4)
    assert jax.tree_util.tree_structure(p) != jax.tree_util.tree_structure(make_params())
    assert jax.jit(lambda q: q.dt / q.num_substeps)(p) == pytest.approx(0.0025)


def test_replace_returns_a_new_object():
    p = make_params()
    q = p.replace(mass=1.3)
    assert (q.mass, p.mass) == (1.3, 1.2)
    assert q.num_substeps == p.num_substeps and q.k_yaw == p.k_yaw


def _stack(params_list):
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, jnp.float32) for x in xs]), *params_list)


def test_vmap_over_stacked_params_gives_each_env_its_own_mass():
    masses = (1.0, 1.2, 1.5)
    plist = [make_params(mass=m) for m in masses]
    stacked = _stack(plist)
    assert stacked.mass.shape == (3,)
    base = make_params()
    x0 = dynamics.hover_state(base).to_vector()  # every vehicle starts at the 1.2 kg hover
    u = jnp.full((CHUNK, 4), float(base.u_hover), jnp.float32)
    wind, alive = jnp.zeros(3), jnp.ones(4)
    batch = jax.vmap(simulate, in_axes=(0, None, None, None, None))(stacked, x0, u, wind, alive)
    z = np.asarray(batch[:, -1, 2])
    assert z[0] < -0.1 and abs(z[1]) < 1e-3 and z[2] > 0.1, f"lighter climbs, nominal hovers, heavier sinks: {z}"
    for i, p in enumerate(plist):
        single = simulate(p, x0, u, wind, alive)
        np.testing.assert_allclose(np.asarray(batch[i]), np.asarray(single), rtol=1e-5, atol=1e-5)


def test_validate_params_accepts_a_stacked_batch():
    """The docstring of validate_params promises it works on stacked parameter objects."""
    for n in (2, 3, 5):
        stacked = _stack([make_params(mass=1.0 + 0.1 * i) for i in range(n)])
        assert validate_params(stacked) is stacked
    bad = _stack([make_params(), make_params().replace(mass=-1.0)])
    with pytest.raises(ValueError, match="mass"):
        validate_params(bad)


def test_check_rotor_takes_the_spec_rotor_numbers_and_names_what_else_it_takes():
    for rotor in ROTORS:
        check_rotor(rotor, "failed_rotor")
    check_rotor(np.int64(3), "failed_rotor")
    for bad in (0, 5, -1, True, np.bool_(True), None, "1", 2.5):
        with pytest.raises(ValueError, match=r"^failed_rotor must be 1\.\.4, got "):
            check_rotor(bad, "failed_rotor")
    check_rotor(0, "--failed-rotor", or_else=(0, "no failure"))
    with pytest.raises(ValueError, match=r"^--failed-rotor must be 1\.\.4 \(or 0: no failure\), got 7$"):
        check_rotor(7, "--failed-rotor", or_else=(0, "no failure"))
    for false in (False, np.False_):  # False == 0, and is no rotor number either
        with pytest.raises(ValueError, match=r"got (np\.)?False"):
            check_rotor(false, "x", or_else=(0, "no failure"))
    check_rotor(None, "Case.failed_rotor", or_else=(None, "the run's"))
    with pytest.raises(ValueError, match=r"got 0"):
        check_rotor(0, "Case.failed_rotor", or_else=(None, "the run's"))
    assert tuple(ROTORS) == (1, 2, 3, 4)
