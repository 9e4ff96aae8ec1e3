"""Training-curve figures (the paper's training figure) from a run's metrics.csv."""

from __future__ import annotations

import csv
import math
from pathlib import Path

__all__ = ["plot_training_curves", "plot_rows", "PANELS"]

PANELS = {
    "episode_return": "episode reward",
    "eval_return": "evaluation return",
    "eval_rmse_worst": "evaluation worst-seed rmse (m)",
    "alpha": "entropy temperature alpha",
    "q_loss": "Q loss",
    "actor_loss": "policy loss",
    "updates_per_s": "updates / s",
    "env_steps_per_s": "env steps / s",
}
"""The panels of one metric each: metrics.csv column -> title."""
REWARD_PANEL = "reward per step and its terms"
"""The last panel: `step_reward` and every `reward_*` column (the reward's terms), by name."""


def _points(rows: list[dict], key: str) -> list[tuple[float, float]]:
    pts = [(float(r["transitions"]), float(r[key])) for r in rows if r.get(key) not in (None, "")]
    return [(x, y) for x, y in pts if math.isfinite(y)]


def plot_training_curves(csv_path: str | Path, png_path: str | Path) -> Path:
    """Plot the PANELS columns of metrics.csv against env transitions, and the reward per step
    with each of its terms (the columns `step_reward` and `reward_*`) in one more panel.

    Uses a bare matplotlib Figure (no pyplot), so it never switches the
    backend of a notebook that is showing figures inline."""
    with Path(csv_path).open() as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        columns = list(reader.fieldnames or [])
    return plot_rows(rows, png_path, columns)


def plot_rows(rows: list[dict], png_path: str | Path, columns: list[str] | None = None) -> Path:
    """`plot_training_curves` of log rows already in memory (values as numbers or CSV strings);
    `columns` orders the reward terms (default: the keys of `rows` as they first appear). Safe in
    a background thread: it touches no pyplot state."""
    from matplotlib.figure import Figure

    if columns is None:
        columns = list(dict.fromkeys(key for row in rows for key in row))
    fig = Figure(figsize=(15, 10), layout="constrained")
    axes = list(fig.subplots(3, 3).ravel())
    for ax, (key, title) in zip(axes, PANELS.items()):
        pts = _points(rows, key)
        if pts:
            ax.plot(*zip(*pts), marker="." if len(pts) < 40 else None)
            if key == "eval_rmse_worst":
                ax.set_yscale("log")
        ax.set_title(title)
    ax = axes[len(PANELS)]
    for key in ["step_reward", *(c for c in columns if c.startswith("reward_"))]:
        pts = _points(rows, key)
        if pts:
            ax.plot(*zip(*pts), marker="." if len(pts) < 40 else None, label=key)
    if ax.lines:
        ax.legend(fontsize="small")
    ax.set_title(REWARD_PANEL)
    for ax in axes:
        ax.set_xlabel("env transitions")
        ax.grid(alpha=0.3)
    fig.savefig(png_path, dpi=100)
    return Path(png_path)
