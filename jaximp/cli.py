"""The ``jaximp`` command line. Errors in options or inputs are printed without a traceback.

  jaximp info [ARM]            model summary
  jaximp simulate [options]    the original's scenario (or yours): results, metrics, figures
  jaximp tune [options]        tuning of K and B on the default scenario (CMA-ES, or gradient descent)
  jaximp sweep [options]       a K x B grid (or a Latin hypercube) of gain scales: table, figures, best gains
  jaximp animate RESULT.npz... the arm moving through one or several saved runs, as a GIF (or MP4)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

from jaximp.errors import JaximpError

CACHE_HELP = "compile from scratch: no persistent compilation cache (also: JAXIMP_NO_CACHE=1)"
SIMULATE_KEYS = {
    "arm", "law", "gains", "scene", "f_ext", "f_ext_wrench", "f_ext_t0", "f_ext_t1", "duration", "dt",
    "out", "start", "end", "saturation", "dead_zone", "delay", "x64", "armature", "substeps", "animate",
    "ee_site", "ee_body", "torque_limits", "compensate_friction", "actuators", "force_axes", "force_frame", "motion_law",
}
SWEEP_KEYS = {
    "arm", "armature", "law", "gains", "scene", "duration", "dt", "substeps", "saturation", "dead_zone", "delay",
    "k_scale", "b_scale", "lhs", "seed", "metric", "x64", "out", "ee_site", "ee_body", "torque_limits", "compensate_friction",
    "actuators", "force_axes", "force_frame", "motion_law",
}
AXES = ("x", "y", "z", "rx", "ry", "rz")


def _info(args) -> int:
    from jaximp.arm import load_arm
    from jaximp.info import summary

    print(summary(load_arm(args.arm, ee_site=args.ee_site, ee_body=args.ee_body, torque_limits=args.torque_limits,
                           actuators=args.actuators)))
    return 0


def read_gains(path):
    """Gains from a JSON file with keys ``K``, ``B`` and optionally ``F_d``, ``force_kp``,
    ``force_ki``, ``M_d`` (lists)."""
    from jaximp.control import GAIN_FIELDS, Gains

    path = Path(path)
    if not path.is_file():
        raise JaximpError(f"no gains file at {str(path)!r}")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise JaximpError(f"gains file {path} is not valid JSON: {exc}") from exc
    optional = GAIN_FIELDS[2:]
    if not isinstance(data, dict) or not {"K", "B"} <= set(data) or set(data) - {"K", "B", *optional}:
        keys = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise JaximpError(f"gains file {path} must hold keys K, B and optionally {', '.join(optional)}; got {keys}")
    return Gains(K=data["K"], B=data["B"], **{name: data.get(name) for name in optional})


def write_gains(path, gains) -> None:
    """Write ``gains`` as JSON (keys ``K``, ``B``, ``F_d`` and the laws' other gains if set, as lists),
    the format ``--gains`` reads."""
    import numpy as np

    from jaximp.control import GAIN_FIELDS

    data = {name: np.asarray(getattr(gains, name)).tolist() for name in GAIN_FIELDS if getattr(gains, name) is not None}
    Path(path).write_text(json.dumps(data, indent=2) + "\n")


def _read_config(path, known: set) -> dict:
    path = Path(path)
    if not path.is_file():
        raise JaximpError(f"no config file at {str(path)!r}")
    try:
        if path.suffix == ".toml":
            import tomllib

            data = tomllib.loads(path.read_text())
        else:
            data = json.loads(path.read_text())
    except Exception as exc:
        raise JaximpError(f"config file {path} could not be read: {exc}") from exc
    unknown = set(data) - known
    if unknown:
        raise JaximpError(f"config file {path} has unknown keys {sorted(unknown)}; known keys: {sorted(known)}")
    return data


def _precision(args) -> None:
    """float64 for this command when the user asked for it with --x64 (never at import)."""
    if args.x64:
        import jax

        jax.config.update("jax_enable_x64", True)


def _arm(args):
    from jaximp import scenario
    from jaximp.arm import load_arm

    if args.arm is None:
        return scenario.default_arm()
    return load_arm(args.arm, ee_site=args.ee_site, ee_body=args.ee_body, armature=True if args.armature else None,
                    torque_limits=args.torque_limits, actuators=getattr(args, "actuators", "replace"))


def _law_config(args):
    from jaximp.control import LawConfig

    return LawConfig(law=args.law, compensate_friction=args.compensate_friction,
                     force_axes=tuple(axis in args.force_axes for axis in AXES), force_frame=args.force_frame,
                     motion_law=args.motion_law)


def _scenario(args):
    from jaximp import scenario

    make = scenario.wall if args.scene == "wall" else scenario.default
    return make(_arm(args), args.duration, args.dt)


def _actuator(args):
    from jaximp.actuator import Actuator

    return Actuator(saturation=None if args.saturation == "none" else args.saturation, dead_zone=args.dead_zone, delay=args.delay)


def _simulate(args) -> int:
    _precision(args)
    import jax

    from jaximp import external, health_check, metrics, plots, scenario
    from jaximp.simulate import simulate
    from jaximp.trajectory import quintic

    sc = _scenario(args)
    arm = sc.arm
    reference, q0 = sc.reference, sc.q0
    if args.start is not None or args.end is not None:
        start, end, _ = scenario.endpoints(arm)
        reference, q0 = quintic(args.start or start, args.end or end, args.duration, args.dt), None
    gains = read_gains(args.gains) if args.gains else sc.gains
    f_ext = None
    if args.f_ext != "none":
        t1 = args.f_ext_t1 if args.f_ext == "ramp" else args.f_ext_t1 - args.f_ext_t0
        f_ext = external.PROFILES[args.f_ext](reference.time, args.f_ext_wrench, args.f_ext_t0, t1)
    act = _actuator(args)
    out = Path(args.out)
    from jaximp.engines import describe, make_engine

    print(f"jaximp simulate: {arm.name}, law {args.law}, {len(reference)} steps of {args.dt * 1e3:g} ms, scene {args.scene}")
    print(f"  physics: {describe(make_engine(arm, args.dt / args.substeps, sc.wall), sc.wall)}")
    start = time.perf_counter()
    result = simulate(arm, reference, gains, q0=q0, law=args.law, f_ext=f_ext, scene=sc.wall, actuator=act, dt=args.dt,
                      substeps=args.substeps, law_config=_law_config(args))
    result = jax.block_until_ready(result).numpy()
    elapsed = time.perf_counter() - start
    out.mkdir(parents=True, exist_ok=True)
    result.save(out / "result.npz")
    result.save(out / "result.mat")
    values = metrics.summary(result)
    if sc.wall is not None:
        values["contact_force_rms_error"] = float(metrics.contact_force_rms_error(result, gains.F_d))
    values["diverged"] = bool(result.diverged)
    values["wall_time_s"] = elapsed
    (out / "metrics.json").write_text(json.dumps(values, indent=2) + "\n")
    write_gains(out / "gains.json", gains)
    figures = plots.save_standard_figures(result, gains, out)
    written = "result.npz, result.mat, metrics.json, gains.json, health.txt"
    if args.animate:
        from jaximp import animation

        animation.save(animation.animate(result, arm, scene=sc.wall), out / "move.gif")
        written += ", move.gif"
    health = health_check(result)
    (out / "health.txt").write_text(health + "\n")
    print(health)
    print()
    for name, value in values.items():
        print(f"{name:<26}{value:.6g}" if isinstance(value, float) else f"{name:<26}{value}")
    print(f"\nwrote {written} and {len(figures)} figures to {out}/")
    return 1 if result.diverged else 0


# jaximp.tasks.TASKS's names, jaximp.tuning.METHODS and the gradient's defaults (DEFAULT_LR,
# DEFAULT_STARTS) for the help, here so that building the parser imports no JAX (a test checks them).
TASK_NAMES = ("free_space", "contact", "collision", "payload")
TUNE_METHODS = ("cmaes", "gradient", "cmaes+gradient")
TUNE_LR = 0.25
TUNE_STARTS = 8
# A gradient run whose first step came after this share of its time budget gets a note on why.
GRADIENT_WAIT_SHARE = 0.5


def _tune(args) -> int:
    _precision(args)
    import numpy as np

    from jaximp import metrics, optim, param, plots, scenario, tasks
    from jaximp.actuator import Actuator
    from jaximp.objectives import DEFAULT as objective_default
    from jaximp.tuning import tune

    task = None
    plant = args.plant or "realistic"  # a task's plant is realistic too
    if args.task:
        given = [flag for flag, value in (("--dt", args.dt), ("--K-max", args.K_max), ("--B-max", args.B_max),
                                          ("--orientation-weight", args.orientation_weight), ("--plant", args.plant))
                 if value is not None]
        if given:
            raise JaximpError(f"{', '.join(given)}: --task {args.task} brings its own control period, plant, box and objective")
        task = tasks.TASKS[args.task](**({} if args.duration is None else {"duration": args.duration}))
        scenarios, objective, actuator, box = task.train, task.objective, task.actuator, task.param
        sc = scenarios[0]
    else:
        default = lambda value, fallback: fallback if value is None else value  # noqa: E731
        sc = scenario.default(duration=default(args.duration, 5.0), dt=default(args.dt, 1e-3))
        # The realistic plant by default: on the ideal one stiffer is always better, so tuning runs
        # into the box's corner and a limp wrist costs nothing unless orientation counts (#14).
        scenarios = sc
        actuator = Actuator.realistic(sc.arm) if plant == "realistic" else None
        objective = dataclasses.replace(objective_default, orientation=default(args.orientation_weight, objective_default.orientation))
        box = param.Diagonal(K_bounds=(1.0, default(args.K_max, 1e5)), B_bounds=(0.01, default(args.B_max, 1e4)))
    gains0 = read_gains(args.gains) if args.gains else sc.gains
    if args.method == "cmaes" and (args.lr is not None or args.starts is not None):
        raise JaximpError("--lr and --starts apply to --method gradient or cmaes+gradient; CMA-ES takes --population")
    if args.method == "gradient" and args.population is not None:
        raise JaximpError("--population applies to --method cmaes or cmaes+gradient")
    optimizer = None  # tune's default
    if args.lr is not None:
        optimizer = optim.chain(optim.clip_by_global_norm(100.0), optim.adam(optim.cosine(args.lr, args.steps, 0.05)))
    on = (f"task {args.task} ({len(task.train)} scenarios, {len(task.held_out)} held out)" if task else
          f"the default scenario, {plant} plant")
    print(f"jaximp tune: {sc.arm.name} on {on}, law {args.law}, {len(sc.reference)} steps per rollout, {args.method}, "
          f"{args.steps} steps")
    out = Path(args.out)
    state = out / "tune_state.npz"
    if state.exists() and not args.resume:
        state.unlink()  # a fresh run; --resume keeps it
    elif args.resume and not state.exists():
        raise JaximpError(f"--resume: no saved run at {state}")
    result = tune(scenarios, gains0, method=args.method, objective=objective, steps=args.steps, optimizer=optimizer,
                  law=args.law, param=box, actuator=actuator, patience=args.patience, time_budget=args.time_budget,
                  progress=True, save_to=state,
                  substeps=args.substeps, starts=args.starts, population=args.population)
    out.mkdir(parents=True, exist_ok=True)
    write_gains(out / "gains.json", result.gains)
    before, after = float(metrics.rms_position_error(result.before)), float(metrics.rms_position_error(result.after))
    history = {
        "method": result.method, "plant": plant, "loss": result.loss_history.tolist(),
        # null for a cmaes+gradient run's CMA-ES generations (NaN is not JSON)
        "grad_norm": None if result.grad_norm_history is None else [None if np.isnan(v) else v for v in result.grad_norm_history.tolist()],
        "K": result.K_history.tolist(), "B": result.B_history.tolist(), "steps": result.steps,
        "rollouts": result.rollouts, "wall_time_s": result.wall_time, "nonfinite_gradients": result.nonfinite_gradients, "restarts": result.restarts,
        # seconds into the run at each step (null where a resumed run's older file had none)
        "elapsed_s": [None if np.isnan(v) else v for v in result.time_history.tolist()],
        "rms_position_error_before_m": before, "rms_position_error_after_m": after,
        "peak_torque_over_limit_after": float(np.max(np.abs(result.after.tau) / result.after.tau_limit)),
    }
    if task:
        # The tuned gains on draws they were not tuned on, scored as tune scores.
        options = dict(law=args.law, substeps=args.substeps)
        history["held_out_loss_before"] = float(task.evaluate(gains0, **options).mean())
        history["held_out_loss_after"] = float(task.evaluate(result.gains, **options).mean())
        print(f"{task.name}: mean loss on the {len(task.held_out)} held-out draws {history['held_out_loss_before']:.4g} -> "
              f"{history['held_out_loss_after']:.4g}")
    (out / "history.json").write_text(json.dumps(history, indent=2) + "\n")
    for name, fig in (("tune_loss", plots.loss_curve(result)), ("tune_gains", plots.gain_history(result)),
                      ("tune_before_after", plots.before_after(result.before, result.after))):
        fig.savefig(out / f"{name}.png", dpi=100)
    result.before.save(out / "before.npz")
    result.after.save(out / "after.npz")
    print(f"RMS position error {before * 1e3:.4g} mm -> {after * 1e3:.4g} mm in {result.steps} steps ({result.wall_time:.1f} s)")
    first = float(result.time_history[0])
    if args.method == "gradient" and args.time_budget and first > GRADIENT_WAIT_SHARE * args.time_budget:
        print(f"note: the first step came after {first:.1f} s of the {args.time_budget:g} s budget, most of it tracing and "
              "compiling the gradient step; " + ("the persistent cache now holds it, so the same command again starts sooner"
                                                 if _cache_on(args) else "without --no-cache the same command again would start sooner")
              + "; --method cmaes (the default) starts within seconds")
    print(f"wrote gains.json, history.json, tune_state.npz, before.npz, after.npz and 3 figures to {out}/ "
          f"(jaximp animate {out}/before.npz {out}/after.npz shows them side by side)")
    return 0


def _sweep(args) -> int:
    _precision(args)
    import numpy as np

    from jaximp import plots, sampling
    from jaximp.control import Gains
    from jaximp.sweeping import sweep

    sc = _scenario(args)
    base = read_gains(args.gains) if args.gains else sc.gains
    K0, B0 = (np.diagonal(np.asarray(m)) for m in base.matrices())
    (k_lo, k_hi, k_n), (b_lo, b_hi, b_n) = args.k_scale, args.b_scale
    for name, (lo, hi, n) in (("--k-scale", args.k_scale), ("--b-scale", args.b_scale)):
        if not (0 < lo <= hi and n >= 1 and n == int(n)):
            raise JaximpError(f"{name} takes LO HI N with 0 < LO <= HI and a whole N >= 1, got {lo:g} {hi:g} {n:g}")
    if args.lhs:
        settings = sampling.latin_hypercube(args.lhs, np.outer(K0, [k_lo, k_hi]), np.outer(B0, [b_lo, b_hi]), seed=args.seed, F_d=base.F_d)
        design = f"a Latin hypercube of {args.lhs} settings"
    else:
        k_factors, b_factors = np.geomspace(k_lo, k_hi, int(k_n)), np.geomspace(b_lo, b_hi, int(b_n))
        settings = sampling.scaled_grid(K0, B0, k_factors, b_factors, F_d=base.F_d)
        design = f"a {int(k_n)} x {int(b_n)} grid of K and B scales"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    state = out / "sweep.npz"
    if state.exists() and not args.resume:
        state.unlink()  # a fresh run; --resume continues it
    elif args.resume and not state.exists():
        raise JaximpError(f"--resume: no saved sweep at {state}")
    print(f"jaximp sweep: {sc.arm.name}, law {args.law}, scene {args.scene}, {design}, {len(sc.reference)} steps each")
    table = sweep(sc.arm, sc.reference, settings, q0=sc.q0, law=args.law, scene=sc.wall, actuator=_actuator(args), dt=args.dt,
                  substeps=args.substeps, law_config=_law_config(args), progress=True, save_to=state)
    table.save(out / "sweep.csv")
    written = ["sweep.csv", "sweep.npz", "pareto.png"]
    plots.pareto_front(table, y=args.metric).savefig(out / "pareto.png", dpi=90)
    if not args.lhs:
        plots.sweep_heatmaps(table, k_factors, b_factors).savefig(out / "heatmaps.png", dpi=90)
        written.append("heatmaps.png")
    stable = int((~table.diverged).sum())
    print(f"{len(table)} settings, {stable} stable, {len(table) - stable} diverged, {table.wall_time:.1f} s")
    if stable:
        best = table.best(args.metric)
        # The sampled matrices are diagonal: written as diagonals, as a user would type them.
        K, B = (np.diagonal(np.asarray(m)[best]) for m in table.gains.matrices())
        write_gains(out / "gains.json", Gains(K=K, B=B, F_d=base.F_d))
        written.append("gains.json")
        short = lambda v: "[" + ", ".join(f"{x:.4g}" for x in v) + "]"  # noqa: E731
        print(f"best {args.metric}: {table.metrics[args.metric][best]:.6g} at K = {short(K)}, B = {short(B)}")
    print(f"wrote {', '.join(written)} to {out}/")
    return 0 if stable else 1


def _animate(args) -> int:
    from jaximp import animation
    from jaximp.result import load_result

    arm = _arm(args)
    results = [load_result(p) for p in args.results]
    # Default titles: the files' names (before.npz, after.npz), or their folders' where the names are alike.
    stems = [Path(p).stem for p in args.results]
    titles = args.titles or ((stems if len(set(stems)) == len(stems) else [Path(p).parent.name for p in args.results])
                             if len(results) > 1 else None)
    out = Path(args.out)
    if args.renderer == "mujoco":
        if len(results) > 1:
            raise JaximpError("--renderer mujoco draws one run; pass one result")
        animation.render(results[0], arm, out, fps=args.fps, speed=args.speed)
    else:
        animation.save(animation.animate(results, arm, fps=args.fps, speed=args.speed, titles=titles), out)
    print(f"wrote {out}")
    return 0


def _floats6(text: str):
    values = [float(v) for v in text.replace(",", " ").split()]
    if len(values) != 6:
        raise argparse.ArgumentTypeError(f"expected 6 numbers, got {len(values)}: {text!r}")
    return values


def _run_options(parser, gains_help: str) -> None:
    """The options of a closed-loop run that ``simulate`` and ``sweep`` share."""
    parser.add_argument("--config", help="TOML or JSON file holding any of these options (command line wins)")
    parser.add_argument("--arm", help="MJCF/URDF file or bundled name (default: PUMA 560 with motor inertia)")
    parser.add_argument("--armature", action="store_true",
                        help="with --arm: require the model's jaximp_armature (used by default where the file has it)")
    parser.add_argument("--ee-site", default="ee", help="with --arm: end-effector site name (default ee)")
    parser.add_argument("--ee-body", help="with --arm: end-effector body/link name, instead of a site")
    parser.add_argument("--torque-limits", type=float, nargs="+", metavar="N_M", help="with --arm: joint torque limits (N m)")
    parser.add_argument("--compensate-friction", action="store_true",
                        help="cancel the model's joint damping and friction loss in the law (Menagerie arms' servo damping)")
    parser.add_argument("--actuators", choices=["replace", "keep"], default="replace",
                        help="with --arm: replace the file's position servos by torque motors (default), or keep them "
                             "for --law admittance to drive")
    parser.add_argument("--law", choices=["jt", "full", "hybrid", "admittance"], default="jt",
                        help="jt, full (impedance), hybrid (force control on --force-axes, impedance on the others) or admittance")
    parser.add_argument("--force-axes", nargs="+", choices=AXES, default=["z"], metavar="AXIS",
                        help="--law hybrid: the force-controlled axes, of x y z rx ry rz (default z)")
    parser.add_argument("--force-frame", choices=["base", "tool"], default="base",
                        help="--law hybrid: the frame of --force-axes (default base)")
    parser.add_argument("--motion-law", choices=["jt", "full"], default="jt",
                        help="--law hybrid: impedance on the motion axes, jt or full (Khatib's operational-space form)")
    parser.add_argument("--gains", help=gains_help)
    parser.add_argument("--scene", choices=["none", "wall"], default="none", help="wall: slide along a table pressing 10 N")
    parser.add_argument("--duration", type=float, default=5.0, help="s (default 5)")
    parser.add_argument("--dt", type=float, default=1e-3, help="control period, s (default 0.001)")
    parser.add_argument("--substeps", type=int, default=1, help="physics steps per control period (default 1)")
    parser.add_argument("--saturation", choices=["clip", "smooth", "none"], default="clip")
    parser.add_argument("--dead-zone", type=float, default=0.0, help="N m")
    parser.add_argument("--delay", type=int, default=0, help="transport delay in control periods")


def build_parser() -> argparse.ArgumentParser:
    """The ``jaximp`` command line: ``info``, ``simulate``, ``tune``, ``sweep`` and ``animate``."""
    parser = argparse.ArgumentParser(prog="jaximp", description="Differentiable, batched impedance control on JAX and MuJoCo MJX.")
    sub = parser.add_subparsers(dest="command", required=True)

    info = sub.add_parser("info", help="print a summary of an arm model")
    info.add_argument("arm", nargs="?", default="puma560", help="bundled name or MJCF/URDF path (default puma560)")
    info.add_argument("--ee-site", default="ee", help="end-effector site name")
    info.add_argument("--ee-body", default=None, help="end-effector body/link name (instead of a site)")
    info.add_argument("--torque-limits", type=float, nargs="+", metavar="N_M", help="joint torque limits (N m) to use")
    info.add_argument("--actuators", choices=["replace", "keep"], default="replace",
                      help="replace the file's position servos by torque motors (default), or keep them")
    info.set_defaults(func=_info)

    sim = sub.add_parser("simulate", help="run the closed loop and write results and figures")
    _run_options(sim, "JSON file with K, B (and optionally F_d, force_kp, force_ki, M_d) as lists")
    sim.add_argument("--f-ext", choices=["none", "step", "ramp", "pulse"], default="none", help="external wrench profile")
    sim.add_argument("--f-ext-wrench", type=_floats6, default=[0, 0, -10, 0, 0, 0], help="its wrench, 6 numbers (N, N m)")
    sim.add_argument("--f-ext-t0", type=float, default=2.0, help="profile start time (s)")
    sim.add_argument("--f-ext-t1", type=float, default=2.5, help="ramp end / pulse end time (s)")
    sim.add_argument("--start", type=_floats6, help="start pose x y z roll pitch yaw (m, rad)")
    sim.add_argument("--end", type=_floats6, help="end pose x y z roll pitch yaw (m, rad)")
    sim.add_argument("--x64", action="store_true", help="run in float64")
    sim.add_argument("--animate", action="store_true", help="also write OUT/move.gif, the arm moving through the run")
    sim.add_argument("--out", default="jaximp-out", help="output folder (default ./jaximp-out)")
    sim.add_argument("--no-cache", action="store_true", help=CACHE_HELP)
    sim.set_defaults(func=_simulate)

    tun = sub.add_parser("tune", help="tune K and B on the default scenario, by CMA-ES (default), gradient descent or both in turn")
    tun.add_argument("--gains", help="initial gains JSON (default: the original's K, B)")
    tun.add_argument("--law", choices=["jt", "full", "hybrid", "admittance"], default="jt")
    tun.add_argument("--method", choices=TUNE_METHODS, default="cmaes",
                     help="CMA-ES on batched rollouts from a grid of K and B scales (default: lowest on 10 of the README's 13 tuning "
                          "problems at 60 s), gradient descent, or CMA-ES then gradient descent from its best (1-2%% lower at 180 s on 42 and 198 parameters in free space, 1.08-1.3x higher on contact)")
    tun.add_argument("--steps", type=int, default=100, help="generations (CMA-ES) or update steps (gradient), or both (cmaes+gradient) (default 100)")
    tun.add_argument("--population", type=int, default=None, help="CMA-ES: candidates per generation (default 256: the 12 gains)")
    tun.add_argument("--lr", type=float, default=None,
                     help=f"gradient, cmaes+gradient: initial Adam learning rate on the bounded log-gains, cosine-decayed to 5%% (default {TUNE_LR:g})")
    tun.add_argument("--starts", type=int, default=None,
                     help=f"gradient, cmaes+gradient: starts run at once, the initial gains and random spreads around them (default {TUNE_STARTS})")
    tun.add_argument("--task", choices=TASK_NAMES, default=None,
                     help="tune on a task of jaximp.tasks (realistic plant, its scenarios, objective and box) and "
                          "report the loss on its held-out draws (default: the default scenario)")
    tun.add_argument("--plant", choices=["realistic", "ideal"], default=None,
                     help="without --task: realistic (jaximp.Actuator.realistic: delay, encoder, filtered velocity, "
                          "friction, motor lag, torque limits; the default) or ideal (only a smooth torque saturation)")
    tun.add_argument("--K-max", type=float, default=None, help="largest stiffness allowed (default 1e5)")
    tun.add_argument("--B-max", type=float, default=None, help="largest damping allowed (default 1e4)")
    tun.add_argument("--patience", type=int, default=None, help="stop after this many steps without improvement")
    tun.add_argument("--time-budget", type=float, default=None,
                     help="stop after this many seconds of tuning, compilation included (with a large --steps)")
    tun.add_argument("--resume", action="store_true",
                     help="continue an interrupted run from OUT/tune_state.npz (saved every 10 steps)")
    tun.add_argument("--orientation-weight", type=float, default=None,
                     help="weight of the RMS orientation error (per deg; default 1, as the position error's per mm)")
    tun.add_argument("--duration", type=float, default=None, help="move duration, s (default 5, or the task's)")
    tun.add_argument("--dt", type=float, default=None, help="control period, s (default 0.001)")
    tun.add_argument("--substeps", type=int, default=1, help="physics steps per control period (default 1)")
    tun.add_argument("--x64", action="store_true")
    tun.add_argument("--out", default="jaximp-tune", help="output folder (default ./jaximp-tune)")
    tun.add_argument("--no-cache", action="store_true", help=CACHE_HELP)
    tun.set_defaults(func=_tune)

    swp = sub.add_parser("sweep", help="run a grid (or Latin hypercube) of K and B scales; table, figures, best gains")
    _run_options(swp, "JSON file of the gains the scales multiply (default: the scenario's)")
    swp.add_argument("--k-scale", type=float, nargs=3, default=[0.1, 10.0, 8], metavar=("LO", "HI", "N"),
                     help="factors on every stiffness: N log-spaced from LO to HI (default 0.1 10 8)")
    swp.add_argument("--b-scale", type=float, nargs=3, default=[0.1, 10.0, 8], metavar=("LO", "HI", "N"),
                     help="factors on every damping (default 0.1 10 8)")
    swp.add_argument("--lhs", type=int, default=0, metavar="N",
                     help="instead of the grid, N settings from a Latin hypercube over the 12 gains within those scales")
    swp.add_argument("--seed", type=int, default=0, help="seed of --lhs")
    swp.add_argument("--metric", default="rms_position_error", help="metric that picks the best setting")
    swp.add_argument("--resume", action="store_true", help="continue an interrupted sweep from OUT/sweep.npz")
    swp.add_argument("--x64", action="store_true")
    swp.add_argument("--out", default="jaximp-sweep", help="output folder (default ./jaximp-sweep)")
    swp.add_argument("--no-cache", action="store_true", help=CACHE_HELP)
    swp.set_defaults(func=_sweep)

    ani = sub.add_parser("animate", help="draw the arm moving through saved runs (side by side) as a GIF or MP4")
    ani.add_argument("results", nargs="+", help="result.npz / .mat files of runs on the same arm")
    ani.add_argument("--arm", help="the arm they ran on (default: PUMA 560)")
    ani.add_argument("--armature", action="store_true", help=argparse.SUPPRESS)
    ani.add_argument("--ee-site", default="ee", help="with --arm: end-effector site name (default ee)")
    ani.add_argument("--ee-body", help="with --arm: end-effector body/link name, instead of a site")
    ani.add_argument("--torque-limits", type=float, nargs="+", help=argparse.SUPPRESS)
    ani.add_argument("--out", default="move.gif", help="output .gif or .mp4 (mp4 needs ffmpeg; default move.gif)")
    ani.add_argument("--fps", type=float, default=25.0, help="frames per second (default 25)")
    ani.add_argument("--speed", type=float, default=1.0, help="seconds of the run per second of animation (default 1)")
    ani.add_argument("--titles", nargs="+", help="one title per result (default: their folder names)")
    ani.add_argument("--renderer", choices=["matplotlib", "mujoco"], default="matplotlib",
                     help="mujoco: MuJoCo's own renderer (needs MUJOCO_GL=egl or osmesa), one run, GIF only")
    ani.set_defaults(func=_animate)
    return parser


def _apply_config(parser, args, argv) -> None:
    """Options from --config, unless given on the command line."""
    config = _read_config(args.config, SWEEP_KEYS if args.command == "sweep" else SIMULATE_KEYS)
    defaults = vars(parser.parse_args([args.command]))
    for key, value in config.items():
        if getattr(args, key) == defaults.get(key):
            setattr(args, key, value)


def _all_cores() -> None:
    """One JAX CPU device per core, when JAX has not started yet (it has when called in-process,
    e.g. from tests; then the existing devices are used)."""
    from jaximp.devices import use_cpu_cores

    try:
        use_cpu_cores()
    except JaximpError:
        pass


def _process_flags() -> None:
    """jaximp's XLA flags for this process (:func:`jaximp.compile.use_process_flags`), unless
    ``JAXIMP_DEFAULT_XLA`` is set or JAX has already started."""
    from jaximp import compile as _compile

    if not os.environ.get("JAXIMP_DEFAULT_XLA"):
        try:
            _compile.use_process_flags()
        except JaximpError:
            pass


def _cache_on(args) -> bool:
    """Whether this run uses JAX's persistent compilation cache: unless ``--no-cache`` or
    ``JAXIMP_NO_CACHE`` is set."""
    from jaximp import compile as _compile

    return not (args.no_cache or os.environ.get(_compile.CACHE_ENV))


def _warm_starts(args) -> None:
    """JAX's persistent compilation cache, where :func:`_cache_on` says so."""
    from jaximp import compile as _compile

    if _cache_on(args):
        _compile.persistent_cache()


def main(argv=None) -> int:
    """Run the command line; bad input prints its message (no traceback) and returns 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command in ("simulate", "tune", "sweep"):
        # Run as a program, this process is jaximp's alone. Only simulate gains: tune's programs
        # compile longer under the flags, which cost more than they saved in a 60 s tuning run, and
        # sweeps of 1024 settings ran no faster (benchmarks.process_flags).
        if argv is None and args.command == "simulate":
            _process_flags()
        _all_cores()
        _warm_starts(args)
    try:
        if getattr(args, "config", None):
            _apply_config(parser, args, argv)
        return args.func(args)
    except (JaximpError, FileNotFoundError, ValueError) as exc:
        print(f"jaximp {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
