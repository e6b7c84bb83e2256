"""Figures: what they show, checked on their axes (no images compared)."""

import types

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

from jaximp import plots  # noqa: E402


def test_3d_path_has_equal_axis_scales():
    """A 0.2 m move along x with millimetre motion in y and z spans the same length on all axes."""
    t = np.linspace(0, 1, 101)
    x = np.zeros((101, 6))
    x[:, 0] = 0.45 + 0.2 * t
    x[:, 1] = -0.15 + 1e-3 * np.sin(6 * t)
    x[:, 2] = 0.5 + 2e-3 * t
    run = types.SimpleNamespace(time=t, x=x, x_d=x + 1e-4, F_ext=np.zeros((101, 6)))
    ax = plots.path_3d(run).axes[0]
    spans = [np.ptp(lim) for lim in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
    np.testing.assert_allclose(spans, spans[0])
    assert spans[0] >= 0.2
    assert ax.get_xlim()[0] <= 0.45 + 1e-9 and ax.get_xlim()[1] >= 0.65 - 1e-9


def test_importing_the_drawing_modules_leaves_the_users_backend_and_pyplot_alone():
    """A notebook's or desktop session's backend stays as the user set it, and jaximp's figures
    and animations are not pyplot's (no window, no double display, freed with their references)."""
    import subprocess
    import sys

    code = """
import matplotlib
matplotlib.use("svg")
import matplotlib.pyplot as plt
import numpy as np, types
from jaximp import animation, plots
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
t = np.linspace(0, 1, 11)
run = types.SimpleNamespace(time=t, x=np.zeros((11, 6)), x_d=np.zeros((11, 6)), F_ext=np.zeros((11, 6)))
figures = [plots.path_3d(run), plots.pose(run)]
assert plt.get_fignums() == [], plt.get_fignums()
print("OK")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.stdout.strip().endswith("OK"), out.stdout + out.stderr[-2000:]
