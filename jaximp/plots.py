"""The original's six standard figures, and a 3D path plot, as matplotlib figures.

Never imported by the numerical core. Each function takes a :class:`jaximp.Result` (NumPy or
JAX arrays) and returns a ``matplotlib.figure.Figure``; :func:`save_standard_figures` writes all
of them as PNG files named ``1-1_pose.png`` ... ``2-3_gains_force.png`` and ``3d_path.png``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
# Figures made directly, not through pyplot: importing sets no backend and opens no window, and a
# sweep's figures are freed with their references (display them in a notebook, or savefig).
from matplotlib.figure import Figure

POSE_LABELS = ["x (m)", "y (m)", "z (m)", "roll (deg)", "pitch (deg)", "yaw (deg)"]
TWIST_LABELS = ["vx (m/s)", "vy (m/s)", "vz (m/s)", "wx (rad/s)", "wy (rad/s)", "wz (rad/s)"]


def _np(result):
    return result.numpy() if hasattr(result, "numpy") else result


def _angles_deg(pose):
    """Pose with unwrapped angles in degrees (roll near +-pi would otherwise jump)."""
    out = np.array(pose, dtype=float)
    out[:, 3:] = np.degrees(np.unwrap(out[:, 3:], axis=0))
    return out


def _grid(title, rows, cols, figsize=(12, 7)):
    fig = Figure(figsize=figsize)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    fig.suptitle(title)
    return fig, axes


def _desired_vs_actual(title, time, desired, actual, labels):
    fig, axes = _grid(title, 2, 3)
    for i, ax in enumerate(axes.flat):
        ax.plot(time, desired[:, i], "--", label="desired")
        ax.plot(time, actual[:, i], label="actual")
        ax.set_ylabel(labels[i])
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend()
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.tight_layout()
    return fig


def pose(result):
    """1-1: desired vs actual end-effector pose."""
    r = _np(result)
    return _desired_vs_actual("1-1 End-effector pose: desired vs actual", r.time, _angles_deg(r.x_d), _angles_deg(r.x), POSE_LABELS)


def pose_error(result):
    """1-2: position error (mm) and orientation error (deg), log map components."""
    r = _np(result)
    fig, axes = _grid("1-2 Pose error e = [p_d - p; log(R_d R^T)]", 2, 1, figsize=(10, 6))
    for i, name in enumerate("xyz"):
        axes[0, 0].plot(r.time, 1e3 * r.e[:, i], label=f"e_{name}")
        axes[1, 0].plot(r.time, np.degrees(r.e[:, 3 + i]), label=f"e_r{name}")
    axes[0, 0].set_ylabel("position error (mm)")
    axes[1, 0].set_ylabel("orientation error (deg)")
    axes[1, 0].set_xlabel("time (s)")
    for ax in axes.flat:
        ax.legend(loc="upper right")
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def joints(result):
    """1-3: joint angles and velocities."""
    r = _np(result)
    fig, axes = _grid("1-3 Joint angles and velocities", 2, 1, figsize=(10, 6))
    for j in range(r.q.shape[1]):
        axes[0, 0].plot(r.time, np.degrees(r.q[:, j]), label=f"q{j + 1}")
        axes[1, 0].plot(r.time, np.degrees(r.dq[:, j]), label=f"dq{j + 1}")
    axes[0, 0].set_ylabel("joint angle (deg)")
    axes[1, 0].set_ylabel("joint velocity (deg/s)")
    axes[1, 0].set_xlabel("time (s)")
    for ax in axes.flat:
        ax.legend(loc="upper right", ncol=3, fontsize=8)
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def torques(result):
    """2-1: joint torques with the motor limits drawn."""
    r = _np(result)
    nv = r.tau.shape[1]
    cols = min(nv, 3)
    rows = int(np.ceil(nv / cols))
    fig, axes = _grid("2-1 Joint torques (dashed: motor limits)", rows, cols)
    for j, ax in enumerate(axes.flat):
        if j >= nv:
            ax.set_visible(False)
            continue
        ax.plot(r.time, r.tau[:, j])
        if np.isfinite(r.tau_limit[j]):
            for s in (-1, 1):
                ax.axhline(s * r.tau_limit[j], color="r", ls="--", lw=0.8)
        ax.set_ylabel(f"tau{j + 1} (N m)")
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.tight_layout()
    return fig


def velocity(result):
    """2-2: end-effector twist, desired vs actual."""
    r = _np(result)
    return _desired_vs_actual("2-2 End-effector velocity: desired vs actual", r.time, r.dx_d, r.dx, TWIST_LABELS)


def gains_and_force(result, gains):
    """2-3: the K and B settings (bars) and F_ext over time with F_d."""
    r = _np(result)
    K, B = (np.asarray(m) for m in gains.matrices())
    F_d = np.asarray(gains.F_d)
    fig = Figure(figsize=(12, 7))
    fig.suptitle("2-3 Impedance settings and external wrench")
    names = ["x", "y", "z", "rx", "ry", "rz"]
    for k, (mat, title) in enumerate([(K, "stiffness K (N/m, N m/rad)"), (B, "damping B (N s/m, N m s/rad)")]):
        ax = fig.add_subplot(2, 2, k + 1)
        ax.bar(names, np.diag(mat))
        ax.set_yscale("log")
        ax.set_title(title)
        ax.grid(True, alpha=0.3, axis="y")
    ax = fig.add_subplot(2, 1, 2)
    for i in range(3):
        line = ax.plot(r.time, r.F_ext[:, i], label=f"F_ext {names[i]}")[0]
        if F_d[i] != 0:
            ax.axhline(-F_d[i], color=line.get_color(), ls="--", lw=0.8, label=f"-F_d {names[i]}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("force on end effector (N)")
    ax.legend(loc="upper right", ncol=3, fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def path_3d(result, arrow_every: int = 250):
    """End-effector path in 3D, desired and actual, with the external force drawn as arrows."""
    r = _np(result)
    fig = Figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*r.x_d[:, :3].T, "--", label="desired")
    ax.plot(*r.x[:, :3].T, label="actual")
    idx = np.arange(0, len(r.time), arrow_every)
    F = r.F_ext[idx, :3]
    scale = 0.1 / max(np.abs(F).max(), 1e-9)
    if np.abs(F).max() > 0:
        ax.quiver(*r.x[idx, :3].T, *(F * scale).T, color="r", label="F_ext (0.1 m = max)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    # Equal scales on the three axes: a 0.2 m move in x next to millimetres in y and z would
    # otherwise be stretched into a shape it does not have.
    points = np.concatenate([r.x_d[:, :3], r.x[:, :3]])
    centre = 0.5 * (points.min(0) + points.max(0))
    half = max(0.5 * float(np.max(points.max(0) - points.min(0))), 1e-3)
    ax.set(xlim=(centre[0] - half, centre[0] + half), ylim=(centre[1] - half, centre[1] + half),
           zlim=(centre[2] - half, centre[2] + half))
    ax.set_box_aspect((1, 1, 1))
    ax.set_title("End-effector path")
    ax.legend()
    fig.tight_layout()
    return fig


def sweep_heatmaps(table, K_values, B_values, K_label="K scale", B_label="B scale"):
    """RMS position error, peak torque and the diverged region over a K x B grid (K outer, B
    inner, as :func:`jaximp.sampling.grid` orders it).

    Example:
      >>> sweep_heatmaps(table, K_factors, B_factors).savefig("heatmap.png")   # doctest: +SKIP
    """
    nK, nB = len(K_values), len(B_values)
    div = np.asarray(table.diverged).reshape(nK, nB)
    fig = Figure(figsize=(16, 4.8))
    axes = fig.subplots(1, 3)
    panels = [
        (np.asarray(table.metrics["rms_position_error"]).reshape(nK, nB) * 1e3, "RMS position error (mm)", True),
        (np.asarray(table.metrics["peak_torque"]).reshape(nK, nB), "peak joint torque (N m)", True),
        (div.astype(float), "diverged (1) / stable (0)", False),
    ]
    extent = [np.log10(B_values[0]), np.log10(B_values[-1]), np.log10(K_values[0]), np.log10(K_values[-1])]
    for ax, (data, title, log) in zip(axes, panels):
        shown = np.where(div, np.nan, data) if log else data
        # The stability map keeps its 0/1 scale even when every setting is stable.
        limits = {} if log else {"vmin": 0.0, "vmax": 1.0}
        img = ax.imshow(np.log10(shown) if log else shown, origin="lower", aspect="auto", extent=extent, cmap="viridis", **limits)
        cbar = fig.colorbar(img, ax=ax)
        cbar.set_label(f"log10 {title}" if log else title)
        ax.set_xlabel(f"log10 {B_label}")
        ax.set_ylabel(f"log10 {K_label}")
        ax.set_title(title)
    fig.suptitle(f"Sweep of {nK * nB} K x B settings (white: diverged)")
    fig.tight_layout()
    return fig


def pareto_front(table, x="rms_torque", y="rms_position_error"):
    """Error against effort for every stable setting, the Pareto-optimal ones highlighted.

    Example:
      >>> pareto_front(table).savefig("pareto.png")   # doctest: +SKIP
    """
    stable = ~np.asarray(table.diverged)
    xs, ys = np.asarray(table.metrics[x])[stable], np.asarray(table.metrics[y])[stable]
    order = np.argsort(xs)
    front = order[ys[order] <= np.minimum.accumulate(ys[order])]
    fig = Figure(figsize=(7, 5))
    ax = fig.subplots()
    ax.loglog(xs, ys * 1e3, ".", color="0.7", ms=3, label="settings")
    ax.loglog(xs[front], ys[front] * 1e3, "o-", color="C3", ms=4, label="Pareto front")
    ax.set_xlabel(f"{x} (N m)")
    ax.set_ylabel(f"{y} (mm)")
    ax.set_title("Tracking error vs control effort")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    return fig


def loss_curve(tuned):
    """Tuning loss per step (log scale) and, for gradient descent, the gradient norm.

    Example:
      >>> loss_curve(tune(sc, sc.gains, steps=50))   # doctest: +SKIP
    """
    fig = Figure(figsize=(8, 4.5))
    ax = fig.subplots()
    ax.semilogy(np.arange(1, tuned.steps + 1), tuned.loss_history, label="loss")
    ax.semilogy(np.arange(1, tuned.steps + 1), np.minimum.accumulate(tuned.loss_history), "--", label="best so far")
    if tuned.grad_norm_history is not None:
        ax2 = ax.twinx()
        ax2.semilogy(np.arange(1, tuned.steps + 1), tuned.grad_norm_history, color="0.6", lw=0.8, label="|gradient|")
        ax2.set_ylabel("gradient norm")
    unit = {"cmaes": "generation", "gradient": "step", "cmaes+gradient": "CMA-ES generation, then gradient step"}[tuned.method]
    ax.set_xlabel(unit)
    ax.set_ylabel({"cmaes": "loss of the generation's best", "gradient": "loss", "cmaes+gradient": "loss of the best candidate or start"}[tuned.method])
    ax.set_title(f"Gain tuning ({tuned.method}): loss per {'step' if tuned.method == 'cmaes+gradient' else unit}")
    ax.legend(loc="upper right")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def gain_history(tuned):
    """Diagonal K and B per tuning step."""
    fig = Figure(figsize=(12, 4.5))
    axes = fig.subplots(1, 2)
    names = ["x", "y", "z", "rx", "ry", "rz"]
    for ax, hist, title in ((axes[0], tuned.K_history, "stiffness K (N/m, N m/rad)"), (axes[1], tuned.B_history, "damping B (N s/m, N m s/rad)")):
        for i in range(6):
            ax.semilogy(np.arange(1, tuned.steps + 1), hist[:, i], label=names[i])
        ax.set_title(title)
        ax.set_xlabel("step")
        ax.grid(True, alpha=0.3)
        ax.legend(ncol=2, fontsize=8)
    fig.suptitle("Gain trajectories during tuning")
    fig.tight_layout()
    return fig


def before_after(before, after):
    """Position error norm and joint torques with the initial and the tuned gains."""
    b, a = _np(before), _np(after)
    fig = Figure(figsize=(10, 6.5))
    axes = fig.subplots(2, 1, sharex=True)
    axes[0].semilogy(b.time, 1e3 * np.linalg.norm(b.e[:, :3], axis=1) + 1e-9, label="before")
    axes[0].semilogy(a.time, 1e3 * np.linalg.norm(a.e[:, :3], axis=1) + 1e-9, label="after")
    axes[0].set_ylabel("|position error| (mm)")
    axes[0].legend()
    for j in range(a.tau.shape[1]):
        axes[1].plot(a.time, a.tau[:, j] / a.tau_limit[j], label=f"tau{j + 1}")
    axes[1].axhline(1, color="r", ls="--", lw=0.8)
    axes[1].axhline(-1, color="r", ls="--", lw=0.8)
    axes[1].set_ylabel("tuned torque / limit")
    axes[1].set_xlabel("time (s)")
    axes[1].legend(ncol=6, fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle("Tracking before and after tuning")
    fig.tight_layout()
    return fig


def save_standard_figures(result, gains, out_dir, dpi: int = 100) -> list[Path]:
    """Write the six figures and the 3D path as PNGs into ``out_dir``; returns the paths.

    Example:
      >>> save_standard_figures(result, gains, "figures/")   # doctest: +SKIP
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures = {
        "1-1_pose": pose(result),
        "1-2_pose_error": pose_error(result),
        "1-3_joints": joints(result),
        "2-1_torques": torques(result),
        "2-2_velocity": velocity(result),
        "2-3_gains_force": gains_and_force(result, gains),
        "3d_path": path_3d(result),
    }
    paths = []
    for name, fig in figures.items():
        path = out / f"{name}.png"
        fig.savefig(path, dpi=dpi)
        paths.append(path)
    return paths
