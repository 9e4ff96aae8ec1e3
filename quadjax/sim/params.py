"""Vehicle parameters of SPEC section 2, as one immutable pytree.

`QuadParams` holds every physical constant of the model. It is a
`flax.struct.dataclass`, so it can be passed through `jit`, stacked and
`vmap`ped (one parameter set per environment, for domain randomisation) and
replaced with `params.replace(mass=1.3)`. Only the substep count is static
(it fixes the shape of the integration loop).

Build one with `make_params("paper")` or `make_params("paper_strict", mass=1.3)`;
both validate the values and raise `ValueError` naming the bad field.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

__all__ = ["QuadParams", "PRESETS", "ROTORS", "check_rotor", "make_params", "validate_params"]


@struct.dataclass
class QuadParams:
    """Physical constants of the quadrotor (SI units, SPEC section 2).

    Frames: world NED, body FRD. Rotor i sits at body (x, y) given by SPEC
    section 3; `arm_x`/`arm_y` are the offsets dxm, dym.
    """

    mass: float = 1.2
    """Vehicle mass m (kg)."""
    gravity: float = 9.81
    """Gravitational acceleration g (m/s^2), along +z world (down)."""
    arm_x: float = 0.16
    """Rotor offset dxm along body x (m)."""
    arm_y: float = 0.16
    """Rotor offset dym along body y (m)."""
    motor_height: float = 0.05
    """Rotor height above the body centre (m); geometry only (rendering)."""
    inertia: Any = (0.0123, 0.0123, 0.0123)
    """Diagonal of the body inertia (Ixx, Iyy, Izz) (kg m^2)."""
    rotor_inertia: float = 2.7e-5
    """Rotor inertia I_r (kg m^2) for the gyroscopic term."""
    k_thrust: float = 1.076e-5
    """Thrust coefficient kT: T_i = kT w_i^2 (N/(rad/s)^2)."""
    k_torque: float = 1.632e-7
    """Reaction-torque coefficient kQ: Q_i = kQ w_i^2 (N m/(rad/s)^2)."""
    w_max: float = 900.0
    """Maximum rotor speed (rad/s); PWM 1 commands w_max."""
    w_min: float = 0.0
    """Minimum rotor speed used for thrust (rad/s)."""
    drag: float = 0.1
    """Quadratic translational drag Cd per world axis (N/(m/s)^2)."""
    k_yaw: float = 4.5e-4
    """Yaw drag torque coefficient: Mz gets -k_yaw r |r| (N m/(rad/s)^2)."""
    motor_tau: float = 0.015
    """Motor time constant tau_m (s) of the second-order response."""
    motor_zeta: float = 1.0
    """Motor damping ratio zeta_m (1 = critically damped)."""
    dt: float = 0.01
    """Control period (s); the command is held over each step."""
    num_substeps: int = struct.field(pytree_node=False, default=2)
    """RK4 substeps per control period (static). 2 meets SPEC section 3's
    tolerance (1 mm, 1e-3 in q after 1 s) with a 3x margin; 4 reaches float32
    rounding. Error table: benchmarks/RESULTS.md, test: tests/test_reference.py."""

    @property
    def w_hover(self) -> jnp.ndarray:
        """Rotor speed at which four rotors carry the weight (rad/s)."""
        return jnp.sqrt(self.mass * self.gravity / (4.0 * self.k_thrust))

    @property
    def u_hover(self) -> jnp.ndarray:
        """Hover PWM u_h = w_hover / w_max."""
        return self.w_hover / self.w_max


PRESETS: dict[str, dict[str, Any]] = {
    # The paper's table, plus the yaw drag of SPEC section 3 (default).
    "paper": {},
    # The table exactly as printed: no yaw drag, so a three-rotor hover spins
    # up without bound. For reproduction only.
    "paper_strict": {"k_yaw": 0.0},
}

_POSITIVE = (
    "mass", "gravity", "arm_x", "arm_y", "rotor_inertia", "k_thrust", "k_torque",
    "w_max", "motor_tau", "motor_zeta", "dt",
)
_NON_NEGATIVE = ("motor_height", "w_min", "drag", "k_yaw")


def _is_concrete(x: Any) -> bool:
    """False for JAX tracers (values inside jit/vmap cannot be checked)."""
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


ROTORS = (1, 2, 3, 4)
"""The rotor numbers of SPEC section 2 (the table of positions and spin directions)."""


def check_rotor(value: Any, name: str, *, or_else: tuple[Any, str] | None = None) -> None:
    """Raise ValueError("NAME must be 1..4, got VALUE") unless `value` is a SPEC rotor number;
    `or_else = (value, meaning)` also accepts that value (0 or None, say, for no failure)."""
    allowed = ROTORS if or_else is None else (*ROTORS, or_else[0])
    if not isinstance(value, (bool, np.bool_)) and value in allowed:  # True == 1, and is no rotor number
        return
    also = f" (or {or_else[0]!r}: {or_else[1]})" if or_else else ""
    raise ValueError(f"{name} must be 1..4{also}, got {value!r}")


def validate_params(params: QuadParams) -> QuadParams:
    """Check that every value is physically meaningful; return `params`.

    Raises `ValueError` naming the first bad field. Works on scalars and on
    stacked (batched) parameter objects; traced values are not checked.
    """
    def values(name: str):
        v = getattr(params, name)
        return None if not _is_concrete(v) else jnp.asarray(v, dtype=jnp.float32)

    for name in _POSITIVE:
        v = values(name)
        if v is not None and not bool(jnp.all(jnp.isfinite(v) & (v > 0))):
            raise ValueError(f"QuadParams.{name} must be finite and > 0, got {getattr(params, name)!r}")
    for name in _NON_NEGATIVE:
        v = values(name)
        if v is not None and not bool(jnp.all(jnp.isfinite(v) & (v >= 0))):
            raise ValueError(f"QuadParams.{name} must be finite and >= 0, got {getattr(params, name)!r}")
    inertia = None
    if _is_concrete(params.inertia):
        raw = params.inertia
        # A tuple of three leaves (scalars, or (N,) arrays in a stacked batch) -> (..., 3).
        if isinstance(raw, (tuple, list)) and len(raw) == 3:
            inertia = jnp.stack([jnp.asarray(x, jnp.float32) for x in raw], axis=-1)
        else:
            inertia = jnp.asarray(raw, jnp.float32)
        if inertia.shape[-1:] != (3,) or inertia.ndim > 2:
            raise ValueError(f"QuadParams.inertia must hold 3 values (Ixx, Iyy, Izz), got shape {inertia.shape}")
        if not bool(jnp.all(jnp.isfinite(inertia) & (inertia > 0))):
            raise ValueError(f"QuadParams.inertia must be finite and > 0, got {params.inertia!r}")
    w_min, w_max = values("w_min"), values("w_max")
    if w_min is not None and w_max is not None and not bool(jnp.all(w_min < w_max)):
        raise ValueError(f"QuadParams.w_min ({params.w_min}) must be below w_max ({params.w_max})")
    if not isinstance(params.num_substeps, int) or params.num_substeps < 1:
        raise ValueError(f"QuadParams.num_substeps must be an integer >= 1, got {params.num_substeps!r}")
    if w_max is not None and inertia is not None and inertia.ndim == 1:
        max_thrust = 4 * float(params.k_thrust) * float(params.w_max) ** 2
        if max_thrust <= float(params.mass) * float(params.gravity):
            raise ValueError(
                f"four rotors at w_max give {max_thrust:.2f} N, not more than the weight "
                f"{float(params.mass) * float(params.gravity):.2f} N: the vehicle cannot hover"
            )
    return params


def make_params(preset: str = "paper", **overrides: Any) -> QuadParams:
    """Parameters of a named SPEC preset, with optional field overrides.

    >>> make_params("paper").k_yaw
    0.00045
    >>> make_params("paper_strict").k_yaw
    0.0
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown parameter preset {preset!r}; choose one of {sorted(PRESETS)}")
    fields = {f.name for f in dataclasses.fields(QuadParams)}
    unknown = set(overrides) - fields
    if unknown:
        raise ValueError(f"unknown QuadParams field(s) {sorted(unknown)}; valid fields: {sorted(fields)}")
    values = {**PRESETS[preset], **overrides}
    if "inertia" in values:
        inertia = np.asarray(values["inertia"], dtype=float)
        if inertia.shape != (3,):
            raise ValueError(f"QuadParams.inertia must be the diagonal (Ixx, Iyy, Izz), got shape {inertia.shape}")
        values["inertia"] = tuple(float(x) for x in inertia)
    return validate_params(QuadParams(**values))
