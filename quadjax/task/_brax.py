"""Brax's environment interface, imported without mujoco.mjx's notice about Warp.

Importing `brax.envs` imports `mujoco.mjx`, which prints "Failed to import warp: ..." and
"Failed to import mujoco_warp: ..." to stdout when the optional NVIDIA Warp backend is not
installed. quadjax does not use it, and those two lines would open the output of every
command (`--help` included). They are dropped; anything else printed is passed on.
"""

from __future__ import annotations

import contextlib
import io

_WARP_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")

_printed = io.StringIO()
with contextlib.redirect_stdout(_printed):
    from brax.envs.base import Env, State, Wrapper
    from brax.envs.wrappers.training import VmapWrapper
for _line in _printed.getvalue().splitlines():
    if not _line.startswith(_WARP_NOTICES):
        print(_line)

__all__ = ["Env", "State", "VmapWrapper", "Wrapper"]
