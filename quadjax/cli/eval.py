"""Evaluate a policy and the classical baseline on the SPEC section 5 suite: `python -m quadjax.eval`.

    python -m quadjax.eval --policy policies/tracking.npz --out eval/tracking --readme README.md   # the README's table
    python -m quadjax.eval --policy runs/paper_hover-seed0-...           # a training run (its policy to fly)
    python -m quadjax.eval --policy policies/paper_hover.npz --seeds 4 --duration 6 --no-sweep

Runs the five maneuvers (hover, land, circle_xy, circle_yz, saddle), each also with
wind (level 2 m/s by default), over many seeds at once (one vmapped JAX simulation
per controller), 40 s each with rotor 1 failed at t = 0, for the learned policy
(an exported `.npz` run through `quadjax.policy.runtime`, exactly as a user imports it;
a training run directory gives its policy to fly, `quadjax.runs.loading.load_policy`) and for the relaxed-hover baseline
(`quadjax.baseline`), on the same seeds. Also a robustness sweep (wind level 0..5
m/s, mass, inertia and thrust coefficient scaled by 0.8..1.2, on the hover). Writes
`report.md` (one page, with the figures), `summary.md`, `summary.json` and the PNGs
into --out; with --readme, rewrites that README's results region from the report; with
--video, also renders the saddle (--video-case) of each controller with MuJoCo (`quadjax.report.render`;
offscreen, `MUJOCO_GL=egl` on a headless machine; without OpenGL it says so and the rest of the
evaluation runs). The suite is `quadjax.report.suite.run_suite`, the report `quadjax.report.tables.write_report`.
"""

from __future__ import annotations

import dataclasses
import math
import shlex
import sys
import time
from pathlib import Path
from typing import Literal

from quadjax.cli._tyro import VehiclePreset, parse
from quadjax.policy.runtime import PolicyFileError
from quadjax.report.render import RenderUnavailable
from quadjax.report.suite import run_suite, write_videos
from quadjax.report.tables import readme_text, summary_table, update_readme, write_report
from quadjax.rollout.evaluation import EvalError
from quadjax.runs.loading import load_policy
from quadjax.sim.params import PRESETS, check_rotor
from quadjax.sim.trajectories import HOLD_TIME, MANEUVERS

__all__ = ["Args", "main"]

PROG = "python -m quadjax.eval"


@dataclasses.dataclass(frozen=True)
class Args:
    """The options of `python -m quadjax.eval`."""

    policy: str
    """exported policy (.npz), training run directory (its policy to fly: refined, else best, else latest) or
    checkpoint (.msgpack)"""
    out: str | None = None
    """report directory (None: runs/eval/<policy name>; the shipped reports in eval/ are regenerated with --out)"""
    seeds: int = 100
    """perturbed starts per case"""
    duration: float = 40.0
    """seconds per run (SPEC section 5: 40)"""
    maneuvers: tuple[str, ...] = tuple(MANEUVERS)
    """maneuvers to fly (space- or comma-separated)"""
    wind: float = 2.0
    """wind level V (m/s) of the wind cases; 0: no wind cases"""
    sweep: bool = True
    """run the robustness sweep (wind, mass, inertia, thrust coefficient)"""
    sweep_maneuver: str = "hover"
    """maneuver of the robustness sweep"""
    baseline: bool = True
    """also evaluate the classical relaxed-hover baseline on the same seeds"""
    vehicle_preset: VehiclePreset = "paper"
    """vehicle preset (quadjax.sim.params.PRESETS) the policy must match"""
    failed_rotor: int = 1
    """rotor 1..4 that fails at t = 0"""
    seed: int = 0
    """seed of the perturbations and wind directions"""
    readme: str | None = None
    """also rewrite this README's results region from the report"""
    video: bool = False
    """also render seed 0 of --video-case for each controller with MuJoCo into --out (<case>_<controller>.gif)"""
    video_case: str | None = None
    """maneuver of the videos (None: saddle, or the first of --maneuvers)"""
    video_format: Literal["gif", "mp4"] = "gif"
    """video format (mp4 needs ffmpeg: pip install -e ".[video]")"""


def parse_args(argv: list[str] | None = None) -> Args:
    """The parsed command line (`tyro`; a parse error or --help exits, status 2 or 0)."""
    return parse(Args, argv, PROG, __doc__)


def main(argv: list[str] | None = None) -> int:
    """Run `python -m quadjax.eval`; returns the exit status (2: a bad argument or input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    try:
        maneuvers = tuple(m.strip() for item in args.maneuvers for m in item.split(",") if m.strip())
        if not maneuvers:
            raise EvalError("--maneuvers names no maneuver")
        for m in (*maneuvers, args.sweep_maneuver):
            if m not in MANEUVERS:
                raise EvalError(f"unknown maneuver {m!r}; choose from {', '.join(MANEUVERS)}")
        if args.seeds < 1:
            raise EvalError(f"--seeds must be >= 1, got {args.seeds}")
        if not (math.isfinite(args.duration) and args.duration > 0):
            raise EvalError(f"--duration must be finite and > 0 (s), got {args.duration}")
        if not (math.isfinite(args.wind) and args.wind >= 0):
            raise EvalError(f"--wind must be finite and >= 0 (m/s), got {args.wind}")
        check_rotor(args.failed_rotor, "--failed-rotor")
        if args.vehicle_preset not in PRESETS:
            raise EvalError(f"unknown vehicle preset {args.vehicle_preset!r}; choose from {', '.join(sorted(PRESETS))}")
        video_case = args.video_case or ("saddle" if "saddle" in maneuvers else maneuvers[0])
        if args.video and video_case not in maneuvers:
            raise EvalError(f"--video-case {video_case!r} is not one of --maneuvers ({', '.join(maneuvers)})")
        policy, source = load_policy(args.policy)
        name = Path(args.policy).stem if Path(args.policy).suffix else Path(args.policy).name
        out = Path(args.out) if args.out else Path("runs") / "eval" / name
        if out.exists() and not out.is_dir():  # found out before the suite runs, not after
            raise EvalError(f"--out {out} is a file, not a directory")
        if args.readme:
            readme_text(args.readme)  # a missing file or region is found before the suite runs, not after
        if args.duration <= HOLD_TIME:  # a short flight serves a video; say why its table is empty
            print(f"note: the flights end at {args.duration:g} s, before the metric window opens at "
                  f"{HOLD_TIME:g} s: the report has no rmse", file=sys.stderr)
        command = f"{PROG} " + " ".join(shlex.quote(a) for a in argv)
        t0 = time.perf_counter()
        results = run_suite(policy, policy_name="policy", seeds=args.seeds, duration_s=args.duration,
                            maneuvers=maneuvers, wind_level=args.wind, sweep=args.sweep,
                            sweep_maneuver=args.sweep_maneuver, preset=args.vehicle_preset,
                            failed_rotor=args.failed_rotor, seed=args.seed, baseline=args.baseline,
                            command=command, policy_path=source)
        results["suite_seconds"] = time.perf_counter() - t0
        report = write_report(results, out)
        if args.readme:
            update_readme(args.readme, out)
        videos: list[Path] = []
        if args.video:
            try:
                videos = write_videos(results, out, video_case, args.video_format)
            except RenderUnavailable as err:
                print(f"warning: no video: {err}", file=sys.stderr)
    except (EvalError, PolicyFileError, ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(summary_table(results))
    print(f"\nreport: {report}  ({results['suite_seconds']:.1f} s)")
    for path in videos:
        print(f"video: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
