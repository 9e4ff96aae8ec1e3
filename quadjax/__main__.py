"""`python -m quadjax COMMAND ...`: the same as the `quadjax` console script."""

import sys

from quadjax.cli import main

if __name__ == "__main__":
    sys.exit(main())
