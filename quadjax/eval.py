"""`python -m quadjax.eval`: evaluate a policy (the same as `quadjax eval`; see `quadjax.cli.eval`).

Kept at this path for the command and for the names notebooks use; the suite itself is
`quadjax.report.suite`, loading a policy `quadjax.runs.loading`."""

import sys

from quadjax.cli.eval import main
from quadjax.report.suite import run_suite, write_videos
from quadjax.rollout.evaluation import EvalError, check_policy
from quadjax.runs.loading import load_policy

__all__ = ["main", "run_suite", "write_videos", "load_policy", "EvalError", "check_policy"]

if __name__ == "__main__":
    sys.exit(main())
