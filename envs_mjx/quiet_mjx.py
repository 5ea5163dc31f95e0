"""`mjx`, imported without the lines MJX prints when its optional Warp backend is absent."""

from __future__ import annotations

import contextlib
import io
import sys

_NOISE = ("Failed to import warp:", "Failed to import mujoco_warp:")

_printed = io.StringIO()
with contextlib.redirect_stdout(_printed):
    from mujoco import mjx  # noqa: E402
for _line in _printed.getvalue().splitlines():
    if not _line.startswith(_NOISE):
        print(_line, file=sys.stdout)

__all__ = ["mjx"]
