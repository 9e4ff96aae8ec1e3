"""Evaluate a policy and the classical baseline on the SPEC section 5 suite: `python -m quadjax.eval`.

    python -m quadjax.eval --policy policies/paper_hover.npz --out eval/paper_hover --readme README.md
    python -m quadjax.eval --policy runs/paper_hover-seed0-...           # a training run (its checkpoint)
    python -m quadjax.eval --policy policies/paper_hover.npz --seeds 4 --duration 6 --no-sweep

Runs the five maneuvers (hover, land, circle_xy, circle_yz, saddle), each also with
wind (level 2 m/s by default), over many seeds at once (one vmapped JAX simulation
per controller), 40 s each with rotor 1 failed at t = 0, for the learned policy
(an exported `.npz` run through `quadjax.policy.runtime`, exactly as a user imports it,
or the actor of a training checkpoint) and for the relaxed-hover baseline
(`quadjax.baseline`), on the same seeds. Also a robustness sweep (wind level 0..5
m/s, mass, inertia and thrust coefficient scaled by 0.8..1.2, on the hover). Writes
`report.md` (one page, with the figures), `summary.md`, `summary.json` and the PNGs
into --out; with --readme, rewrites that README's results region from the report; with
--video, also renders the saddle (--video-case) of each controller with MuJoCo (`quadjax.report.render`).
The suite is `quadjax.report.suite.run_suite`, the report `quadjax.report.tables.write_report`.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from quadjax.policy.runtime import PolicyFileError
from quadjax.report.render import RenderUnavailable
from quadjax.report.suite import run_suite, write_videos
from quadjax.report.tables import readme_text, summary_table, update_readme, write_report
from quadjax.rollout.evaluation import EvalError
from quadjax.runs.loading import load_policy
from quadjax.sim.params import PRESETS
from quadjax.sim.trajectories import MANEUVERS

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The `python -m quadjax.eval` command line."""
    parser = argparse.ArgumentParser(prog="python -m quadjax.eval", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("--policy", required=True, help="exported policy (.npz), training run directory or "
                        "checkpoint (.msgpack)")
    parser.add_argument("--out", help="report directory (default: eval/<policy name>)")
    parser.add_argument("--seeds", type=int, default=100, help="perturbed starts per case (default 100)")
    parser.add_argument("--duration", type=float, default=40.0, help="seconds per run (default 40, SPEC section 5)")
    parser.add_argument("--maneuvers", default=",".join(MANEUVERS), help=f"comma list (default {','.join(MANEUVERS)})")
    parser.add_argument("--wind", type=float, default=2.0, help="wind level V (m/s) of the wind cases; 0: none")
    parser.add_argument("--no-sweep", action="store_true", help="skip the robustness sweep")
    parser.add_argument("--sweep-maneuver", default="hover", help="maneuver of the robustness sweep (default hover)")
    parser.add_argument("--no-baseline", action="store_true", help="evaluate the policy only")
    parser.add_argument("--preset", default="paper", help="parameter preset the policy must match (default paper)")
    parser.add_argument("--failed-rotor", type=int, default=1, help="rotor that fails at t = 0 (1..4, default 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the perturbations and wind directions")
    parser.add_argument("--readme", help="also rewrite this README's results region from the report")
    parser.add_argument("--video", action="store_true", help="also render seed 0 of --video-case for each controller "
                        "with MuJoCo (offscreen, MUJOCO_GL=egl on a headless machine) into --out as "
                        "<case>_<controller>.gif; without OpenGL, says so and the rest of the evaluation runs")
    parser.add_argument("--video-case", help="maneuver of the videos (default saddle, or the first of --maneuvers)")
    parser.add_argument("--video-format", default="gif", choices=("gif", "mp4"), help="gif (default) or mp4 "
                        "(needs ffmpeg: pip install imageio-ffmpeg)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run `python -m quadjax.eval`; returns the exit status (2: a bad argument or input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        maneuvers = tuple(m.strip() for m in args.maneuvers.split(",") if m.strip())
        if not maneuvers:
            raise EvalError("--maneuvers names no maneuver")
        for m in (*maneuvers, args.sweep_maneuver):
            if m not in MANEUVERS:
                raise EvalError(f"unknown maneuver {m!r}; choose from {', '.join(MANEUVERS)}")
        if args.seeds < 1:
            raise EvalError(f"--seeds must be >= 1, got {args.seeds}")
        if not args.duration > 0:
            raise EvalError(f"--duration must be > 0, got {args.duration}")
        if args.wind < 0:
            raise EvalError(f"--wind must be >= 0, got {args.wind}")
        if args.failed_rotor not in (1, 2, 3, 4):
            raise EvalError(f"--failed-rotor must be 1..4, got {args.failed_rotor}")
        if args.preset not in PRESETS:
            raise EvalError(f"unknown parameter preset {args.preset!r}; choose from {', '.join(sorted(PRESETS))}")
        video_case = args.video_case or ("saddle" if "saddle" in maneuvers else maneuvers[0])
        if args.video and video_case not in maneuvers:
            raise EvalError(f"--video-case {video_case!r} is not one of --maneuvers ({', '.join(maneuvers)})")
        policy, source = load_policy(args.policy)
        name = Path(args.policy).stem if Path(args.policy).suffix else Path(args.policy).name
        out = Path(args.out) if args.out else Path("eval") / name
        if out.exists() and not out.is_dir():  # found out before the suite runs, not after
            raise EvalError(f"--out {out} is a file, not a directory")
        if args.readme:
            readme_text(args.readme)  # a missing file or region is found before the suite runs, not after
        command = "python -m quadjax.eval " + " ".join(shlex.quote(a) for a in argv)
        t0 = time.perf_counter()
        results = run_suite(policy, policy_name="policy", seeds=args.seeds, duration_s=args.duration,
                            maneuvers=maneuvers, wind_level=args.wind, sweep=not args.no_sweep,
                            sweep_maneuver=args.sweep_maneuver, preset=args.preset,
                            failed_rotor=args.failed_rotor, seed=args.seed, baseline=not args.no_baseline,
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
