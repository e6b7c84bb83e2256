"""Shared fixtures. Arms are loaded once per session so jitted functions (cached per arm) are
compiled once; ``x64`` switches float64 on for one test and back off afterwards. The command line's
persistent compilation cache stays off in tests (the tests that check it turn it on in a
subprocess), so in-process CLI calls neither write to the user's cache nor change the session.

Compiled programs are shared through a compilation cache of this run's own (a fresh folder, removed
at the end): most of the suite's time is XLA compiling, and the two workers, the notebooks' kernels,
the CLI's subprocesses and tests that build an arm or a loss afresh compile many of the same
programs."""

import os
import shutil
import tempfile

import jax
import pytest

import jaximp
from jaximp.compile import CACHE_ENV

os.environ[CACHE_ENV] = "1"
# JAX reads these at import, so subprocesses and notebook kernels inherit the run's cache.
RUN_CACHE = {"JAX_COMPILATION_CACHE_DIR": str, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": float,
             "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": int}


def pytest_configure(config):
    if not hasattr(config, "workerinput"):  # the controller (or a run without workers) makes the folder
        os.environ.update(JAX_COMPILATION_CACHE_DIR=tempfile.mkdtemp(prefix="jaximp-tests-cache-"),
                          JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.2", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1")
    # This process imported JAX before the folder was named: tell it directly.
    for name, kind in RUN_CACHE.items():
        jax.config.update(name.lower(), kind(os.environ[name]))


def pytest_unconfigure(config):
    if not hasattr(config, "workerinput"):
        shutil.rmtree(os.environ.pop("JAX_COMPILATION_CACHE_DIR"), ignore_errors=True)


@pytest.fixture(scope="session")
def puma():
    """The bare rigid bodies, as the independent references in puma_reference model them."""
    return jaximp.load_arm("puma560", armature=False)


@pytest.fixture(scope="session")
def planar():
    return jaximp.load_arm("planar2")


@pytest.fixture
def x64():
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", False)
