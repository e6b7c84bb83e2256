"""The command line: summaries, errors printed without a traceback, warm starts."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

import jaximp

from jaximp.cli import main
from jaximp.compile import CACHE_ENV


def test_info_prints_summary(capsys):
    assert main(["info", "puma560"]) == 0
    out = capsys.readouterr().out
    assert "6 joints, 6 motors" in out and "condition number at home" in out
    assert "q2     hinge      -45.0    225.0     186.4 N m     2.325        0         0" in out  # motor inertia by default
    assert "model integrator euler, timestep 0.001 s" in out


def test_info_reports_errors_without_traceback(capsys):
    assert main(["info", "no/such/arm.xml"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaximp info: error: no arm model at") and "Traceback" not in err


def test_simulate_writes_results_metrics_and_figures(tmp_path, capsys):
    import json

    import jaximp

    out = tmp_path / "run"
    assert main(["simulate", "--duration", "0.3", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "rms_position_error" in printed and "all signals agree in length" in printed
    assert "physics: serial-chain fast path, semi-implicit Euler at 1 ms; no contact; joint limits and equality constraints off" in printed
    for name in ("result.npz", "result.mat", "metrics.json", "gains.json", "health.txt", "1-1_pose.png", "1-2_pose_error.png",
                 "1-3_joints.png", "2-1_torques.png", "2-2_velocity.png", "2-3_gains_force.png", "3d_path.png"):
        assert (out / name).is_file(), name
    result = jaximp.load_result(out / "result.npz")
    assert result.q.shape == (301, 6)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["diverged"] is False and metrics["rms_position_error"] > 0
    # The gains file written is the format --gains reads.
    assert main(["simulate", "--duration", "0.3", "--out", str(tmp_path / "again"), "--gains", str(out / "gains.json")]) == 0


def test_simulate_option_errors_without_traceback(tmp_path, capsys):
    bad = tmp_path / "gains.json"
    bad.write_text('{"K": [1, 2, 3], "B": [1, 1, 1, 1, 1, 1]}')
    assert main(["simulate", "--gains", str(bad), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "jaximp simulate: error: K must be a (6,) diagonal" in err and "Traceback" not in err
    config = tmp_path / "config.toml"
    config.write_text('law = "full"\nstiffness = 3\n')
    assert main(["simulate", "--config", str(config)]) == 2
    assert "unknown keys ['stiffness']" in capsys.readouterr().err
    wrong = tmp_path / "gains2.json"
    wrong.write_text('{"K": [1, 1, 1, 1, 1, 1], "B": [1, 1, 1, 1, 1, 1], "M": 3}')
    assert main(["simulate", "--gains", str(wrong)]) == 2
    assert "must hold keys K, B and optionally F_d" in capsys.readouterr().err
    assert main(["tune", "--resume", "--out", str(tmp_path / "never")]) == 2
    assert "--resume: no saved run at" in capsys.readouterr().err


def test_tune_on_a_task_reports_its_held_out_draws(tmp_path, capsys):
    from jaximp import cli, tasks, tuning

    assert cli.TASK_NAMES == tuple(tasks.TASKS) and cli.TUNE_METHODS == tuning.METHODS
    assert cli.TUNE_LR == tuning.DEFAULT_LR and cli.TUNE_STARTS == tuning.DEFAULT_STARTS
    out = tmp_path / "task"
    assert main(["tune", "--task", "payload", "--duration", "0.2", "--steps", "3", "--population", "16", "--out", str(out)]) == 0
    history = json.loads((out / "history.json").read_text())
    assert history["held_out_loss_after"] < history["held_out_loss_before"]
    assert "unknown payload: mean loss on the 4 held-out draws" in capsys.readouterr().out
    assert main(["tune", "--task", "contact", "--K-max", "1e3", "--plant", "ideal", "--out", str(out)]) == 2
    assert "--K-max, --plant: --task contact brings its own" in capsys.readouterr().err


def test_tune_writes_gains_history_and_figures(tmp_path, capsys):
    import json

    out = tmp_path / "tuned"
    assert main(["tune", "--steps", "2", "--duration", "0.2", "--out", str(out)]) == 0
    gains = json.loads((out / "gains.json").read_text())
    assert set(gains) == {"K", "B", "F_d"} and len(gains["K"]) == 6
    history = json.loads((out / "history.json").read_text())
    assert history["steps"] == 2 and len(history["loss"]) == 2 and history["method"] == "cmaes"
    assert len(history["elapsed_s"]) == 2 and 0 < history["elapsed_s"][0] <= history["elapsed_s"][1] <= history["wall_time_s"]
    assert history["plant"] == "realistic"
    for name in ("tune_loss.png", "tune_gains.png", "tune_before_after.png"):
        assert (out / name).is_file()
    assert "RMS position error" in capsys.readouterr().out
    # --resume continues the saved run: one more step, the first two kept.
    assert main(["tune", "--steps", "3", "--duration", "0.2", "--out", str(out), "--resume"]) == 0
    resumed = json.loads((out / "history.json").read_text())
    assert resumed["steps"] == 3 and resumed["loss"][:2] == history["loss"]
    assert resumed["elapsed_s"][:2] == history["elapsed_s"] and resumed["elapsed_s"][2] >= history["elapsed_s"][1]
    # Gradient descent, from the CMA-ES result, stopped by a budget its first step spends; CMA-ES
    # refuses the gradient's options.
    grad_out = tmp_path / "grad"
    assert main(["tune", "--method", "gradient", "--steps", "50", "--time-budget", "1e-6", "--starts", "2", "--duration", "0.2",
                 "--plant", "ideal", "--gains", str(out / "gains.json"), "--out", str(grad_out)]) == 0
    grad_history = json.loads((grad_out / "history.json").read_text())
    assert len(grad_history["grad_norm"]) == 1 and len(grad_history["elapsed_s"]) == 1 and grad_history["plant"] == "ideal"
    # Its first step came after all of the budget: the note says why, and what to do.
    assert "note: the first step came after" in capsys.readouterr().out
    assert main(["tune", "--lr", "0.1", "--out", str(grad_out)]) == 2
    assert "--lr and --starts apply to --method gradient" in capsys.readouterr().err
    # jaximp simulate reads the tuned gains.
    assert main(["simulate", "--duration", "0.3", "--gains", str(out / "gains.json"), "--out", str(tmp_path / "sim")]) == 0
    # The before and after runs, side by side, titled by their names.
    import jaximp

    assert jaximp.load_result(out / "after.npz").q.shape == (201, 6)
    assert main(["animate", str(out / "before.npz"), str(out / "after.npz"), "--fps", "5", "--out", str(tmp_path / "ba.gif")]) == 0


def test_second_simulate_loads_its_programs_from_the_compilation_cache(tmp_path):
    """The CLI keeps compiled programs under $XDG_CACHE_HOME/jaximp: a second identical run finds
    every program there (it adds no entry), and --no-cache leaves the cache alone."""
    env = {k: v for k, v in os.environ.items() if k != CACHE_ENV and not k.startswith("JAX_")}  # not the suite's cache
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    cache = tmp_path / "cache" / "jaximp"

    def run(*extra):
        cmd = [sys.executable, "-m", "jaximp.cli", "simulate", "--duration", "0.2", "--out", str(tmp_path / "out"), *extra]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr[-2000:]

    run()
    first = sorted(p.name for p in cache.iterdir())
    assert len(first) >= 3
    run()
    assert sorted(p.name for p in cache.iterdir()) == first
    run("--duration", "0.25", "--no-cache")  # other shapes, compiled afresh and not kept
    assert sorted(p.name for p in cache.iterdir()) == first


def test_sweep_writes_table_figures_and_best_gains(tmp_path, capsys):
    import csv

    from jaximp.cli import read_gains

    out = tmp_path / "sweep"
    args = ["sweep", "--duration", "0.2", "--k-scale", "0.5", "2", "2", "--b-scale", "1", "1", "2", "--out", str(out)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "a 2 x 2 grid of K and B scales" in printed and "4 settings, 4 stable" in printed
    for name in ("sweep.csv", "sweep.npz", "heatmaps.png", "pareto.png", "gains.json"):
        assert (out / name).is_file(), name
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {float(r["K0"]) for r in rows} == {50.0, 200.0}
    best = min(rows, key=lambda r: float(r["rms_position_error"]))
    gains = read_gains(out / "gains.json")
    assert np.allclose(np.asarray(gains.K)[0], float(best["K0"]))
    # The best gains are what simulate --gains reads.
    assert main(["simulate", "--duration", "0.2", "--gains", str(out / "gains.json"), "--out", str(tmp_path / "sim")]) == 0
    # --resume finds the finished sweep and has nothing left to run.
    assert main(args + ["--resume"]) == 0
    assert main(["sweep", "--resume", "--out", str(tmp_path / "never")]) == 2
    assert "--resume: no saved sweep at" in capsys.readouterr().err
    assert main(["sweep", "--k-scale", "2", "1", "3", "--out", str(tmp_path / "bad")]) == 2
    assert "--k-scale takes LO HI N with 0 < LO <= HI" in capsys.readouterr().err


def test_gains_file_keeps_the_force_gains(tmp_path):
    from jaximp.cli import read_gains, write_gains

    gains = jaximp.Gains(K=[100] * 6, B=[10] * 6, F_d=[0, 0, -5, 0, 0, 0], force_kp=0.2, force_ki=[0, 0, 30, 0, 0, 0])
    write_gains(tmp_path / "gains.json", gains)
    back = read_gains(tmp_path / "gains.json")
    for name in ("K", "B", "F_d", "force_kp", "force_ki"):
        np.testing.assert_array_equal(getattr(back, name), getattr(gains, name))
    write_gains(tmp_path / "plain.json", jaximp.Gains(K=[100] * 6, B=[10] * 6))
    assert read_gains(tmp_path / "plain.json").force_kp is None


def test_sweep_latin_hypercube_skips_the_grid_figure(tmp_path, capsys):
    out = tmp_path / "lhs"
    assert main(["sweep", "--duration", "0.2", "--lhs", "4", "--out", str(out)]) == 0
    assert "a Latin hypercube of 4 settings" in capsys.readouterr().out
    assert (out / "pareto.png").is_file() and (out / "gains.json").is_file() and not (out / "heatmaps.png").exists()


def test_simulate_animate_and_the_animate_command(tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "run"
    assert main(["simulate", "--duration", "0.2", "--animate", "--out", str(out)]) == 0
    assert "move.gif" in capsys.readouterr().out
    with Image.open(out / "move.gif") as gif:
        assert gif.n_frames == 6  # 0.2 s at 25 frames per second, both ends
    pair = tmp_path / "pair.gif"
    assert main(["animate", str(out / "result.npz"), str(out / "result.npz"), "--fps", "10", "--out", str(pair)]) == 0
    with Image.open(pair) as gif:
        assert gif.n_frames == 3
    assert main(["animate", str(tmp_path / "missing.npz")]) == 2
    assert "jaximp animate: error:" in capsys.readouterr().err


def test_simulate_a_menagerie_style_arm_from_its_home(tmp_path, capsys):
    """A file as Menagerie ships it (position servos, servo-level joint damping, no site): the
    default move starts at its home keyframe, and --compensate-friction cancels the damping."""
    arm = Path(__file__).parent / "data" / "ur_like.xml"
    out = tmp_path / "ur"
    assert main(["simulate", "--arm", str(arm), "--ee-body", "wrist_3_link", "--duration", "1", "--law", "full",
                 "--compensate-friction", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert not metrics["diverged"] and metrics["rms_position_error"] < 1e-3
    result = jaximp.load_result(out / "result.npz")
    np.testing.assert_allclose(result.q[0], [-1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0], atol=1e-6)
    assert main(["info", str(arm), "--ee-body", "wrist_3_link", "--torque-limits", "1", "2", "3", "4", "5", "6"]) == 0
    assert "shoulder_pan_joint" in capsys.readouterr().out


def test_simulate_force_laws_from_the_command_line(tmp_path, capsys):
    """Admittance driving a file's own position servos, and the hybrid law in the tool frame with
    Khatib's motion law on the wall, each from its flags."""
    arm = Path(__file__).parent / "data" / "ur_like.xml"
    out = tmp_path / "keep"
    assert main(["simulate", "--arm", str(arm), "--ee-body", "wrist_3_link", "--actuators", "keep", "--law", "admittance",
                 "--duration", "1", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert not metrics["diverged"] and metrics["rms_position_error"] < 2.5e-3
    assert main(["simulate", "--arm", str(arm), "--ee-body", "wrist_3_link", "--actuators", "keep", "--duration", "0.1",
                 "--out", str(tmp_path / "jt")]) == 2
    assert "use law='admittance'" in capsys.readouterr().err
    out = tmp_path / "hybrid"
    assert main(["simulate", "--law", "hybrid", "--scene", "wall", "--force-frame", "tool", "--force-axes", "y",
                 "--motion-law", "full", "--duration", "1", "--out", str(out)]) == 0
    result = jaximp.load_result(out / "result.npz")
    np.testing.assert_allclose(np.asarray(result.F_ext)[-200:, 2], 10.0, rtol=0.05)
