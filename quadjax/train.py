"""`python -m quadjax.train`: train a policy (the same as `quadjax train`; see `quadjax.cli.train`).

Kept at this path for the command and for `from quadjax.train import train`; the host
training loop is `quadjax.runs.training`."""

import sys

from quadjax.cli.train import main
from quadjax.runs.training import TrainingDiverged, train

__all__ = ["main", "train", "TrainingDiverged"]

if __name__ == "__main__":
    sys.exit(main())
