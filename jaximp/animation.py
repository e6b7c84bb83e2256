"""Animations of runs: the arm drawn from its model over time, with the desired and actual
end-effector paths, the external force as an arrow and a time stamp.

Never imported by the numerical core. The drawing needs only matplotlib (3D axes) and Pillow (the
GIF writer), both installed with jaximp; ``.mp4`` needs ffmpeg on the PATH. With an OpenGL backend
(``MUJOCO_GL=egl`` or ``osmesa``), :func:`render` draws the frames with MuJoCo's own renderer.

Example:
  >>> anim = animate(result, arm)                       # doctest: +SKIP
  >>> save(anim, "move.gif")                           # doctest: +SKIP
  >>> show(animate([before, after], arm, titles=["before", "after"]))   # in a notebook  # doctest: +SKIP
"""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import matplotlib.animation as mpl_animation
import mujoco
import numpy as np
from matplotlib.figure import Figure  # not through pyplot: no backend set, no window (as jaximp.plots)

from jaximp.errors import JaximpError

SUFFIXES = (".gif", ".mp4")
# Box edges as pairs of corner indices (corners numbered by the bits of (x, y, z) signs).
_BOX_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]


def _runs(results) -> list:
    """A list of unbatched NumPy results from a result, a list of them, or a batched result (as
    ``sweep(keep="trajectories")`` returns)."""
    items = list(results) if isinstance(results, (list, tuple)) else [results]
    runs = []
    for r in items:
        r = r.numpy() if hasattr(r, "numpy") else r
        if np.ndim(r.q) == 3:
            runs += [type(r)(**{f: np.asarray(getattr(r, f))[i] for f in r.__dataclass_fields__}) for i in range(r.q.shape[0])]
        elif np.ndim(r.q) == 2:
            runs.append(r)
        else:
            raise JaximpError(f"a result to animate has q of shape (T, nv) or (B, T, nv), got {np.shape(r.q)}")
    if not runs:
        raise JaximpError("nothing to animate: pass a result or a list of results")
    return runs


def frame_indices(time, fps: float, speed: float = 1.0) -> np.ndarray:
    """Sample indices shown at ``fps`` frames per second when ``speed`` seconds of the run pass per
    second of animation: ``floor((t_end - t_0) fps / speed) + 1`` frames, the last at or before
    the run's end."""
    if not (fps > 0 and speed > 0):
        raise JaximpError(f"fps and speed must be positive, got fps={fps!r}, speed={speed!r}")
    time = np.asarray(time)
    n = int(np.floor((time[-1] - time[0]) * fps / speed + 1e-9)) + 1
    wanted = time[0] + np.arange(n) * speed / fps
    return np.minimum(np.searchsorted(time, wanted - 1e-9), len(time) - 1)


class _Geometry:
    """The arm's bodies and geoms posed by C MuJoCo's forward kinematics at a joint vector."""

    def __init__(self, arm):
        self.model = arm.mj_model
        self.data = mujoco.MjData(self.model)
        self.site = arm.ee_site_id
        m = self.model
        self.geoms = [g for g in range(m.ngeom) if m.geom_rgba[g, 3] > 0 and int(m.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_PLANE)]
        self.colors = [tuple(m.geom_rgba[g]) for g in self.geoms]

    def pose(self, q):
        self.data.qpos[: len(q)] = q
        mujoco.mj_kinematics(self.model, self.data)
        return self.data

    def segments(self, q):
        """``(chain (n, 3), [(kind, points, size)])``: the skeleton through the bodies' origins to
        the end-effector site, and each visible geom as a line (capsule, cylinder), a point
        (sphere, ellipsoid, mesh) or a wire box."""
        d = self.pose(q)
        m = self.model
        chain = np.vstack([d.xpos[1:], d.site_xpos[self.site]])
        shapes = []
        for g in self.geoms:
            pos, rot, size, kind = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g], int(m.geom_type[g])
            if kind in (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
                half = rot[:, 2] * size[1]
                shapes.append(("line", np.array([pos - half, pos + half]), size[0]))
            elif kind == int(mujoco.mjtGeom.mjGEOM_BOX):
                signs = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)]) * 2 - 1
                corners = pos + (signs * size[:3]) @ rot.T
                pts = np.concatenate([np.vstack([corners[a], corners[b], [np.nan] * 3]) for a, b in _BOX_EDGES])
                shapes.append(("wire", pts, 0.0))
            else:
                shapes.append(("point", pos[None], float(size[0])))
        return chain, shapes


def _bounds(runs, geometry):
    """A cube holding every run's paths and the arm at its first and last frames."""
    pts = [np.concatenate([r.x[:, :3], r.x_d[:, :3]]) for r in runs]
    for r in runs:
        for q in (r.q[0], r.q[-1]):
            chain, shapes = geometry.segments(q)
            pts += [chain] + [s[1][np.isfinite(s[1]).all(1)] for s in shapes]
    pts = np.concatenate(pts)
    centre = 0.5 * (pts.min(0) + pts.max(0))
    half = max(0.5 * float(np.max(pts.max(0) - pts.min(0))), 0.05) * 1.05
    return centre, half


def _plane(ax, wall, centre, half):
    """The wall as a translucent square through its point, spanning the panel."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    n = np.asarray(wall.normal, float) / np.linalg.norm(wall.normal)
    u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    origin = np.asarray(wall.point, float) + np.dot(centre - np.asarray(wall.point, float), u) * u + np.dot(centre - np.asarray(wall.point, float), v) * v
    corners = [origin + half * (a * u + b * v) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    ax.add_collection3d(Poly3DCollection([corners], color="C2", alpha=0.2))


def animate(results, arm, *, fps: float = 25.0, speed: float = 1.0, titles=None, force_scale: float | None = None,
            scene=None, dpi: int = 80, size: float = 5.0):
    """The arm moving through one or several runs, side by side.

    Args:
      results: a :class:`jaximp.Result`, a list of them (e.g. before and after tuning), or a
        batched result from ``sweep(keep="trajectories")``; all of the same arm.
      arm: the :class:`jaximp.Arm` they were run on (its MjModel gives the links and geoms).
      fps: frames per second; speed: seconds of the run per second of animation (0.5 = slow
        motion). The frame count is :func:`frame_indices`' (of the first run).
      titles: one per run (default "run 1", ...; none for a single run).
      force_scale: metres of arrow per newton of F_ext (default: the largest force is 0.1 m).
      scene: the :class:`jaximp.Wall` the runs touched, drawn as a translucent plane.
      dpi, size: figure resolution and the size of each panel (inches).

    Returns:
      a ``matplotlib.animation.FuncAnimation``: :func:`save` writes it, :func:`show` plays it in
      a notebook.
    """
    runs = _runs(results)
    nv = arm.mj_model.nq
    for r in runs:
        if r.q.shape[-1] != nv:
            raise JaximpError(f"a result has {r.q.shape[-1]} joints but {arm.name} has {nv}: pass the arm it was run on")
    if titles is not None and len(titles) != len(runs):
        raise JaximpError(f"titles: one per run ({len(runs)}), got {len(titles)}")
    titles = titles or ([None] if len(runs) == 1 else [f"run {i + 1}" for i in range(len(runs))])
    geometry = _Geometry(arm)
    frames = frame_indices(runs[0].time, fps, speed)
    centre, half = _bounds(runs, geometry)
    peak = max(float(np.abs(r.F_ext[:, :3]).max()) for r in runs)
    scale = force_scale if force_scale is not None else (0.1 / peak if peak > 0 else 0.0)

    # Line widths in points for a link's diameter in metres (the panel spans 2 half metres).
    points_per_m = 0.6 * size * 72 / (2 * half)
    fig = Figure(figsize=(size * len(runs), size), dpi=dpi)
    panels = []
    for i, (r, title) in enumerate(zip(runs, titles)):
        ax = fig.add_subplot(1, len(runs), i + 1, projection="3d")
        ax.set(xlim=(centre[0] - half, centre[0] + half), ylim=(centre[1] - half, centre[1] + half),
               zlim=(centre[2] - half, centre[2] + half), xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
        ax.set_box_aspect((1, 1, 1))
        if title:
            ax.set_title(title)
        if scene is not None:
            _plane(ax, scene, centre, half)
        ax.plot(*r.x_d[:, :3].T, "--", color="C0", lw=1, label="desired")
        chain, shapes = geometry.segments(r.q[0])
        artists = dict(
            actual=ax.plot([], [], [], color="C1", lw=1.5, label="actual")[0],
            chain=ax.plot(*chain.T, "-o", color="0.25", lw=2, ms=3)[0],
            shapes=[ax.plot(*pts.T, "-" if kind != "point" else "o", color=color, alpha=0.7, solid_capstyle="round",
                            lw=max(1.0, 2 * s * points_per_m) if kind == "line" else 1.0, ms=max(2.0, 2 * s * points_per_m))[0]
                    for (kind, pts, s), color in zip(shapes, geometry.colors)],
            clock=ax.text2D(0.02, 0.95, "", transform=ax.transAxes),
            arrow=None,
        )
        ax.legend(loc="upper right", fontsize=8)
        panels.append((ax, r, artists))
    fig.tight_layout()

    def draw(k):
        for ax, r, a in panels:
            i = min(frames[k], len(r.time) - 1)
            chain, shapes = geometry.segments(r.q[i])
            a["chain"].set_data_3d(*chain.T)
            for line, (_, pts, _) in zip(a["shapes"], shapes):
                line.set_data_3d(*pts.T)
            a["actual"].set_data_3d(*r.x[: i + 1, :3].T)
            a["clock"].set_text(f"t = {r.time[i]:.2f} s")
            if a["arrow"] is not None:
                a["arrow"].remove()
                a["arrow"] = None
            F = r.F_ext[i, :3]
            if scale and np.any(F):
                a["arrow"] = ax.quiver(*r.x[i, :3], *(F * scale), color="r")
        return []

    return mpl_animation.FuncAnimation(fig, draw, frames=len(frames), interval=1000.0 / fps, blit=False)


def save(anim, path, fps: float | None = None) -> Path:
    """Write an animation as ``.gif`` (Pillow) or ``.mp4`` (ffmpeg, when on the PATH)."""
    path = Path(path)
    fps = fps or 1000.0 / anim._interval
    if path.suffix == ".gif":
        writer = mpl_animation.PillowWriter(fps=fps)
    elif path.suffix == ".mp4":
        if shutil.which("ffmpeg") is None:
            raise JaximpError(f"writing {path.name} needs ffmpeg on the PATH; install it or write a .gif")
        writer = mpl_animation.FFMpegWriter(fps=fps)
    else:
        raise JaximpError(f"cannot write an animation as {path.suffix!r}; use one of {', '.join(SUFFIXES)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path, writer=writer)
    return path


def save_frame(anim, k: int, path, dpi: int | None = None) -> Path:
    """Write frame ``k`` of an animation as an image (e.g. ``.png``)."""
    anim._draw_frame(k)
    anim._fig.savefig(path, dpi=dpi or anim._fig.dpi)
    return Path(path)


def show(anim):
    """The animation as an inline player for a notebook (a JavaScript animation in HTML)."""
    html = anim.to_jshtml()
    try:
        from IPython.display import HTML
    except ImportError:
        return html
    return HTML(html)


def render(result, arm, path, *, fps: float = 25.0, speed: float = 1.0, width: int = 640, height: int = 480) -> Path:
    """Write a ``.gif`` of a run drawn by MuJoCo's renderer (needs OpenGL: ``MUJOCO_GL=egl`` or
    ``osmesa``); frames as in :func:`frame_indices`."""
    from PIL import Image

    (r,) = _runs(result)
    path = Path(path)
    if path.suffix != ".gif":
        raise JaximpError(f"MuJoCo's renderer writes .gif here, got {path.suffix!r}")
    model = arm.mj_model
    data = mujoco.MjData(model)
    try:
        with warnings.catch_warnings():  # GLFW warns before failing where there is no display
            warnings.simplefilter("ignore")
            renderer = mujoco.Renderer(model, height, width)
    except Exception as exc:  # no OpenGL context on this machine
        raise JaximpError(f"MuJoCo's renderer could not start ({exc}); set MUJOCO_GL=egl or osmesa where that "
                          "backend is installed, or draw with matplotlib (the default)") from exc
    images = []
    with renderer:
        for i in frame_indices(r.time, fps, speed):
            data.qpos[: r.q.shape[1]] = r.q[i]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data)
            images.append(Image.fromarray(renderer.render()))
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=1000.0 / fps, loop=0)
    return path
