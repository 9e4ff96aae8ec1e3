"""MuJoCo (MJCF) model of the SPEC vehicle, for cross-checks and rendering.

The model mirrors SPEC sections 1 to 3 rigid-body part exactly:

- Frames. MuJoCo gravity is (0, 0, +g), so the MuJoCo world frame is NED and the
  body frame is FRD, with no conversion anywhere. Free-joint `qpos` is
  `[p (world), q (w, x, y, z), body to world]`, the quadjax convention;
  free-joint `qvel` is `[v (world), omega (body)]`, also the quadjax convention.
- Mass and inertia come from an explicit `<inertial>` (and `inertiafromgeom` is
  off), so the visual geoms never change them.
- Rotor i has a site `rotor{i}` at body (x, y) of SPEC section 3, `motor_height`
  above the body centre, i.e. at z = -motor_height in FRD. Its actuator `thrust{i}`
  is a site-transmission motor with gear (0, 0, -1, 0, 0, s_i kQ/kT): control T_i
  (N) pushes along -z_body and twists the body by s_i (kQ/kT) T_i = s_i Q_i about
  z_body, with the spin signs s = (-1, +1, -1, +1) of `quadjax.sim.dynamics.ROTOR_SPIN`.
  The control range is [0, kT w_max^2], the SPEC speed clip.
- Not modelled (no MuJoCo equivalent): rotor speed dynamics, translational drag Cd,
  yaw drag k_yaw and the rotor gyroscopic term I_r. Apply them through
  `data.xfrc_applied` if needed.
- Contacts are disabled (and every geom has contype = conaffinity = 0); the floor
  2 m below the start is a visual reference only.

For rendering, use the `chase` camera (it follows the vehicle): MuJoCo's free
camera assumes z up, and this world has z down. Rotor disks are coloured
1 red, 2 green, 3 blue, 4 yellow; the white nose marks +x_body (front).

`quadjax/assets/quadrotor.xml` (`ASSET_PATH`) is `model_xml()` of the `paper`
preset; regenerate it with `python -m quadjax mjcf` (`quadjax.cli.mjcf`, `write_asset`).
MuJoCo is imported inside the functions, so `import quadjax` stays light.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

from quadjax.sim.dynamics import ROTOR_SPIN
from quadjax.sim.params import QuadParams

if TYPE_CHECKING:
    import mujoco

__all__ = ["ASSET_PATH", "ROTOR_RGBA", "model_xml", "load_model", "write_asset"]

ASSET_PATH: Path = Path(__file__).parent.parent / "assets" / "quadrotor.xml"
"""The packaged MJCF file of the `paper` preset."""

ROTOR_RGBA: tuple[str, ...] = ("0.9 0.1 0.1 0.7", "0.1 0.8 0.1 0.7", "0.1 0.3 0.9 0.7", "0.95 0.85 0.1 0.7")
"""Rotor disk colours 1..4 (red, green, blue, yellow)."""

# Rotor body (x, y) signs of SPEC section 3 (as in quadjax.sim.dynamics.rotor_positions).
_ROTOR_XY_SIGN = ((1, -1), (1, 1), (-1, 1), (-1, -1))

# Visual sizes (m); they affect nothing but the picture.
_BODY_HALF = (0.06, 0.04, 0.02)
_ARM_RADIUS = 0.008
_MOTOR_RADIUS = 0.012
_ROTOR_RADIUS = 0.12
_ROTOR_HALF_THICKNESS = 0.003
_FLOOR_DEPTH = 2.0


def _num(x: float) -> str:
    """Shortest text that reads back as exactly the same float64."""
    return repr(float(x))


def _vec(*xs: float) -> str:
    return " ".join(_num(x) for x in xs)


def _scalar(params: QuadParams, name: str) -> float:
    """A scalar field of `params` as a Python float (batched parameters are refused)."""
    value = getattr(params, name)
    try:
        return float(value)
    except TypeError as err:
        raise ValueError(f"QuadParams.{name} must be a scalar to build one MuJoCo model, got {value!r}") from err


def _chase_camera_axes(offset: tuple[float, float, float]) -> str:
    """`xyaxes` of a camera at `offset` from the vehicle looking at it, image up = world up (-z)."""
    n = math.sqrt(sum(c * c for c in offset))
    z = [c / n for c in offset]  # camera +z points away from the target
    up = (0.0, 0.0, -1.0)
    d = sum(u * c for u, c in zip(up, z))
    y = [u - d * c for u, c in zip(up, z)]
    ny = math.sqrt(sum(c * c for c in y))
    y = [c / ny for c in y]
    x = [y[1] * z[2] - y[2] * z[1], y[2] * z[0] - y[0] * z[2], y[0] * z[1] - y[1] * z[0]]
    return " ".join(f"{c:.6f}" for c in x + y)


def model_xml(params: QuadParams | None = None, timestep: float | None = None) -> str:
    """MJCF text of the vehicle with the values of `params` (default: the `paper` preset).

    Uses mass, inertia, arm_x/arm_y, motor_height, kQ/kT, kT w_max^2 (control range)
    and gravity. `timestep` defaults to `params.dt / params.num_substeps`, the quadjax
    RK4 substep, so that one control period is `num_substeps` calls of `mj_step`.
    """
    if params is None:
        params = QuadParams()
    mass, g = _scalar(params, "mass"), _scalar(params, "gravity")
    dx, dy, h = _scalar(params, "arm_x"), _scalar(params, "arm_y"), _scalar(params, "motor_height")
    inertia = tuple(float(v) for v in params.inertia)
    if len(inertia) != 3:
        raise ValueError(f"QuadParams.inertia must hold 3 values (Ixx, Iyy, Izz), got {params.inertia!r}")
    torque_ratio = _scalar(params, "k_torque") / _scalar(params, "k_thrust")
    max_thrust = _scalar(params, "k_thrust") * _scalar(params, "w_max") ** 2
    if timestep is None:
        timestep = _scalar(params, "dt") / params.num_substeps
    if not timestep > 0:
        raise ValueError(f"timestep must be > 0, got {timestep!r}")

    cam_offset = (-1.5, 0.0, -0.8)  # behind and above the vehicle (NED)
    rotors, actuators = [], []
    for i, ((sx, sy), spin, rgba) in enumerate(zip(_ROTOR_XY_SIGN, ROTOR_SPIN, ROTOR_RGBA), start=1):
        x, y = sx * dx, sy * dy
        rotors.append(
            f'      <geom name="arm{i}" class="visual" type="capsule" fromto="0 0 0 {_vec(x, y, 0)}"'
            f' size="{_num(_ARM_RADIUS)}" material="frame"/>\n'
            f'      <geom name="motor{i}" class="visual" type="cylinder" fromto="{_vec(x, y, 0)} {_vec(x, y, -h)}"'
            f' size="{_num(_MOTOR_RADIUS)}" material="motor"/>\n'
            f'      <geom name="rotor{i}" class="visual" type="cylinder" pos="{_vec(x, y, -h)}"'
            f' size="{_vec(_ROTOR_RADIUS, _ROTOR_HALF_THICKNESS)}" rgba="{rgba}"/>\n'
            f'      <site name="rotor{i}" pos="{_vec(x, y, -h)}" size="0.005"/>\n'
        )
        actuators.append(
            f'    <motor name="thrust{i}" site="rotor{i}" gear="0 0 -1 0 0 {_num(spin * torque_ratio)}"'
            f' ctrllimited="true" ctrlrange="0 {_num(max_thrust)}"/>\n'
        )
    bx, by, bz = _BODY_HALF
    return f"""<!-- Generated by quadjax.report.mjcf.model_xml; see that module for the conventions.
     World NED (gravity +z), body FRD; rotor i at SPEC section 3 (x, y), motor_height above the centre. -->
<mujoco model="quadjax_quadrotor">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{_num(timestep)}" integrator="RK4" gravity="0 0 {_num(g)}" density="0" viscosity="0">
    <flag contact="disable"/>
  </option>
  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>
  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.3 0.35" rgb2="0.35 0.4 0.45"
             width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="20 20" reflectance="0.1"/>
    <material name="frame" rgba="0.15 0.15 0.15 1"/>
    <material name="motor" rgba="0.5 0.5 0.55 1"/>
  </asset>
  <worldbody>
    <light name="sun" directional="true" pos="0 0 -10" dir="0 0.3 1"/>
    <!-- visual floor {_num(_FLOOR_DEPTH)} m below the start; flipped so its face points up (-z) -->
    <geom name="floor" class="visual" type="plane" pos="0 0 {_num(_FLOOR_DEPTH)}" quat="0 1 0 0" size="20 20 0.1"
          material="grid"/>
    <body name="quadrotor" pos="0 0 0">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="{_num(mass)}" diaginertia="{_vec(*inertia)}"/>
      <camera name="chase" mode="trackcom" pos="{_vec(*cam_offset)}" xyaxes="{_chase_camera_axes(cam_offset)}"/>
      <geom name="hull" class="visual" type="box" size="{_vec(bx, by, bz)}" material="frame"/>
      <geom name="nose" class="visual" type="sphere" pos="{_vec(bx, 0, 0)}" size="0.012" rgba="1 1 1 1"/>
{"".join(rotors)}    </body>
  </worldbody>
  <actuator>
{"".join(actuators)}  </actuator>
</mujoco>
"""


def load_model(params: QuadParams | None = None, timestep: float | None = None) -> mujoco.MjModel:
    """Compile `model_xml(params, timestep)` into a `mujoco.MjModel`.

    With neither argument, loads the packaged `ASSET_PATH` (the `paper` preset).
    Actuator `thrust{i}` takes rotor i's thrust in N; `data.ctrl` order is rotors 1..4.
    """
    import mujoco  # lazy: see the module docstring

    if params is None and timestep is None:
        return mujoco.MjModel.from_xml_path(str(ASSET_PATH))
    return mujoco.MjModel.from_xml_string(model_xml(params, timestep))


def write_asset(path: str | Path = ASSET_PATH) -> Path:
    """Write `model_xml()` of the `paper` preset to `path` (default: the packaged asset).

    Written to a file rather than printed because importing `quadjax` (through Brax)
    may print to stdout.
    """
    path = Path(path)
    path.write_text(model_xml())
    return path

