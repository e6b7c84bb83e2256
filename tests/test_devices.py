"""Importing jaximp changes no global JAX setting; the opt-in core split says when it is too late."""

import subprocess
import sys
import textwrap

import jax
import pytest

import jaximp
from jaximp.devices import use_cpu_cores


def test_import_changes_no_global_setting():
    script = textwrap.dedent(
        """
        import os
        import jax
        before = (jax.config.jax_enable_x64, jax.config.jax_num_cpu_devices, os.environ.get("XLA_FLAGS"))
        import jaximp
        after = (jax.config.jax_enable_x64, jax.config.jax_num_cpu_devices, os.environ.get("XLA_FLAGS"))
        assert before == after, (before, after)
        assert len(jax.devices()) == 1
        print("UNCHANGED")
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert "UNCHANGED" in out.stdout, out.stderr[-2000:]


def test_use_cpu_cores_before_and_after_jax_starts():
    script = "import jaximp, jax; n = jaximp.use_cpu_cores(2); print(n, len(jax.devices()))"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert out.stdout.split() == ["2", "2"], out.stderr[-2000:]
    jax.devices()  # this process has started JAX
    with pytest.raises(jaximp.JaximpError, match="too late to split the CPU into 2 devices"):
        use_cpu_cores(2)
