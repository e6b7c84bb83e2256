"""Animations: frame counts, valid GIFs, side-by-side runs, clear errors, MuJoCo's renderer."""

import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

import jaximp
from jaximp import animation, scenario
from jaximp.errors import JaximpError


@pytest.fixture(scope="module")
def run():
    sc = scenario.default(duration=0.3)
    return sc.arm, jaximp.simulate(sc.arm, sc.reference, sc.gains).numpy()


def test_frame_indices_follow_fps_and_speed():
    time = np.arange(301) * 1e-3
    assert animation.frame_indices(time, 20).tolist() == [0, 50, 100, 150, 200, 250, 300]
    assert len(animation.frame_indices(time, 20, speed=0.5)) == 13
    with pytest.raises(JaximpError, match="fps and speed must be positive"):
        animation.frame_indices(time, 0)


def test_gif_of_a_short_run_has_the_expected_frames(run, tmp_path):
    arm, result = run
    path = animation.save(animation.animate(result, arm, fps=20), tmp_path / "move.gif")
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.n_frames == 7
        gif.seek(6)
        frame = np.asarray(gif.convert("RGB"))
    # Something is drawn: the last frame is not a blank canvas.
    assert frame.std() > 10


def test_runs_side_by_side_and_a_batched_sweep_result(run, tmp_path):
    arm, result = run
    anim = animation.animate([result, result], arm, fps=10, titles=["before", "after"])
    assert len(anim._fig.axes) == 2 and [ax.get_title() for ax in anim._fig.axes] == ["before", "after"]
    animation.save(anim, tmp_path / "pair.gif")
    with Image.open(tmp_path / "pair.gif") as gif:
        assert gif.n_frames == 4 and gif.size[0] > gif.size[1]
    batched = type(result)(**{f: np.stack([getattr(result, f)] * 3) for f in result.__dataclass_fields__})
    assert len(animation.animate(batched, arm, fps=10)._fig.axes) == 3


def test_animation_errors_name_the_problem(run, planar, tmp_path):
    arm, result = run
    with pytest.raises(JaximpError, match="has 6 joints but planar2 has 2"):
        animation.animate(result, planar)
    with pytest.raises(JaximpError, match="titles: one per run"):
        animation.animate([result, result], arm, titles=["only one"])
    anim = animation.animate(result, arm, fps=5)
    with pytest.raises(JaximpError, match="use one of .gif, .mp4"):
        animation.save(anim, tmp_path / "move.avi")


def test_notebook_player_is_html(run):
    arm, result = run
    html = animation.show(animation.animate(result, arm, fps=5))
    assert "<script" in getattr(html, "data", html)


def test_mujoco_renderer_writes_a_gif_or_says_what_it_needs(run, tmp_path):
    arm, result = run
    result.save(tmp_path / "result.npz")
    env = {**os.environ, "MUJOCO_GL": "egl"}
    out = tmp_path / "mj.gif"
    proc = subprocess.run([sys.executable, "-m", "jaximp.cli", "animate", str(tmp_path / "result.npz"), "--renderer", "mujoco",
                           "--fps", "10", "--out", str(out)], env=env, capture_output=True, text=True, timeout=300)
    if proc.returncode == 2 and "MuJoCo's renderer could not start" in proc.stderr:
        assert "MUJOCO_GL=egl or osmesa" in proc.stderr
        pytest.skip("no EGL on this machine")
    assert proc.returncode == 0, proc.stderr
    with Image.open(out) as gif:
        assert gif.n_frames == 4
