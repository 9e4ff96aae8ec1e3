"""What the `robust` preset randomises: the vehicle parameters and the state at the failure.

`randomize_params(key, params)` is the one place that defines the domain
randomisation: each listed `QuadParams` field is multiplied by a factor drawn
uniformly from its range in `PARAM_SCALE_RANGES`. `param_corners()` lists the
corners of that box (every factor at its low or high end), which the robustness
scenarios evaluate. `UPSET_START` is the distribution of the state at the moment
of failure in the robust preset and the upset-recovery scenarios.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
from flax import struct

from quadjax.sim.params import QuadParams

__all__ = ["PARAM_SCALE_RANGES", "PARAM_TAGS", "randomize_params", "scale_params", "param_corners",
           "parse_vehicle_label", "StartDistribution", "SPEC_START", "UPSET_START"]

PARAM_SCALE_RANGES: dict[str, tuple[float, float]] = {
    "mass": (0.8, 1.2),
    "inertia": (0.8, 1.2),   # one factor for Ixx, Iyy and Izz together
    "k_thrust": (0.8, 1.2),
    "k_torque": (0.8, 1.2),
    "motor_tau": (0.7, 1.3),
    "k_yaw": (0.5, 2.0),
}
"""Scale-factor range of each randomised field (true value = nominal x factor)."""
PARAM_TAGS: dict[str, str] = {"mass": "mass", "inertia": "inertia", "k_thrust": "kT", "k_torque": "kQ",
                              "motor_tau": "tau", "k_yaw": "kyaw"}
"""The short name of each randomised field in vehicle labels (`mass0.8_kT1.2`, the evaluation's case labels)."""


def parse_vehicle_label(label: str) -> dict[str, float]:
    """Scale factors of a vehicle label, as the scenario report names its cases:
    "mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5" -> {"mass": 0.8, ...}; a factor the
    label leaves out is 1 (nominal), and a case's other parts (`hover_rotor1_`) are skipped.
    Each factor must lie in its `PARAM_SCALE_RANGES` range."""
    by_tag = {tag: name for name, tag in PARAM_TAGS.items()}
    scales = dict.fromkeys(PARAM_SCALE_RANGES, 1.0)
    named = False
    for part in label.split("_"):
        tag = part.rstrip("0123456789.")
        if tag not in by_tag or tag == part:
            continue
        name = by_tag[tag]
        try:
            value = float(part[len(tag):])
        except ValueError:
            raise ValueError(f"vehicle label {label!r}: {part!r} is not {tag} and a number") from None
        lo, hi = PARAM_SCALE_RANGES[name]
        if not lo - 1e-9 <= value <= hi + 1e-9:
            raise ValueError(f"vehicle label {label!r}: {tag} {value:g} is outside the randomisation range "
                             f"[{lo:g}, {hi:g}]")
        scales[name], named = value, True
    if not named:
        raise ValueError(f"vehicle label {label!r} names no factor; expected parts like "
                         + "_".join(f"{tag}{hi:g}" for tag, (_, hi) in zip(PARAM_TAGS.values(),
                                                                          PARAM_SCALE_RANGES.values(), strict=True)))
    return scales


def scale_params(params: QuadParams, scales: dict[str, jax.Array | float]) -> QuadParams:
    """`params` with the named fields multiplied by the given factors (inertia: all three axes)."""
    changes = {}
    for name, factor in scales.items():
        if name not in PARAM_SCALE_RANGES:
            raise ValueError(f"cannot scale QuadParams.{name}; scalable fields: {sorted(PARAM_SCALE_RANGES)}")
        if name == "inertia":
            changes[name] = tuple(i * factor for i in params.inertia)
        else:
            changes[name] = getattr(params, name) * factor  # Python floats stay exact Python floats
    return params.replace(**changes)


def randomize_params(key: jax.Array, params: QuadParams, corner_fraction: float | jax.Array = 0.0,
                     corner_high: dict[str, float] | None = None,
                     corner_spread: float | jax.Array = 0.0, focus: jax.typing.ArrayLike | None = None,
                     focus_fraction: float | jax.Array = 0.0) -> QuadParams:
    """One randomised vehicle (the robust preset's domain randomisation).

    Every factor is drawn independently and uniformly:
      mass, inertia (Ixx, Iyy, Izz scaled together), kT and kQ: U(0.8, 1.2);
      motor time constant tau_m: U(0.7, 1.3); yaw drag k_yaw: U(0.5, 2.0).
    With probability `corner_fraction` the vehicle is instead a corner of that box: each
    factor at its low or high end, independently (the vehicles the corners scenario flies,
    and the hardest to fly; 0, the default, never draws one). The high end's probability
    is 1/2, or `corner_high[name]` for the factors it names: to train more often on the
    corners a policy still fails. With `corner_spread` > 0 a corner vehicle's factors lie
    uniformly within that share of their range from the end drawn (0.25: mass in
    [1.1, 1.2] at the high end; up to 0.5, where the two ends' bands meet) instead of exactly
    at it: vehicles on the way to a corner a policy still crashes at, whose flights it can
    learn from.
    With probability `focus_fraction` the vehicle is instead one of the rows of `focus`
    ((K, 6) scale factors in `PARAM_SCALE_RANGES` order), each as likely: to train on named
    vehicles (`parse_vehicle_label`) as often as one likes, such as the corners a policy still
    fails, without drawing their neighbours too.
    Everything else (geometry, w_max, drag, dt) stays nominal. The hover PWM and
    speeds of the reset follow the drawn vehicle, as its own trim would."""
    high = {name: 0.5 for name in PARAM_SCALE_RANGES}
    for name, p in (corner_high or {}).items():
        if name not in high:
            raise ValueError(f"corner_high names {name!r}; randomised fields: {sorted(high)}")
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"corner_high[{name!r}] must be a probability in [0, 1], got {p!r}")
        high[name] = p
    keys = jax.random.split(key, len(PARAM_SCALE_RANGES))
    corner_key, *end_keys = jax.random.split(jax.random.fold_in(key, 1), len(PARAM_SCALE_RANGES) + 1)
    spread_keys = jax.random.split(jax.random.fold_in(key, 2), len(PARAM_SCALE_RANGES))
    at_corner = jax.random.uniform(corner_key) < corner_fraction
    scales = {}
    for (name, (lo, hi)), k_uniform, k_end, k_spread in zip(PARAM_SCALE_RANGES.items(), keys, end_keys, spread_keys,
                                                             strict=True):
        uniform = jax.random.uniform(k_uniform, (), minval=lo, maxval=hi)
        inward = corner_spread * (hi - lo) * jax.random.uniform(k_spread)  # 0 at the corner itself
        end = jnp.where(jax.random.bernoulli(k_end, high[name]), hi - inward, lo + inward)
        scales[name] = jnp.where(at_corner, end, uniform)
    if focus is not None:
        focus_key, row_key = jax.random.split(jax.random.fold_in(key, 3))
        focus = jnp.asarray(focus, jnp.float32)
        row = focus[jax.random.randint(row_key, (), 0, focus.shape[0])]
        at_focus = jax.random.uniform(focus_key) < focus_fraction
        scales = {name: jnp.where(at_focus, row[j], scales[name]) for j, name in enumerate(PARAM_SCALE_RANGES)}
    return scale_params(params, scales)


def param_corners() -> list[dict[str, float]]:
    """The 2^6 = 64 corners of the randomisation box, as scale dicts (low/high per field)."""
    names = list(PARAM_SCALE_RANGES)
    return [dict(zip(names, (PARAM_SCALE_RANGES[n][hi] for n, hi in zip(names, bits, strict=True)), strict=True))
            for bits in itertools.product((0, 1), repeat=len(names))]


@struct.dataclass
class StartDistribution:
    """The state at the moment of failure: hover at the origin, then tilted by
    U(tilt_min_deg, tilt_max_deg) about a uniformly random axis, with body rates and
    velocity uniform in [-max, max] per axis and each live rotor's PWM at u_h + U(-pwm_noise,
    pwm_noise) (its speed at the matching steady state). Fields may be traced arrays, so
    one batch can mix distributions."""

    tilt_min_deg: float = 1.25
    tilt_max_deg: float = 5.0
    body_rate_max: float = 0.25
    """rad/s per axis."""
    velocity_max: float = 0.125
    """m/s per axis."""
    pwm_noise: float = 0.0


SPEC_START = StartDistribution()
"""SPEC section 5's evaluation seeds."""
UPSET_START = StartDistribution(tilt_min_deg=0.0, tilt_max_deg=30.0, body_rate_max=2.0, velocity_max=1.0,
                                pwm_noise=0.05)
"""A failure in the middle of a nominal flight: up to 30 deg of tilt, 2 rad/s, 1 m/s, PWMs near hover."""
