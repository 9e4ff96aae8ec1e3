"""The classical baseline: a relaxed-hover equilibrium of the three-rotor vehicle, linearised,
and an LQR controller around it (`BaselineController`); the reference the learned policies
are compared with in every report."""

from quadjax.baseline.controller import *  # noqa: F403
from quadjax.baseline.controller import __all__  # noqa: F401
