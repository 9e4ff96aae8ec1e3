"""Render one simulated flight as a MuJoCo video: `python -m quadjax render`.

    python -m quadjax render --policy policies/tracking.npz --maneuver saddle --start 4 --end 24 \\
        --out docs/saddle.gif                       # the README's GIF
    python -m quadjax render --policy baseline --maneuver circle_yz --wind 2 --out circle_yz.mp4  # MP4: [video]

Flies one SPEC section 5 flight (seed --seed of the evaluation report) with the policy (an
exported `.npz`, a training run directory or a checkpoint) or with the relaxed-hover
baseline, and plays it back *kinematically* with the package's MJCF model
(`quadjax.report.render`): the video shows exactly the quadjax trajectory. The goal path is
an orange line, the current goal an orange ball, the last seconds of the vehicle's path a
cyan trail; the failed rotor's disk is dark, the others are 1 red, 2 green, 3 blue,
4 yellow, the white nose marks the front.

Cameras: `overview` (default), a fixed camera placed from the extent of the goal path
and the flight so that both fit in the picture, image up = altitude up; `chase`, the
model's camera that follows the vehicle.

Offscreen OpenGL: the backend is `MUJOCO_GL` if set, else EGL on Linux (headless
machines, also without a GPU through Mesa) and GLFW elsewhere. When no context can be
made, the command says so and what to install, and exits with status 3 (2: a bad argument
or input).

GIFs are written with Pillow; MP4 needs an `ffmpeg` binary: the one of the `imageio-ffmpeg`
package if installed, else `ffmpeg` on PATH. Also runnable as `python -m quadjax.cli.render`.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path
from typing import Literal

from quadjax.cli._tyro import VehiclePreset, parse
from quadjax.policy.runtime import PolicyFileError
from quadjax.report.render import RenderUnavailable, VideoConfig, render_rollout, simulate
from quadjax.rollout.evaluation import EvalError
from quadjax.runs.loading import load_policy
from quadjax.sim.params import PRESETS, check_rotor
from quadjax.sim.trajectories import MANEUVERS

__all__ = ["Args", "main"]

PROG = "python -m quadjax render"


@dataclasses.dataclass(frozen=True)
class Args:
    """The options of `python -m quadjax render`."""

    policy: str
    """exported policy (.npz), run directory, checkpoint, or 'baseline' (the relaxed-hover controller)"""
    out: str
    """output file, .gif or .mp4"""
    maneuver: str = "saddle"
    """SPEC maneuver to fly (quadjax.sim.trajectories.MANEUVERS)"""
    wind: float = 0.0
    """wind level V (m/s)"""
    seed: int = 0
    """perturbation seed: the first start of `python -m quadjax.eval --seed N` (0: the report's first start)"""
    duration: float | None = None
    """seconds simulated (None: --end rounded up, or 40)"""
    start: float = 0.0
    """time of the first frame (s)"""
    end: float | None = None
    """time of the last frame (s; None: the whole flight)"""
    fps: float = 10.0
    """frames per second of the video"""
    size: str = "320x240"
    """video size WIDTHxHEIGHT (pixels)"""
    camera: Literal["overview", "chase"] = "overview"
    """overview: fixed, fits the goal path and the flight; chase: follows the vehicle"""
    vehicle_preset: VehiclePreset = "paper"
    """vehicle preset (quadjax.sim.params.PRESETS)"""
    failed_rotor: int = 1
    """rotor 1..4 that fails at t = 0 (0: none)"""


def main(argv: list[str] | None = None) -> int:
    """Run `python -m quadjax render`; returns the exit status (2: a bad argument or input, 3: no OpenGL)."""
    args = parse(Args, argv, PROG, __doc__)
    try:
        if args.maneuver not in MANEUVERS:
            raise ValueError(f"unknown maneuver {args.maneuver!r}; choose from {', '.join(MANEUVERS)}")
        try:
            width, height = (int(v) for v in args.size.lower().split("x"))
        except ValueError as err:
            raise ValueError(f"--size must be WIDTHxHEIGHT, got {args.size!r}") from err
        if args.vehicle_preset not in PRESETS:
            raise ValueError(f"unknown vehicle preset {args.vehicle_preset!r}; "
                             f"choose from {', '.join(sorted(PRESETS))}")
        check_rotor(args.failed_rotor, "--failed-rotor", or_else=(0, "no failure"))
        if args.duration is not None and not args.duration > 0:
            raise ValueError(f"--duration must be > 0 (s), got {args.duration}")
        if Path(args.out).suffix.lower() not in (".gif", ".mp4"):
            raise ValueError(f"--out must end in .gif or .mp4, got {args.out}")
        config = VideoConfig(width=width, height=height, fps=args.fps, start=args.start, end=args.end,
                             camera=args.camera)
        duration = args.duration or (math.ceil(args.end + 0.5) if args.end else 40.0)
        name = "baseline" if args.policy == "baseline" else "policy"
        controller = "baseline" if args.policy == "baseline" else load_policy(args.policy)[0]
        config = dataclasses.replace(config, label=f"{name}: {args.maneuver}"
                                     + (f", wind {args.wind:g} m/s" if args.wind else "")
                                     + (f", rotor {args.failed_rotor} failed" if args.failed_rotor
                                        else ", no rotor failed"))
        run = simulate(controller, args.maneuver, wind_level=args.wind, duration_s=duration, seed=args.seed,
                       preset=args.vehicle_preset, failed_rotor=args.failed_rotor)
        path = render_rollout(run, args.out, config)
    except RenderUnavailable as err:
        print(f"error: cannot render: {err}", file=sys.stderr)
        return 3
    except (EvalError, PolicyFileError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
