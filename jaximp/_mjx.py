"""MJX, imported once and quietly, and a trace-safe ``put_model``.

``mujoco.mjx`` prints "Failed to import warp" to stdout when the optional Warp backend is absent,
which would pollute the CLI's output; jaximp only uses the JAX backend.
"""

import contextlib
import io

import jax

from jaximp.errors import JaximpError

with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx


def put_model(mj_model) -> "mjx.Model":
    """``mjx.put_model`` that builds concrete arrays even when first called inside a trace, so the
    result can be cached and reused across traces. The model goes to this process's first device:
    MJX's default, ``jax.devices()[0]``, belongs to process 0 under ``jax.distributed``."""
    with jax.ensure_compile_time_eval():
        try:
            return mjx.put_model(mj_model, device=jax.local_devices()[0])
        except NotImplementedError as exc:
            raise JaximpError(f"MJX cannot run this model ({exc} is not implemented in MJX); remove that "
                              "feature from the model, or use engine='chain' where the fast path covers it") from exc


__all__ = ["mjx", "put_model"]
