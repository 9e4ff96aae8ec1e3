"""The tracking card's figures for policy files: SPEC hover, circle_xy and saddle, 100 seeds, 40 s.

    python experiments/tracking/fly.py policies/tracking.npz RUN_DIR/refine2/refined_policy.npz

Prints one line per file (crashes, mean and worst-seed rmse per maneuver, through
quadjax.inference as another simulator would load the file) and, with `--json PATH`, writes
them as JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from quadjax.inference import Policy
from quadjax.rollout.evaluation import maneuver_metrics, run_maneuver

MANEUVERS = ("hover", "circle_xy", "saddle")


def fly(path: str, seeds: int = 100, duration_s: float = 40.0) -> dict[str, dict]:
    """Each maneuver's metrics for the policy file at `path`."""
    policy = Policy.load(path)
    return {m: maneuver_metrics(run_maneuver(policy, m, seeds, duration_s=duration_s), m) for m in MANEUVERS}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", help="policy .npz files (SPEC section 6)")
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--json", help="write the figures here as JSON")
    args = parser.parse_args()
    out = {}
    for path in args.files:
        out[path] = fly(path, args.seeds)
        print(path, "  ".join(f"{m}: {r['crashes']} crashes, rmse mean {r['rmse_mean']:.3f} "
                              f"worst {r['rmse_worst']:.3f} m" for m, r in out[path].items()), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
