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
