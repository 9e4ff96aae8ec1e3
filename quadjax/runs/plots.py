"""Training-curve figures (the paper's training figure) from a run's metrics.csv."""

from __future__ import annotations

import csv
import math
from pathlib import Path

__all__ = ["plot_training_curves"]

PANELS = [
    ("episode_return", "episode reward"),
    ("eval_return", "evaluation return"),
    ("eval_rmse_worst", "evaluation worst-seed rmse (m)"),
    ("alpha", "entropy temperature alpha"),
    ("q_loss", "Q loss"),
    ("actor_loss", "policy loss"),
    ("updates_per_s", "updates / s"),
    ("env_steps_per_s", "env steps / s"),
]


def plot_training_curves(csv_path: str | Path, png_path: str | Path) -> Path:
    """Plot the PANELS columns of metrics.csv against env transitions.

    Uses a bare matplotlib Figure (no pyplot), so it never switches the
    backend of a notebook that is showing figures inline."""
    from matplotlib.figure import Figure

    with Path(csv_path).open() as f:
        rows = list(csv.DictReader(f))
    fig = Figure(figsize=(17, 6.5), layout="constrained")
    axes = fig.subplots(2, 4)
    for ax, (key, title) in zip(axes.ravel(), PANELS):
        pts = [(float(r["transitions"]), float(r[key])) for r in rows if r.get(key) not in (None, "")]
        pts = [(x, y) for x, y in pts if math.isfinite(y)]
        if pts:
            ax.plot(*zip(*pts), marker="." if len(pts) < 40 else None)
            if key == "eval_rmse_worst":
                ax.set_yscale("log")
        ax.set_title(title)
        ax.set_xlabel("env transitions")
        ax.grid(alpha=0.3)
    fig.savefig(png_path, dpi=100)
    return Path(png_path)
