"""The evaluation report: summary table (Markdown, JSON), figures and the README's results section.

`write_report(results, out_dir)` takes what `quadjax.report.suite.run_suite` measured (the
metrics of every case for every controller, the recorded trajectories, the baseline's
design figures) and writes `summary.json`, `summary.md`, the PNG figures and
`report.md` (one page holding all of them). `update_readme(readme, report_dir)`
rewrites only the region of README.md between `<!-- results:start -->` and
`<!-- results:end -->`, from `summary.json`: nothing in that region is typed by hand.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["write_report", "update_readme", "readme_text", "summary_table", "README_START", "README_END", "fmt"]

README_START, README_END = "<!-- results:start -->", "<!-- results:end -->"
SWEEP_AXES = (("wind_level", "wind level V (m/s)"), ("mass_scale", "mass scale"),
              ("inertia_scale", "inertia scale"), ("k_thrust_scale", "thrust coefficient scale"))
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red")


def fmt(x: Any, digits: int = 3) -> str:
    """A number for a table: fixed digits, 'inf'/'-' for infinite/missing."""
    if x is None:
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return str(bool(x))
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if math.isnan(x):
        return "-"
    if math.isinf(x):
        return "inf"
    return f"{x:.{digits}f}"


def _by_case(metrics: list[dict]) -> dict[str, dict]:
    return {m["case"]: m for m in metrics}


def _touches_down(metrics: dict) -> bool:
    """Whether a case's metrics hold touchdown figures (a maneuver that ends on the ground, such as land)."""
    return "touchdown_speed_mean" in metrics


def _main_cases(results: dict) -> list[str]:
    return results["main_cases"]


def summary_table(results: dict) -> str:
    """Markdown tables of the main cases: one row per case and controller, plus landing."""
    names = list(results["controllers"])
    lines = ["| case | controller | crashes | rmse mean (m) | rmse worst (m) | max err mean (m) | max err worst (m) "
             "| spin (rad/s) |", "|---|---|---|---|---|---|---|---|"]
    for case in _main_cases(results):
        for name in names:
            m = _by_case(results["controllers"][name]["metrics"])[case]
            lines.append(f"| {case} | {name} | {m['crashes']}/{m['seeds']} | {fmt(m['rmse_mean_flown'])} | "
                         f"{fmt(m['rmse_worst_flown'])} | {fmt(m['max_err_mean_flown'])} | "
                         f"{fmt(m['max_err_worst_flown'])} | {fmt(m['yaw_rate_mean'], 1)} |")
    first_metrics = _by_case(results["controllers"][names[0]]["metrics"])
    land = [c for c in _main_cases(results) if _touches_down(first_metrics[c])]
    if land:
        lines += ["", "| case | controller | touchdown speed mean (m/s) | worst (m/s) "
                  "| touchdown horizontal error mean (m) | worst (m) |", "|---|---|---|---|---|---|"]
        for case in land:
            for name in names:
                m = _by_case(results["controllers"][name]["metrics"])[case]
                lines.append(f"| {case} | {name} | {fmt(m['touchdown_speed_mean'])} | "
                             f"{fmt(m['touchdown_speed_worst'])} | {fmt(m['touchdown_horizontal_error_mean'])} | "
                             f"{fmt(m['touchdown_horizontal_error_worst'])} |")
    return "\n".join(lines)


def _sweep_rows(results: dict, axis: str) -> dict[str, list[tuple[float, dict]]]:
    """Per controller, (value, metrics) of the sweep cases that vary `axis` only (nominal included)."""
    maneuver = results["sweep_maneuver"]
    others = [a for a, _ in SWEEP_AXES if a != axis]
    out = {}
    for name, res in results["controllers"].items():
        rows = []
        for m in res["metrics"]:
            nominal = all(m[a] == (0.0 if a == "wind_level" else 1.0) for a in others)
            if m["maneuver"] == maneuver and nominal and m["case"] in results["sweep_cases"]:
                rows.append((float(m[axis]), m))
        out[name] = sorted(rows, key=lambda r: r[0])
    return out


def sweep_table(results: dict) -> str:
    """Markdown table of the wind and parameter sweep: success and mean rmse per controller."""
    names = list(results["controllers"])
    head = "| varied | value | " + " | ".join(f"{n} success | {n} rmse mean (m)" for n in names) + " |"
    lines = [head, "|---|---|" + "---|---|" * len(names)]
    for axis, label in SWEEP_AXES:
        rows = _sweep_rows(results, axis)
        values = [v for v, _ in rows[names[0]]]
        for i, v in enumerate(values):
            cells = []
            for n in names:
                m = rows[n][i][1]
                cells += [f"{m['success_rate'] * 100:.0f}%", fmt(m["rmse_mean_flown"])]
            lines.append(f"| {label} | {v:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# -- Figures ---------------------------------------------------------------------------------


def _plt():
    # matplotlib (and Pillow in _save) are imported only when a figure is drawn: they are slow to import.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    """PNG with a 64-colour palette: line plots lose nothing visible and shrink about 3x."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, dpi=64, format="png")
    _plt().close(fig)
    buf.seek(0)
    with Image.open(buf) as img:
        img.convert("RGB").quantize(colors=64).save(path, optimize=True)
    return path


def plot_case(results: dict, case: str, path: Path, stride: int = 4) -> Path:
    """Coordinates and goal vs time, rotor PWMs vs time, 3D path: one column per controller."""
    plt = _plt()
    names = list(results["controllers"])
    fig = plt.figure(figsize=(5.2 * len(names), 9.0), constrained_layout=True)
    grid = fig.add_gridspec(3, len(names), height_ratios=(1.0, 1.0, 1.5))
    for col, name in enumerate(names):
        rec = results["controllers"][name]["records"][case]
        t = rec["time"][::stride]
        pos, goal, pwm = rec["position"][::stride], rec["goal"][::stride], rec["pwm"][::stride]
        active = rec["active"][::stride] > 0.5
        end = int(active.sum())
        ax = fig.add_subplot(grid[0, col])
        for i, label in enumerate(("x", "y", "z")):
            ax.plot(t[:end], pos[:end, i], color=COLORS[i], lw=1.0, label=label)
            ax.plot(t[:end], goal[:end, i], color=COLORS[i], lw=0.8, ls="--")
        ax.set_title(f"{name}: {case}" + (" (crashed)" if rec["crashed"] else ""), fontsize=10)
        ax.set_ylabel("position (m, NED); goal dashed")
        ax.legend(fontsize=8, ncol=3, loc="best")
        ax.grid(alpha=0.3)
        ax = fig.add_subplot(grid[1, col])
        for i in range(4):
            ax.plot(t[:end], pwm[:end, i], color=COLORS[i], lw=0.5, label=f"rotor {i + 1}")
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("PWM")
        ax.set_xlabel("t (s)")
        ax.legend(fontsize=8, ncol=4, loc="lower right")
        ax.grid(alpha=0.3)
        ax = fig.add_subplot(grid[2, col], projection="3d")
        # NED to a plot with altitude up: (x, y, -z).
        ax.plot(pos[:end, 0], pos[:end, 1], -pos[:end, 2], lw=0.8, label="vehicle")
        ax.plot(goal[:end, 0], goal[:end, 1], -goal[:end, 2], lw=1.0, ls="--", color="k", label="goal path")
        ax.set_xlabel("x north (m)")
        ax.set_ylabel("y east (m)")
        ax.set_zlabel("altitude (m)")
        ax.legend(fontsize=8)
    return _save(fig, path)


def plot_sweep(results: dict, path: Path) -> Path:
    """Success rate and rmse against wind level, mass, inertia and thrust coefficient scale."""
    plt = _plt()
    fig, axes = plt.subplots(2, len(SWEEP_AXES), figsize=(13, 5.5), constrained_layout=True)
    for col, (axis, label) in enumerate(SWEEP_AXES):
        rows = _sweep_rows(results, axis)
        for k, (name, data) in enumerate(rows.items()):
            x = [v for v, _ in data]
            axes[0, col].plot(x, [m["success_rate"] * 100 for _, m in data], marker="o", color=COLORS[k], label=name)
            axes[1, col].plot(x, [m["rmse_mean_flown"] for _, m in data], marker="o", color=COLORS[k], label=name)
        axes[0, col].set_ylim(-5, 105)
        axes[0, col].set_title(label, fontsize=10)
        axes[1, col].set_xlabel(label)
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("success rate (%)")
    axes[1, 0].set_ylabel("rmse mean of flown seeds (m)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"robustness: {results['sweep_maneuver']}, {results['seeds']} seeds per point", fontsize=11)
    return _save(fig, path)


# -- Report ----------------------------------------------------------------------------------


def _baseline_section(results: dict) -> str:
    d = results.get("baseline_design")
    if not d:
        return ""
    cfg = d["config"]
    w = ", ".join(f"{v:.1f}" for v in d["rotor_speed_rad_s"])
    rates = ", ".join(f"{v:.3f}" for v in d["body_rates_rad_s"])
    return f"""## The classical baseline: relaxed hover (Mueller and D'Andrea, 2014)

Source: `quadjax/baseline/controller.py` (its docstring holds the derivation). Design, computed from the
model when the controller is built (numbers printed by the code, not typed):

- **Equilibrium** (Newton's method with `jax.jacfwd` on the simulator's own
  `dynamics.state_derivative`, yaw drag included): rotor {d['failed_rotor']} failed, opposite
  rotor at {cfg['opposite_ratio']:g} of a neighbour's thrust; body rates ({rates}) rad/s, spin
  {d['spin_rate_rad_s']:.2f} rad/s; rotor speeds ({w}) rad/s; spin axis {d['axis_tilt_deg']:.2f} deg from
  the thrust axis; residual {d['equilibrium_residual']:.1e}.
- **Reduced attitude model**: (p, q, n_x, n_y) of Mueller and D'Andrea plus the second-order motors of
  the working rotors (10 states, 3 inputs), linearised with `jax.jacfwd`, discretised exactly at 0.01 s.
  Open-loop spectral radius {d['open_loop_spectral_radius']:.4f}; with the LQR at the equilibrium spin
  {d['lqr_closed_loop_spectral_radius']:.4f}.
- **LQR** (weights: rates {cfg['q_rates']:g}, axis {cfg['q_axis']:g}, input {cfg['r_input']:g} per PWM^2),
  gain-scheduled in the measured spin rate over
  {', '.join(f'{v:.1f}' for v in d['schedule_spin_rates_rad_s'])} rad/s: the vehicle starts with no spin
  and takes about a second to spin up, far from the equilibrium the single design is linearised at.
- **Position loop**: PID (kp {cfg['kp']:g} 1/s^2, kd {cfg['kd']:g} 1/s, ki {cfg['ki']:g} 1/s^3) on the goal
  error gives the force F = m (a - g e_z); the spin axis is tilted along F (at most {cfg['max_tilt_deg']:g} deg)
  and the collective follows |F|. The goal velocity is estimated from the change of the error.
- **Interface**: the same as the policy's (raw observation in, PWM increment out:
  a = clip((u_des - u) / 0.15, -1, 1)), with memory: a model of the motors (the observation has no
  rotor speeds), the error integral and the goal-velocity filter.

**Limits, honestly.** It is told which rotor failed and uses the nominal `paper` parameters (no
adaptation: the robustness sweep shows what a wrong mass, inertia or thrust coefficient costs). The yaw
is not controlled. The design is linear; saturation is handled only by clipping. With the opposite rotor
off (opposite_ratio 0) the vehicle flies on the two neighbours of the failed rotor. The wind is not
measured; the integral term removes its mean push slowly. Its numbers in the tables above are measured
on the same seeds as the policy's.
"""


def _figure_name(case: str) -> str:
    return f"{case}.png"


def write_report(results: dict, out_dir: str | Path) -> Path:
    """Write summary.json, summary.md, the figures and report.md into `out_dir`."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = list(results["controllers"])
    figures = {}
    for case in results["figure_cases"]:
        figures[case] = plot_case(results, case, out / _figure_name(case)).name
    sweep_png = plot_sweep(results, out / "robustness.png").name if results["sweep_cases"] else None

    summary = {k: v for k, v in results.items() if k != "controllers"}
    summary["controllers"] = {n: {k: v for k, v in r.items() if k != "records"}
                              for n, r in results["controllers"].items()}
    summary["figures"] = {**figures, **({"robustness": sweep_png} if sweep_png else {})}
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=1, allow_nan=True) + "\n")
    table = summary_table(results)
    (out / "summary.md").write_text(table + "\n")

    timing = ", ".join(f"{n} {results['controllers'][n]['seconds']:.1f} s" for n in names)
    fig_md = "\n\n".join(f"### {case}\n\n![{case}]({png})" for case, png in figures.items())
    sweep_md = (f"## Robustness\n\n{results['sweep_maneuver']} maneuver, {results['seeds']} seeds per point; "
                "success = no crash in 40 s; rmse over the seeds that did not crash. Mass, inertia and thrust "
                "coefficient scale the *simulated* vehicle; both controllers keep their nominal design.\n\n"
                f"{sweep_table(results)}\n\n![robustness]({sweep_png})\n") if sweep_png else ""
    report = f"""# Evaluation: {results['policy_name']} and the relaxed-hover baseline

Generated by `{results['command']}` (the whole page, tables and figures; rerun it after replacing the
policy). Policy: `{results['policy']}` (preset `{results['preset']}`); controllers: {', '.join(names)}.

Setup (SPEC section 5): rotor {results['failed_rotor']} fails at t = 0; {results['duration_s']:g} s per run
(land ends at 20 s); {results['seeds']} perturbed starts per case, the same seeds for every controller and
case; wind cases at V = {results['wind_level']:g} m/s. rmse and max err over t in [5, 40] s (land [5, 20] s),
over the seeds that did not crash; a crash is a non-finite state or an error above 3 m. Spin: mean |r| over
the window. Simulation time ({results['total_cases']} cases x {results['seeds']} seeds, compile included):
{timing}. Machine: {results['machine']}.

## Summary

{table}

## Figures

One seed (seed 0) per case; left: {names[0]}, right: {names[-1]}. Positions are NED (z down); the 3D
plots show altitude up.

{fig_md}

{sweep_md}
{_baseline_section(results)}"""
    (out / "report.md").write_text(report)
    return out / "report.md"


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else (None if math.isnan(x) else ("inf" if x > 0 else "-inf"))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _num(x: Any) -> float:
    if x is None:
        return float("nan")
    if isinstance(x, str):
        return float(x)
    return float(x)


def readme_section(report_dir: str | Path, readme_dir: str | Path) -> str:
    """The README results region, built from `report_dir/summary.json`."""
    report_dir = Path(report_dir)
    s = json.loads((report_dir / "summary.json").read_text())
    rel = Path(os.path.relpath(report_dir, readme_dir)).as_posix()
    names = list(s["controllers"])
    head = "| maneuver | " + " | ".join(f"{n}: crashes | {n}: rmse mean / worst (m)" for n in names) + " |"
    lines = [head, "|---|" + "---|---|" * len(names)]
    for case in s["main_cases"]:
        cells = []
        for n in names:
            m = {mm["case"]: mm for mm in s["controllers"][n]["metrics"]}[case]
            cells += [f"{m['crashes']}/{m['seeds']}",
                      f"{fmt(_num(m['rmse_mean_flown']))} / {fmt(_num(m['rmse_worst_flown']))}"]
        lines.append(f"| {case} | " + " | ".join(cells) + " |")
    first_metrics = {mm["case"]: mm for mm in s["controllers"][names[0]]["metrics"]}
    land = [c for c in s["main_cases"] if _touches_down(first_metrics[c]) and not first_metrics[c].get("wind_level")]
    land_line = ""
    if land:
        parts = []
        for n in names:
            m = {mm["case"]: mm for mm in s["controllers"][n]["metrics"]}[land[0]]
            parts.append(f"{n} {fmt(_num(m['touchdown_speed_mean']))} m/s and "
                         f"{fmt(_num(m['touchdown_horizontal_error_mean']), 4)} m")
        land_line = "Landing (mean touchdown vertical speed and horizontal error): " + "; ".join(parts) + ".\n\n"
    timing = ", ".join(f"{n} {s['controllers'][n]['seconds']:.1f} s" for n in names)
    return f"""Generated from [`{rel}/report.md`]({rel}/report.md) by

```bash
{s['command']}
```

which reruns the whole evaluation (SPEC section 5: five maneuvers, each also with {s['wind_level']:g} m/s wind,
{s['seeds']} seeds, {s['duration_s']:g} s, rotor {s['failed_rotor']} failed at t = 0; plus a robustness sweep)
for the shipped policy `{s['policy']}` and the classical relaxed-hover baseline (`quadjax/baseline/controller.py`), then
rewrites this section. rmse: the root mean square goal error from t = 5 s to the end (land: to 20 s),
over the seeds that did not crash.

{chr(10).join(lines)}

{land_line}Simulation time of the {s['total_cases']} cases x {s['seeds']} seeds (compile included): {timing}
({s.get('machine', 'machine not recorded')}).
Figures, the robustness sweep and the baseline's design and limits: [`{rel}/report.md`]({rel}/report.md).
"""


def readme_text(readme: str | Path) -> str:
    """The README's text; ValueError if it is missing or has no results region to rewrite."""
    readme = Path(readme)
    if not readme.is_file():
        raise ValueError(f"README {readme}: no such file")
    text = readme.read_text()
    if README_START not in text or README_END not in text:
        raise ValueError(f"{readme} has no {README_START} ... {README_END} region to rewrite")
    return text


def update_readme(readme: str | Path, report_dir: str | Path) -> Path:
    """Rewrite the README region between the results markers from the report's summary.json."""
    readme = Path(readme)
    text = readme_text(readme)
    body = readme_section(report_dir, readme.parent)
    pattern = re.compile(re.escape(README_START) + r".*?" + re.escape(README_END), re.S)
    readme.write_text(pattern.sub(lambda _: f"{README_START}\n{body.strip()}\n{README_END}", text, count=1))
    return readme

