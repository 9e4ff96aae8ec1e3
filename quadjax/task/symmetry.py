"""The vehicle's symmetries: a failure of rotor 2, 3 or 4 is a failure of rotor 1 seen
in a mirror or turned half-way round (SPEC section 3 layout, Ixx = Iyy, dxm = dym).

  rotor 3: a half turn about z (x, y -> -x, -y) swaps rotors 1<->3 and 2<->4; the diagonal
           pairs spin the same way, so the turned vehicle is the same vehicle;
  rotor 2: the mirror y -> -y swaps 1<->2 and 3<->4; a mirror reverses every spin, and
           neighbouring rotors spin opposite ways, so the mirrored vehicle is again the same;
  rotor 4: the mirror x -> -x swaps 1<->4 and 2<->3.

Each map acts on world and body vectors alike (position, goal error, velocity: M v;
attitude: R -> M R M; body rates, a pseudo-vector: det(M) M omega; rotors and PWMs:
permuted). Gravity, drag, the wind model (random directions), the domain randomisation
(inertia scaled on all axes together) and hover goals are unchanged, so a controller for
rotor 1, composed with these maps, flies any failed rotor exactly as well
(`tests/test_robust.py` checks the dynamics map onto each other).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from quadjax.sim import dynamics

__all__ = ["MIRRORS", "PERMUTATIONS", "observation_to_rotor1", "action_from_rotor1", "state_to_rotor1",
           "rotor1_policy_for_all"]

MIRRORS = {1: np.diag([1.0, 1.0, 1.0]), 2: np.diag([1.0, -1.0, 1.0]), 3: np.diag([-1.0, -1.0, 1.0]),
           4: np.diag([-1.0, 1.0, 1.0])}
"""Failed rotor k -> the diagonal map M (world and body) that makes it rotor 1."""
PERMUTATIONS = {1: (0, 1, 2, 3), 2: (1, 0, 3, 2), 3: (2, 3, 0, 1), 4: (3, 2, 1, 0)}
"""Failed rotor k -> rotor index map (an involution): rotor i of the mapped vehicle is rotor perm[i]."""

_DIAG = jnp.asarray(np.stack([np.diag(MIRRORS[k]) for k in (1, 2, 3, 4)]), jnp.float32)  # (4, 3)
_PERM = jnp.asarray([PERMUTATIONS[k] for k in (1, 2, 3, 4)], jnp.int32)  # (4, 4)


def _maps(failed_rotor: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(diagonal of M (3,), det(M), permutation (4,)) of one failed rotor (1..4), traceable."""
    k = jnp.clip(jnp.asarray(failed_rotor, jnp.int32) - 1, 0, 3)
    d = _DIAG[k]
    return d, d[0] * d[1] * d[2], _PERM[k]


def observation_to_rotor1(obs: jax.Array, failed_rotor: jax.Array) -> jax.Array:
    """The SPEC observation (22,) of a vehicle with `failed_rotor` failed, as the observation
    of the equivalent vehicle with rotor 1 failed."""
    d, det, perm = _maps(failed_rotor)
    rot = obs[3:12].reshape(3, 3) * d[:, None] * d[None, :]  # M R M for diagonal M
    return jnp.concatenate([obs[0:3] * d, rot.reshape(9), obs[12:15] * d, det * d * obs[15:18], obs[18:22][perm]])


def action_from_rotor1(action: jax.Array, failed_rotor: jax.Array) -> jax.Array:
    """A rotor-1 action (4,) for the mapped vehicle, as the action of the real one."""
    _, _, perm = _maps(failed_rotor)
    return action[perm]  # the permutations are involutions


def state_to_rotor1(state: dynamics.QuadState, failed_rotor: int) -> dynamics.QuadState:
    """The rigid-body and motor state mapped onto the rotor-1 vehicle (for tests and figures)."""
    d, det, perm = _maps(failed_rotor)
    q = state.quaternion
    axis = det * d * q[1:4]  # the rotation axis is a pseudo-vector
    return state.replace(position=state.position * d, quaternion=jnp.concatenate([q[:1], axis]),
                         velocity=state.velocity * d, body_rates=det * d * state.body_rates,
                         rotor_speed=state.rotor_speed[perm], rotor_accel=state.rotor_accel[perm])


def rotor1_policy_for_all(policy: Callable[[jax.Array], jax.Array],
                          failed_rotor_of: Callable[[jax.Array], jax.Array] | None = None
                          ) -> Callable[[jax.Array], jax.Array]:
    """A policy for any failed rotor from a policy `fn(obs) -> action` made for rotor 1
    (one vehicle, traceable). The failed rotor is read from the observation (the one PWM
    that is exactly 0) unless `failed_rotor_of(obs)` says otherwise."""
    def fn(obs: jax.Array) -> jax.Array:
        k = failed_rotor_of(obs) if failed_rotor_of is not None else jnp.argmin(jnp.abs(obs[18:22])) + 1
        return action_from_rotor1(policy(observation_to_rotor1(obs, k)), k)
    return fn
