"""MuJoCo videos of recorded flights: `render_rollout`, `write_video`, `simulate`.

`simulate` flies one SPEC section 5 flight to render; `render_frames` / `render_rollout` play
a recorded flight (a `quadjax.rollout.engine.Rollout` or the records of
`quadjax.report.suite.run_suite`) back in MuJoCo and `write_video` encodes the frames. The
command line is `python -m quadjax render` (`quadjax.cli.render`), the evaluation's videos
`python -m quadjax.eval --video`.

The vehicle is the package's MJCF model (`quadjax.report.mjcf`, `quadjax/assets/quadrotor.xml`),
played back *kinematically*: for every frame the free joint's `qpos` is set to the
recorded position p and quaternion q (world NED, scalar first: the MuJoCo convention, no
conversion) and `mj_forward` places the geoms. Nothing is simulated by MuJoCo, so the
video shows exactly the quadjax trajectory, whatever MuJoCo lacks (motor dynamics, drag,
yaw drag). The goal path is drawn as an orange line, the current goal as an orange ball,
the last seconds of the vehicle's path as a cyan trail; the failed rotor's disk is dark
and the others keep the model's colours (1 red, 2 green, 3 blue, 4 yellow), the white
nose marks the front. At 10 frames per second the 20 rad/s spin of a three-rotor flight
is aliased: the vehicle seems to turn slowly or to jump between frames.

Cameras: `overview` (default), a fixed camera placed from the extent of the goal path
and the flight so that both fit in the picture, image up = altitude up; `chase`, the
model's camera that follows the vehicle.

Offscreen OpenGL: the backend is `MUJOCO_GL` if set, else EGL on Linux (headless
machines, also without a GPU through Mesa) and GLFW elsewhere. When no context can be
made, `RenderUnavailable` says so and what to install; `python -m quadjax.eval --video`
then prints that message and finishes the rest of the evaluation.

GIFs are written with Pillow (one palette for the whole clip, only the changed part of
each frame stored, so a fixed camera keeps them small); MP4 needs an `ffmpeg` binary:
the one of the `imageio-ffmpeg` package if installed, else `ffmpeg` on PATH.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from quadjax.baseline import BaselineConfig, BaselineController
from quadjax.report.mjcf import _chase_camera_axes, model_xml
from quadjax.rollout.engine import Rollout
from quadjax.rollout.evaluation import Case, numpy_controller, run_cases
from quadjax.sim.params import ROTORS, make_params

# MuJoCo, Pillow and imageio-ffmpeg are imported inside the functions that use them: MuJoCo reads
# MUJOCO_GL when it is first imported and fails on a bad value (`_import_mujoco` turns that into
# RenderUnavailable), Pillow is needed for GIFs only and imageio-ffmpeg is optional (MP4).

__all__ = ["RenderUnavailable", "VideoConfig", "render_frames", "render_rollout", "write_video", "simulate",
           "gl_backend"]

GOAL_RGBA = (1.0, 0.55, 0.0, 0.9)
"""Goal path and current goal: orange."""
TRAIL_RGBA = (0.1, 0.85, 1.0, 0.9)
"""The vehicle's recent path: cyan."""
FAILED_ROTOR_RGBA = (0.15, 0.15, 0.15, 0.6)
"""Disk of the failed rotor: dark."""


class RenderUnavailable(RuntimeError):
    """No offscreen OpenGL context could be created (no EGL/OSMesa/display), or MuJoCo cannot render."""


@dataclasses.dataclass(frozen=True)
class VideoConfig:
    """What a video shows and how it is encoded."""

    width: int = 320
    """Pixels (at most 1280, the model's offscreen buffer)."""
    height: int = 240
    """Pixels (at most 720)."""
    fps: float = 10.0
    """Frames per second of flight time; the video plays in real time."""
    start: float = 0.0
    """First frame's flight time (s)."""
    end: float | None = None
    """Last frame's flight time (s); default: the end of the recorded episode."""
    camera: str = "overview"
    """`overview` (fixed, fitted to the path) or `chase` (follows the vehicle)."""
    trail_s: float = 3.0
    """Seconds of the vehicle's past path drawn behind it (0: none)."""
    goal_path: bool = True
    """Draw the goal path over the whole clip and the current goal."""
    label: str = ""
    """Text in the top-left corner (the flight time is added below it)."""
    samples: int = 0
    """Multisample anti-aliasing samples (0: none; 2 doubles the time of a CPU renderer)."""

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 1280 and 16 <= self.height <= 720):
            raise ValueError(f"video size must be within 16..1280 x 16..720 pixels, got {self.width}x{self.height}")
        if not self.fps > 0:
            raise ValueError(f"fps must be > 0, got {self.fps}")
        if self.camera not in ("overview", "chase"):
            raise ValueError(f"camera must be 'overview' or 'chase', got {self.camera!r}")
        if self.end is not None and not self.end > self.start:
            raise ValueError(f"end ({self.end}) must be after start ({self.start})")
        if self.trail_s < 0 or self.samples < 0:
            raise ValueError("trail_s and samples must be >= 0")


# -- OpenGL ------------------------------------------------------------------------------------


def gl_backend() -> str:
    """The OpenGL backend MuJoCo renders with here: `MUJOCO_GL` if set, else `egl` on Linux
    (headless, works on a CPU through Mesa), else `glfw`."""
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    if backend:
        return backend
    return "egl" if sys.platform.startswith("linux") else "glfw"


_INSTALL_HINT = ("Offscreen rendering needs OpenGL: on a headless Linux machine install EGL "
                 "(Debian/Ubuntu: apt-get install libegl1 libgl1; Mesa renders on the CPU) and set MUJOCO_GL=egl, "
                 "or install OSMesa (libosmesa6) and set MUJOCO_GL=osmesa.")


def _import_mujoco():
    """`mujoco`, or RenderUnavailable when it cannot be imported (for example an invalid MUJOCO_GL)."""
    try:
        import mujoco
    except Exception as err:  # noqa: BLE001 - RuntimeError for a bad MUJOCO_GL, ImportError, OSError
        raise RenderUnavailable(f"MuJoCo cannot be imported for rendering ({type(err).__name__}: {err}). "
                                + _INSTALL_HINT) from err
    return mujoco


def _gl_context(width: int, height: int):
    """A current offscreen OpenGL context of the chosen backend (its `free()` releases it)."""
    backend = gl_backend()
    if backend in ("egl", "osmesa") and not sys.platform.startswith("linux"):
        raise RenderUnavailable(f"MUJOCO_GL={backend} works on Linux only; unset it (GLFW is used elsewhere)")
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        elif backend in ("glfw", "glx", "enable", "enabled", "on", "true", "1"):
            from mujoco.glfw import GLContext
        elif backend == "cgl":
            from mujoco.cgl import GLContext
        else:
            raise RenderUnavailable(f"MUJOCO_GL={backend!r} is not an OpenGL backend MuJoCo can render with "
                                    "offscreen (egl, osmesa, glfw, cgl). " + _INSTALL_HINT)
        ctx = GLContext(width, height)
        ctx.make_current()
    except RenderUnavailable:
        raise
    except Exception as err:  # noqa: BLE001 - ImportError, OSError, GLError, RuntimeError: all mean "no GL"
        raise RenderUnavailable(f"MuJoCo could not create an OpenGL context with MUJOCO_GL={backend} "
                                f"({type(err).__name__}: {err}). " + _INSTALL_HINT) from err
    return ctx


class _Renderer:
    """Offscreen MuJoCo renderer with our own scene additions (paths) and a text overlay."""

    def __init__(self, model, width: int, height: int, samples: int = 0, max_geom: int = 2000):
        import mujoco

        self.mj = mujoco
        self.model = model
        self.width, self.height = width, height
        model.vis.quality.offsamples = samples
        self._ctx = _gl_context(width, height)
        try:
            self.con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        except Exception as err:  # noqa: BLE001 - a context without the needed GL features
            self._ctx.free()
            raise RenderUnavailable(f"MuJoCo could not set up offscreen rendering: {err}. " + _INSTALL_HINT) from err
        self.scene = mujoco.MjvScene(model, maxgeom=max_geom)
        # Shadows, reflections and the skybox cost most of the time on a CPU (Mesa) renderer.
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX):
            self.scene.flags[flag] = 0
        self.option = mujoco.MjvOption()
        self.perturb = mujoco.MjvPerturb()
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), np.uint8)

    def update(self, data, camera: str) -> None:
        mj = self.mj
        cam = mj.MjvCamera()
        cam.type = mj.mjtCamera.mjCAMERA_FIXED
        cam.fixedcamid = mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_CAMERA, camera)
        if cam.fixedcamid < 0:
            raise ValueError(f"the model has no camera {camera!r}")
        mj.mjv_updateScene(self.model, data, self.option, self.perturb, cam, mj.mjtCatBit.mjCAT_ALL, self.scene)

    def _next_geom(self):
        if self.scene.ngeom >= self.scene.maxgeom:
            return None
        geom = self.scene.geoms[self.scene.ngeom]
        self.scene.ngeom += 1
        return geom

    def add_path(self, points: np.ndarray, width: float, rgba: tuple[float, ...]) -> None:
        """A line `width` pixels wide through `points` (K, 3). Lines, not capsules: a software
        (Mesa) renderer draws a few hundred capsules 5 to 10 times slower than the whole vehicle."""
        mj = self.mj
        rgba = np.asarray(rgba, np.float32)
        for a, b in zip(points[:-1], points[1:]):
            if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))) or np.allclose(a, b):
                continue
            geom = self._next_geom()
            if geom is None:
                return
            mj.mjv_initGeom(geom, mj.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba)
            mj.mjv_connector(geom, mj.mjtGeom.mjGEOM_LINE, width, np.asarray(a, float), np.asarray(b, float))

    def add_sphere(self, center: np.ndarray, radius: float, rgba: tuple[float, ...]) -> None:
        geom = self._next_geom()
        if geom is not None and np.all(np.isfinite(center)):
            self.mj.mjv_initGeom(geom, self.mj.mjtGeom.mjGEOM_SPHERE, np.array([radius, 0.0, 0.0]),
                                 np.asarray(center, float), np.eye(3).ravel(), np.asarray(rgba, np.float32))

    def render(self, text: str = "") -> np.ndarray:
        mj = self.mj
        mj.mjr_render(self.rect, self.scene, self.con)
        if text:
            mj.mjr_overlay(mj.mjtFont.mjFONT_NORMAL, mj.mjtGridPos.mjGRID_TOPLEFT, self.rect, text, "", self.con)
        mj.mjr_readPixels(self._rgb, None, self.rect, self.con)
        return np.flipud(self._rgb).copy()  # OpenGL rows run bottom to top

    def close(self) -> None:
        if self._ctx is not None:
            self.con.free()
            self._ctx.free()
            self._ctx = None


# -- Trajectories and frames --------------------------------------------------------------------


def _trajectory(run: Any, index: int = 0) -> dict[str, np.ndarray]:
    """time (T+1,), position, quaternion, goal (T+1, 3|4) and active (T+1,) of one vehicle from a
    `quadjax.rollout.engine.Rollout` (arrays (T+1, N, ...)) or a mapping of one vehicle's arrays ((T+1, ...)),
    such as the records of `quadjax.report.suite.run_suite`."""
    get = run.get if isinstance(run, Mapping) else lambda k, d=None: getattr(run, k, d)
    out = {}
    for key in ("position", "quaternion", "goal", "active"):
        value = get(key)
        if value is None:
            if key in ("position", "quaternion"):
                raise ValueError(f"the recorded run has no {key!r}; rendering needs position and quaternion")
            continue
        value = np.asarray(value)
        batched = value.ndim == (3 if key != "active" else 2)
        out[key] = value[:, index] if batched else value
    t = get("time")
    n = out["position"].shape[0]
    out["time"] = np.asarray(t, float) if t is not None else np.arange(n) * 0.01
    if out["quaternion"].shape != (n, 4) or out["position"].shape != (n, 3):
        raise ValueError(f"expected position (T+1, 3) and quaternion (T+1, 4), got {out['position'].shape} and "
                         f"{out['quaternion'].shape}")
    return out


def _overview_camera_xml(points: np.ndarray) -> str:
    """A fixed world camera that sees all of `points` (K, 3), from behind-left and above (NED)."""
    pts = points[np.all(np.isfinite(points), axis=1)]
    if pts.size == 0:
        pts = np.zeros((1, 3))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    center = (lo + hi) / 2
    radius = max(0.6, float(np.linalg.norm(hi - lo) / 2) + 0.35)  # + the vehicle's half span
    direction = np.array([-0.8, -0.55, -0.6])
    direction /= np.linalg.norm(direction)
    distance = radius / math.sin(math.radians(45.0) / 2) * 0.7  # fovy 45 deg; the frame is wider than tall
    offset = tuple(float(c) for c in direction * distance)
    pos = " ".join(f"{c:.4f}" for c in center + np.asarray(offset))
    return f'    <camera name="overview" mode="fixed" fovy="45" pos="{pos}" xyaxes="{_chase_camera_axes(offset)}"/>\n'


def _model(overview_points: np.ndarray, failed_rotor: int, params: Any = None):
    import mujoco  # lazy, as everywhere here: it reads MUJOCO_GL when first imported (see _import_mujoco)

    xml = model_xml(params).replace("  </worldbody>", _overview_camera_xml(overview_points) + "  </worldbody>")
    model = mujoco.MjModel.from_xml_string(xml)
    if failed_rotor in ROTORS:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"rotor{failed_rotor}")
        model.geom_rgba[gid] = FAILED_ROTOR_RGBA
    return model


def render_frames(run: Any, config: VideoConfig = VideoConfig(), *, index: int = 0, failed_rotor: int | None = None,
                  params: Any = None) -> np.ndarray:
    """Frames (F, height, width, 3) uint8 of one recorded vehicle, played back kinematically.

    `run`: a `quadjax.rollout.engine.Rollout` (vehicle `index`) or a mapping of one vehicle's arrays
    (time, position, quaternion, goal, active). `failed_rotor` (default: the run's) darkens
    that rotor's disk. Raises `RenderUnavailable` when no OpenGL context can be made."""
    mujoco = _import_mujoco()

    traj = _trajectory(run, index)
    time = traj["time"]
    dt = round(float(time[1]) - float(time[0]), 6) if time.size > 1 else 0.01  # a float32 time axis
    n = time.size
    last = n - 1
    if "active" in traj:  # rows after the episode ended (crash, landing) are frozen copies
        active = np.flatnonzero(np.asarray(traj["active"]) > 0.5)
        last = int(active[-1]) if active.size else 0
    finite = np.all(np.isfinite(traj["position"]), axis=1) & np.all(np.isfinite(traj["quaternion"]), axis=1)
    if not finite[0]:
        raise ValueError("the recorded run is not finite at its first row")
    if not finite.all():
        last = min(last, int(np.argmin(finite)) - 1)
    end = last * dt if config.end is None else min(config.end - time[0], last * dt)
    first = max(0.0, config.start - time[0])
    if first > end:
        raise ValueError(f"start {config.start} s is after the recorded flight ({time[0] + end:.2f} s)")
    count = int(math.floor((end - first) * config.fps + 1e-6)) + 1
    rows = np.unique(np.round((first + np.arange(count) / config.fps) / dt).astype(int).clip(0, last))
    if failed_rotor is None:
        fr = run.get("failed_rotor") if isinstance(run, Mapping) else getattr(run, "failed_rotor", None)
        failed_rotor = int(np.asarray(fr).ravel()[index if np.asarray(fr).size > 1 else 0]) if fr is not None else 0

    goal = traj.get("goal")
    window = slice(rows[0], rows[-1] + 1)
    extent = [traj["position"][window]] + ([goal[window]] if goal is not None and config.goal_path else [])
    model = _model(np.concatenate(extent), failed_rotor, params)
    data = mujoco.MjData(model)
    goal_points = None
    if goal is not None and config.goal_path:
        step = max(1, (rows[-1] - rows[0]) // 240)  # at most ~240 segments
        goal_points = goal[rows[0]:rows[-1] + 1:step]
    trail_rows = int(round(config.trail_s / dt))
    renderer = _Renderer(model, config.width, config.height, config.samples)
    try:
        frames = np.empty((rows.size, config.height, config.width, 3), np.uint8)
        for k, row in enumerate(rows):
            data.qpos[0:3] = traj["position"][row]
            data.qpos[3:7] = traj["quaternion"][row]
            mujoco.mj_forward(model, data)
            renderer.update(data, config.camera)
            if goal_points is not None:
                renderer.add_path(goal_points, 2.0, GOAL_RGBA)
                renderer.add_sphere(goal[row], 0.035, GOAL_RGBA)
            if trail_rows > 0:
                lo = max(0, row - trail_rows)
                renderer.add_path(traj["position"][lo:row + 1:5], 2.0, TRAIL_RGBA)
            text = f"{config.label}\nt = {time[row]:5.1f} s" if config.label else f"t = {time[row]:5.1f} s"
            frames[k] = renderer.render(text)
    finally:
        renderer.close()
    return frames


def _ffmpeg() -> str | None:
    """An ffmpeg binary: imageio-ffmpeg's if that package is installed, else the one on PATH."""
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except Exception:  # noqa: BLE001 - not installed, or its binary is missing
        return shutil.which("ffmpeg")


def write_video(frames: np.ndarray, path: str | Path, fps: float = 10.0) -> Path:
    """Write frames (F, H, W, 3) uint8 as a GIF (Pillow) or an MP4 (H.264 through ffmpeg), by suffix."""
    path = Path(path)
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or len(frames) == 0:
        raise ValueError(f"expected frames (F, H, W, 3) uint8 with F >= 1, got {frames.shape} {frames.dtype}")
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix.lower()
    if suffix == ".gif":
        from PIL import Image

        # One palette for the whole clip (from a strip of frames), no dithering: the unchanged
        # background stays byte-identical between frames and Pillow stores only what changed.
        picks = frames[np.linspace(0, len(frames) - 1, min(len(frames), 8)).astype(int)]
        strip = Image.fromarray(np.concatenate(list(picks), axis=0))
        palette = strip.quantize(colors=128, method=Image.Quantize.MEDIANCUT)
        images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0,
                       optimize=False, disposal=1)
        return path
    if suffix == ".mp4":
        exe = _ffmpeg()
        if exe is None:
            raise RenderUnavailable("writing MP4 needs ffmpeg: pip install imageio-ffmpeg (or put ffmpeg on PATH), "
                                    "or write a .gif")
        h, w = frames.shape[1:3]
        cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
               "-r", f"{fps:g}", "-i", "-", "-an", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264",
               "-pix_fmt", "yuv420p", "-movflags", "+faststart", str(path)]
        proc = subprocess.run(cmd, input=np.ascontiguousarray(frames).tobytes(), capture_output=True)
        if proc.returncode != 0:
            raise RuntimeError(f"ffmpeg failed writing {path}: {proc.stderr.decode(errors='replace').strip()}")
        return path
    raise ValueError(f"{path}: the video must end in .gif or .mp4")


def render_rollout(run: Any, path: str | Path, config: VideoConfig = VideoConfig(), *, index: int = 0,
                   failed_rotor: int | None = None, params: Any = None) -> Path:
    """Render one recorded vehicle (see `render_frames`) and write it to `path` (.gif or .mp4)."""
    return write_video(render_frames(run, config, index=index, failed_rotor=failed_rotor, params=params), path,
                       config.fps)


# -- Simulating a flight to render ---------------------------------------------------------------


def simulate(controller: Any, maneuver: str = "saddle", *, wind_level: float = 0.0, duration_s: float = 40.0,
             seed: int = 0, preset: str = "paper", failed_rotor: int = 1) -> Rollout:
    """One SPEC section 5 flight (seed 0 of `quadjax.rollout.evaluation.run_cases`, the first seed of the
    evaluation report) as a one-vehicle `Rollout`. `controller`: a NumPy policy (obs (N, 22) ->
    action (N, 4), e.g. `quadjax.policy.runtime.Policy`), a `quadjax.rollout.evaluation.Controller`, or
    `"baseline"` for the relaxed-hover controller."""
    params = make_params(preset)
    if isinstance(controller, str):
        if controller != "baseline":
            raise ValueError(f"unknown controller {controller!r} (a policy object or 'baseline')")
        controller = BaselineController(params, BaselineConfig(failed_rotor=failed_rotor))
    elif not hasattr(controller, "init"):
        controller = numpy_controller(controller)
    run = run_cases(controller, [Case(maneuver, wind_level)], 1, duration_s=duration_s, seed=seed, params=params,
                    failed_rotor=failed_rotor, record=1)
    return run.recorded(0)
