"""Shared fixtures. Arms are loaded once per session so jitted functions (cached per arm) are
compiled once; ``x64`` switches float64 on for one test and back off afterwards. The command line's
persistent compilation cache stays off in tests (the tests that check it turn it on in a
subprocess), so in-process CLI calls neither write to the user's cache nor change the session."""

import os

import jax
import pytest

import jaximp
from jaximp.compile import CACHE_ENV

os.environ[CACHE_ENV] = "1"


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
