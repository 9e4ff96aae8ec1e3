"""Evaluate a policy and the classical baseline on the SPEC section 5 suite: `python -m quadjax.eval`.

    python -m quadjax.eval --policy policies/paper_hover.npz --out eval/paper_hover --readme README.md
    python -m quadjax.eval --policy runs/paper_hover-seed0-...           # a training run (its checkpoint)
    python -m quadjax.eval --policy policies/paper_hover.npz --seeds 4 --duration 6 --no-sweep

Runs the five maneuvers (hover, land, circle_xy, circle_yz, saddle), each also with
wind (level 2 m/s by default), over many seeds at once (one vmapped JAX simulation
per controller), 40 s each with rotor 1 failed at t = 0, for the learned policy
(an exported `.npz` run through `quadjax.inference`, exactly as a user imports it,
or the actor of a training checkpoint) and for the relaxed-hover baseline
(`quadjax.baseline`), on the same seeds. Also a robustness sweep (wind level 0..5
m/s, mass, inertia and thrust coefficient scaled by 0.8..1.2, on the hover). Writes
`report.md` (one page, with the figures), `summary.md`, `summary.json` and the PNGs
into --out; with --readme, rewrites that README's results region from the report; with
--video, also renders the saddle (--video-case) of each controller with MuJoCo (`quadjax.render`).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from quadjax._machine import machine_description
from quadjax.inference import Policy, PolicyFileError
from quadjax.trajectories import MANEUVERS

__all__ = ["load_policy", "run_suite", "suite_cases", "write_videos", "main", "EvalError"]

SWEEP_WIND = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)
SWEEP_SCALES = (0.8, 0.9, 1.0, 1.1, 1.2)


class EvalError(ValueError):
    """A bad evaluation request: missing or mismatched policy, unknown maneuver, bad option."""


# -- Policies ------------------------------------------------------------------------------


def _policy_from_checkpoint(ckpt: Path, config_path: Path) -> tuple[Policy, str]:
    """The deterministic actor of a training checkpoint, exported and loaded through
    `quadjax.inference` (the same code path a user's `.npz` takes)."""
    from flax import serialization

    from quadjax.config import TrainConfig
    from quadjax.env import observation_normalization
    from quadjax.export import export_policy

    try:
        config = TrainConfig.load(config_path)
    except Exception as err:  # noqa: BLE001 - any unreadable config is the same user error
        raise EvalError(f"{config_path} is not a readable training config: {err}") from err
    try:
        saved = serialization.msgpack_restore(ckpt.read_bytes())["state"]["replicated"]
        # What the trainer exports: the moving average of the actor where the checkpoint has one.
        actor = saved["actor_average"] if "actor_average" in saved else saved["actor"]
    except Exception as err:  # noqa: BLE001 - msgpack raises many types for bad files
        raise EvalError(f"checkpoint {ckpt} is corrupt or holds no actor: {err}") from err
    from quadjax.params import make_params

    params = make_params(config.param_preset)
    mean, std = observation_normalization(getattr(config, "obs_error_scale", 1.0),
                                          getattr(config, "obs_velocity_scale", 1.0))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "policy.npz"
        try:
            export_policy(path, actor, mean, std, action_scale=config.env_config().action_scale,
                          w_max=float(params.w_max), u_hover=float(params.u_hover), preset=config.param_preset,
                          metadata={"train_preset": config.name, "seed": config.seed})
        except (PolicyFileError, KeyError, ValueError) as err:
            raise EvalError(f"checkpoint {ckpt}: its actor cannot be exported as a policy: {err}") from err
        return Policy.load(path), f"{ckpt} (actor)"


def load_policy(path: str | Path) -> tuple[Policy, str]:
    """A policy from an exported `.npz`, a training run directory or a checkpoint file.

    Raises EvalError (or PolicyFileError, a ValueError) naming the problem."""
    path = Path(path)
    if not path.exists():
        raise EvalError(f"policy not found: {path}")
    if path.is_dir():
        ckpt, config = path / "checkpoint.msgpack", path / "config.json"
        if ckpt.is_file() and config.is_file():
            return _policy_from_checkpoint(ckpt, config)
        raise EvalError(f"{path} is a directory but not a training run (needs checkpoint.msgpack and config.json)")
    if path.suffix == ".msgpack":
        config = path.parent / "config.json"
        if not config.is_file():
            raise EvalError(f"checkpoint {path} has no config.json beside it (needed to rebuild the policy)")
        return _policy_from_checkpoint(path, config)
    if path.suffix != ".npz":
        raise EvalError(f"{path}: expected an exported policy (.npz), a run directory or a checkpoint (.msgpack)")
    return Policy.load(path), str(path)


def check_policy(policy: Policy, preset: str, params: Any, action_scale: float = 0.15) -> None:
    """The policy must have been made for this preset and the SPEC action convention."""
    if policy.preset != preset:
        raise EvalError(f"the policy was trained for parameter preset {policy.preset!r}, not {preset!r} "
                        f"(pass --preset {policy.preset} to evaluate it there)")
    for name, got, want in (("action_scale", policy.action_scale, action_scale),
                            ("w_max", policy.w_max, float(params.w_max)),
                            ("u_hover", policy.u_hover, float(params.u_hover))):
        if not np.isclose(got, want, rtol=1e-5):
            raise EvalError(f"the policy's {name} {got} does not match preset {preset!r} ({want})")


# -- The suite -----------------------------------------------------------------------------


def suite_cases(maneuvers: tuple[str, ...] = MANEUVERS, wind_level: float = 2.0, sweep: bool = True,
                sweep_maneuver: str = "hover") -> tuple[list, list[str], list[str]]:
    """(all cases, labels of the main cases, labels of the sweep cases), without duplicates."""
    from quadjax.evaluation import Case

    for m in (*maneuvers, sweep_maneuver):
        if m not in MANEUVERS:
            raise EvalError(f"unknown maneuver {m!r}; choose from {', '.join(MANEUVERS)}")
    main = [Case(m) for m in maneuvers] + ([Case(m, wind_level) for m in maneuvers] if wind_level > 0 else [])
    sweep_cases = []
    if sweep:
        sweep_cases += [Case(sweep_maneuver, v) for v in SWEEP_WIND]
        for field in ("mass_scale", "inertia_scale", "k_thrust_scale"):
            sweep_cases += [Case(sweep_maneuver, **{field: s}) for s in SWEEP_SCALES]
    cases, seen = [], set()
    for c in main + sweep_cases:
        if c.label not in seen:
            seen.add(c.label)
            cases.append(c)
    return cases, [c.label for c in main], list(dict.fromkeys(c.label for c in sweep_cases))


def _records(run, figure_cases: list[str]) -> dict[str, dict]:
    out = {}
    labels = [c.label for c in run.cases]
    for case in figure_cases:
        rec = run.recorded(labels.index(case))
        out[case] = {"time": np.asarray(rec.time), "position": np.asarray(rec.position)[:, 0],
                     "goal": np.asarray(rec.goal)[:, 0], "pwm": np.asarray(rec.pwm)[:, 0],
                     "quaternion": np.asarray(rec.quaternion)[:, 0],  # for --video
                     "active": np.asarray(rec.active)[:, 0], "crashed": bool(np.asarray(rec.crashed)[:, 0].max() > 0.5)}
    return out


def run_suite(policy: Policy, *, policy_name: str = "policy", seeds: int = 100, duration_s: float = 40.0,
              maneuvers: tuple[str, ...] = MANEUVERS, wind_level: float = 2.0, sweep: bool = True,
              sweep_maneuver: str = "hover", preset: str = "paper", failed_rotor: int = 1, seed: int = 0,
              baseline: bool = True, command: str = "", policy_path: str = "") -> dict:
    """Run every case for the policy and (unless `baseline` is false) the relaxed-hover
    baseline on the same seeds; returns what `quadjax.report.write_report` needs."""
    from quadjax.baseline import BaselineController
    from quadjax.evaluation import numpy_controller, run_cases
    from quadjax.params import make_params

    params = make_params(preset)
    check_policy(policy, preset, params)
    cases, main_cases, sweep_cases = suite_cases(maneuvers, wind_level, sweep, sweep_maneuver)
    figure_cases = [c for c in main_cases if c in maneuvers] + [f"{m}_wind{wind_level:g}" for m in maneuvers
                                                                if m == "saddle" and wind_level > 0]
    controllers: dict[str, Any] = {policy_name: numpy_controller(policy)}
    design = None
    if baseline:
        t0 = time.perf_counter()
        ctrl = BaselineController(params, _baseline_config(failed_rotor))
        design = {**ctrl.describe(), "design_seconds": time.perf_counter() - t0}
        controllers["baseline"] = ctrl
    results: dict[str, Any] = {
        "policy": policy_path, "policy_name": policy_name, "preset": preset, "seeds": seeds,
        "duration_s": duration_s, "wind_level": wind_level, "failed_rotor": failed_rotor, "seed": seed,
        "main_cases": main_cases, "sweep_cases": sweep_cases, "sweep_maneuver": sweep_maneuver,
        "figure_cases": figure_cases, "total_cases": len(cases), "command": command, "machine": machine_description(),
        "baseline_design": design, "controllers": {},
    }
    for name, ctrl in controllers.items():
        run = run_cases(ctrl, cases, seeds, duration_s=duration_s, seed=seed, params=params,
                        failed_rotor=failed_rotor, record=1)
        results["controllers"][name] = {"metrics": run.metrics, "seconds": run.seconds,
                                        "compile_seconds": run.compile_seconds,
                                        "records": _records(run, figure_cases)}
    return results


def _baseline_config(failed_rotor: int):
    from quadjax.baseline import BaselineConfig

    return BaselineConfig(failed_rotor=failed_rotor)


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


def write_videos(results: dict, out: Path, case: str, fmt: str = "gif") -> list[Path]:
    """Render the recorded seed 0 of `case` for every controller of `results` (`quadjax.render`).

    Raises `quadjax.render.RenderUnavailable` when no OpenGL context can be made."""
    from quadjax.render import VideoConfig, render_rollout

    paths = []
    for name, res in results["controllers"].items():
        rec = res["records"][case]
        label = f"{name}: {case}, rotor {results['failed_rotor']} failed" + (" (crashed)" if rec["crashed"] else "")
        paths.append(render_rollout(rec, out / f"{case}_{name}.{fmt}", VideoConfig(label=label),
                                    failed_rotor=results["failed_rotor"]))
    return paths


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
        from quadjax.params import PRESETS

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
            from quadjax.report import readme_text

            readme_text(args.readme)  # a missing file or region is found before the suite runs, not after
        command = "python -m quadjax.eval " + " ".join(shlex.quote(a) for a in argv)
        t0 = time.perf_counter()
        results = run_suite(policy, policy_name="policy", seeds=args.seeds, duration_s=args.duration,
                            maneuvers=maneuvers, wind_level=args.wind, sweep=not args.no_sweep,
                            sweep_maneuver=args.sweep_maneuver, preset=args.preset,
                            failed_rotor=args.failed_rotor, seed=args.seed, baseline=not args.no_baseline,
                            command=command, policy_path=source)
        results["suite_seconds"] = time.perf_counter() - t0
        from quadjax.report import summary_table, update_readme, write_report

        report = write_report(results, out)
        if args.readme:
            update_readme(args.readme, out)
        videos: list[Path] = []
        if args.video:
            from quadjax.render import RenderUnavailable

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
