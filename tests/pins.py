"""Fixed-seed figures that a change of layout must leave bit for bit unchanged.

`python tests/pins.py` recomputes them under the tests' XLA settings and rewrites
tests/data/pins.json (`--default-xla`: under JAX's defaults, as a user's command runs);
tests/test_pins.py recomputes the hover checks and compares, tests/test_refine.py the short
run (whose files its refinement test reads too: one training run for both). The figures are
floats printed by repr, so "equal" means the same bits on this CPU."""

from __future__ import annotations

import csv
import json
import os
import sys
import tempfile
from pathlib import Path

PINS = Path(__file__).parent / "data" / "pins.json"
POLICIES = Path(__file__).resolve().parents[1] / "policies"
SHIPPED = ("paper_hover", "tracking", "robust")
SHORT_RUN = {
    "sac.num_envs": 8, "sac.buffer_size": 800, "run.chunk_steps": 20, "sac.updates_per_step": 2,
    "sac.batch_size": 16, "sac.learning_starts": 10, "run.total_steps": 40, "run.checkpoint_every": 1,
    "eval.every": 1, "eval.envs": 2, "sac.actor_hidden": (16, 16), "sac.critic_hidden": (16, 16, 16),
    "task.episode_length": 30, "run.tensorboard": False, "eval.seconds": 6.0, "refine.iterations": 4,
    "refine.chunk": 2, "refine.eval_every": 1, "refine.envs": 4, "refine.horizon": 5, "refine.transient_envs": 2,
    "refine.transient_horizon": 5,
    # Every evaluated iterate also written to refine_policies/ (tests/test_refine.py reads them from
    # this run); no figure depends on it.
    "refine.keep_evaluated": True,
    # The SAC recipe these figures were pinned with (one-step returns, plain critics, alpha from 0.1),
    # which the paper_hover preset has since left: the pin keeps proving that computation unchanged.
    "sac.n_step": 1, "sac.critic_layer_norm": False, "sac.init_alpha": 0.1, "eval.stop_on_pass": False,
}
"""A short SAC run with refinement, as dotted overrides of the paper_hover preset."""
HOVER_SEEDS = 4
"""Seeds of the pinned hover checks (the full check flies 100; 4 keep the test short)."""


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in row.items() if not _is_timing(k)} for row in csv.DictReader(f)]


def _is_timing(column: str) -> bool:
    """Wall-clock columns differ between runs; everything else is pinned."""
    return "per_s" in column or "time" in column or "seconds" in column


def short_run(run_dir: Path | None = None) -> dict:
    """The metrics and refinement rows of the short run (timings left out), trained into
    `run_dir` (kept, for a test to read the run's files) or a temporary directory."""
    from quadjax.agents.config import load_preset
    from quadjax.runs.training import train

    config = load_preset("paper_hover").with_overrides(SHORT_RUN)
    with tempfile.TemporaryDirectory() as tmp:
        run = train(config, run_dir=run_dir or Path(tmp) / "run", progress=False)
        return {"metrics": _rows(run / "metrics.csv"), "refine": _rows(run / "refine.csv")}


def hover_checks(seeds: int = HOVER_SEEDS) -> dict:
    """`hover_check` of every shipped policy (rmse figures as repr strings)."""
    from quadjax.inference import Policy
    from quadjax.rollout.evaluation import hover_check

    out = {}
    for name in SHIPPED:
        metrics = hover_check(Policy.load(POLICIES / f"{name}.npz"), seeds=seeds)
        out[name] = {k: repr(v) for k, v in sorted(metrics.items())}
    return out


def compute() -> dict:
    return {"short_run": short_run(), "hover_checks": hover_checks()}


if __name__ == "__main__":
    if "--default-xla" not in sys.argv:  # the tests' XLA settings (conftest.py), so the test compares like with like
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()
    figures = compute()
    PINS.write_text(json.dumps(figures, indent=1) + "\n")
    print(f"wrote {PINS}", file=sys.stderr)
