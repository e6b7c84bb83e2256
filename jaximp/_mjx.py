"""MJX, imported once and quietly.

``mujoco.mjx`` prints "Failed to import warp" to stdout when the optional Warp backend is absent,
which would pollute the CLI's output; jaximp only uses the JAX backend.
"""

import contextlib
import io

with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

__all__ = ["mjx"]
