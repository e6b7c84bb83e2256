"""Counting what JAX traces and XLA compiles, to check that a call reuses its programs."""

import contextlib
import threading

import jax

import jaximp


@contextlib.contextmanager
def compilations():
    """The trace and compile events (their names) of this block, as a list filled in as they
    come; events of the gradient compile thread that ``tune(method="cmaes+gradient")`` leaves
    running are not counted."""
    events = []

    def listen(event, seconds, **kw):
        if ("jaxpr_trace" in event or "backend_compile" in event) and threading.current_thread().name != jaximp.tuning.COMPILE_THREAD:
            events.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield events
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
