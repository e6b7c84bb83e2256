"""Loading an arm: a fixed-base serial chain of hinge/slide joints with one torque motor per joint.

``load_arm`` accepts a bundled name ("puma560", "planar2") or a path to an MJCF or URDF file and
returns an immutable :class:`Arm`. The arm is not a pytree: it is static configuration that jitted
functions close over (its MJX model holds the arrays).
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from importlib import resources
from pathlib import Path
from typing import Sequence

import jax
import mujoco
import numpy as np

from jaximp import model_files
from jaximp._mjx import mjx, put_model
from jaximp.errors import ArmError
from jaximp.model_files import Servo, Welded

BUNDLED = ("puma560", "planar2")
PAYLOAD_BODY = "jaximp_payload"
_MODEL_SUFFIXES = (".xml", ".mjcf", ".urdf")


@dataclasses.dataclass(frozen=True, eq=False)
class Arm:
    """A serial arm ready for simulation. Build it with :func:`load_arm`.

    Attributes:
      name: model name.
      source: file it was loaded from.
      mj_model: the compiled ``mujoco.MjModel`` (with the motors jaximp drives).
      spec: the ``mujoco.MjSpec`` it was compiled from (scenes copy it and add contact geoms).
      ee_site: name of the end-effector site; ``ee_site_id``/``ee_body_id`` its ids.
      joint_names: ``(nv,)`` names of the joints, in dof order.
      joint_range: ``(nv, 2)`` joint limits (rad or m); ``[-inf, inf]`` where unlimited.
      torque_limit: ``(nv,)`` symmetric joint torque limits (N m); ``inf`` where unlimited.
      home: ``(nv,)`` home configuration (keyframe "home" if the model has one, else ``qpos0``).
      actuator_dof: ``(nu,)`` dof driven by each actuator; ``actuator_gear`` its gear.
      servos: the file's servos that torque motors replaced, with their gains and ranges; empty
        when the file had torque motors.
      welded: the joints welded off the chain to the end effector (a gripper's fingers) and what
        was dropped with them (:class:`jaximp.model_files.Welded`).
      servo_driven: True when the file's position servos were kept (``actuators="keep"``): the
        joints' torques are then the servos' (:func:`jaximp.actuator.servo_torque` of
        ``servos``), and only ``law="admittance"``, which commands joint positions, drives them.
    """

    name: str
    source: str
    mj_model: mujoco.MjModel
    spec: mujoco.MjSpec
    ee_site: str
    ee_site_id: int
    ee_body_id: int
    joint_names: tuple[str, ...]
    joint_range: np.ndarray
    torque_limit: np.ndarray
    home: np.ndarray
    actuator_dof: np.ndarray
    actuator_gear: np.ndarray
    servos: tuple[Servo, ...] = ()
    welded: Welded = Welded()
    servo_driven: bool = False
    _mjx_cache: dict = dataclasses.field(default_factory=dict, repr=False)

    @property
    def nv(self) -> int:
        """Number of joints (= dofs = configuration size, since all joints are hinges or slides)."""
        return self.mj_model.nv

    @property
    def mjx_model(self) -> mjx.Model:
        """The MJX model, in the float precision currently enabled in JAX (cached per precision)."""
        x64 = bool(jax.config.jax_enable_x64)
        if x64 not in self._mjx_cache:
            # It serves kinematics and jaximp's own step (semi-implicit Euler, engines.mjx), so the
            # file's integrator and solver never matter; MJX has no implicit integrator nor PGS.
            m = self.mj_model.__copy__()
            m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
            m.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
            self._mjx_cache[x64] = put_model(m)
        return self._mjx_cache[x64]

    def site_kinematics(self, q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """End-effector position ``(3,)``, rotation ``(3, 3)`` and Jacobian ``(6, nv)`` (rows
        [v; w], base axes) at ``q (nv,)``, from C MuJoCo in float64: for set-up code outside
        traces (:mod:`jaximp.kinematics` is the JAX version)."""
        data = mujoco.MjData(self.mj_model)
        data.qpos[:] = q
        mujoco.mj_kinematics(self.mj_model, data)
        mujoco.mj_comPos(self.mj_model, data)
        J = np.zeros((6, self.nv))
        mujoco.mj_jacSite(self.mj_model, data, J[:3], J[3:], self.ee_site_id)
        return data.site_xpos[self.ee_site_id].copy(), data.site_xmat[self.ee_site_id].reshape(3, 3).copy(), J

    def dof_to_ctrl(self) -> np.ndarray:
        """``(nu, nv)`` matrix turning joint torques into actuator controls (ctrl = S @ tau)."""
        S = np.zeros((self.mj_model.nu, self.nv))
        S[np.arange(self.mj_model.nu), self.actuator_dof] = 1.0 / self.actuator_gear
        return S


def with_payload(arm: Arm, mass: float, com=(0.0, 0.0, 0.0), radius: float = 0.05) -> Arm:
    """The arm carrying a payload rigidly attached to its end-effector body.

    The payload is a solid sphere of ``mass`` kg and ``radius`` m centred at ``com`` (m, in the
    end-effector site's frame); it becomes part of the model, so the simulated dynamics and the
    law's gravity/bias compensation both include it. To model a payload the controller does not
    know, apply its weight as ``f_ext`` instead.

    Example:
      >>> heavy = with_payload(load_arm("puma560"), 2.0)
      >>> round(float(heavy.mj_model.body_subtreemass[0] - load_arm("puma560").mj_model.body_subtreemass[0]), 6)
      2.0
    """
    mass, radius = float(mass), float(radius)
    if not (np.isfinite(mass) and mass > 0):
        raise ArmError(f"payload mass must be a positive number of kg, got {mass!r}")
    if not (np.isfinite(radius) and radius > 0):
        raise ArmError(f"payload radius must be a positive number of m, got {radius!r}")
    com = np.asarray(com, dtype=float)
    if com.shape != (3,) or not np.all(np.isfinite(com)):
        raise ArmError(f"payload com must be 3 finite coordinates (m), got {com.tolist()!r}")
    spec = arm.spec.copy()
    parent = list(spec.bodies)[arm.ee_body_id]  # bodies are listed in id order, world first
    site_rot = np.empty(9)
    mujoco.mju_quat2Mat(site_rot, arm.mj_model.site_quat[arm.ee_site_id])
    pos = arm.mj_model.site_pos[arm.ee_site_id] + site_rot.reshape(3, 3) @ com
    inertia = 0.4 * mass * radius**2
    parent.add_body(name=PAYLOAD_BODY, pos=pos, ipos=[0, 0, 0], mass=mass, inertia=[inertia] * 3)
    try:
        model = spec.compile()
    except Exception as exc:
        raise ArmError(f"MuJoCo could not compile {arm.name} with a payload: {exc}") from exc
    loaded = _make_arm(model, spec, Path(arm.source), arm.ee_site, arm.torque_limit)
    return dataclasses.replace(loaded, name=f"{arm.name}+{mass:g}kg", servos=arm.servos, welded=arm.welded,
                               servo_driven=arm.servo_driven)


@functools.lru_cache(maxsize=8)
def payload_template(arm: Arm) -> Arm:
    """``with_payload(arm, 1.0)``, shared: runs that set the payload's mass per setting or per
    scenario (:meth:`jaximp.engines.mjx.MjxEngine.with_payload`) compile once for it."""
    return with_payload(arm, 1.0)


def payload_body_id(arm: Arm) -> int:
    """Id of the arm's payload body (:func:`payload_template`); an error when it has none."""
    body = mujoco.mj_name2id(arm.mj_model, mujoco.mjtObj.mjOBJ_BODY, PAYLOAD_BODY)
    if body < 0:
        raise ArmError(f"{arm.name} has no payload body; build it with jaximp.arm.payload_template")
    return body


def bundled_path(name: str) -> Path:
    """Path of a bundled model file ("puma560", "planar2")."""
    return Path(str(resources.files("jaximp") / "models" / f"{name}.xml"))


def load_arm(
    name_or_path: str | Path,
    ee_site: str = "ee",
    *,
    ee_body: str | None = None,
    add_motors: bool = True,
    torque_limits: Sequence[float] | None = None,
    armature: bool | Sequence[float] | None = None,
    friction: bool = False,
    actuators: str = "replace",
    weld: dict[str, float] | None = None,
) -> Arm:
    """Load a fixed-base serial arm.

    Args:
      name_or_path: a bundled name (``"puma560"``, ``"planar2"``) or a path to an MJCF (``.xml``)
        or URDF (``.urdf``) file.
      ee_site: name of the end-effector site.
      ee_body: instead of a site, the body (URDF link) whose frame is the end effector; a site named
        ``ee_site`` is added at its origin. Links attached by fixed joints are kept for this.
      add_motors: give each joint a torque motor when the model has no actuators (URDF files never
        do); limits come from the joint's ``actuatorfrcrange`` (a URDF's ``effort``) or
        ``torque_limits``.
      torque_limits: ``(nv,)`` joint torque limits (N m) overriding the model's.
      armature: rotor inertia of the joints. By default the model's custom numeric
        ``jaximp_armature`` where it has one (the bundled PUMA 560's motor inertia Jm G^2, which
        the original's model includes), else the file's own; ``True`` requires that numeric,
        ``False`` adds none (the PUMA's bare rigid bodies), or give ``(nv,)`` values in kg m^2.
      friction: add the model's published friction (custom numerics ``jaximp_damping``, viscous,
        and ``jaximp_frictionloss``, Coulomb).
      actuators: what to do with actuators that are not torque motors (the position servos every
        Menagerie arm ships with): ``"replace"`` them by torque motors on the same joints, limited
        by the servo's ``forcerange`` (else the joint's ``actuatorfrcrange``, else
        ``torque_limits``, else unlimited, with a warning), their parameters kept in
        ``Arm.servos``; ``"keep"`` them: plain position servos on every joint, evaluated by jaximp
        and driven by ``law="admittance"`` (``Arm.servo_driven``); ``"error"``.
      weld: values (rad or m) at which to weld joints off the chain from the base to the end
        effector, such as a gripper's fingers; every such joint is welded, by default at the
        "home" keyframe (else at ``qpos0``), and tendons, equalities, actuators and sensors that
        only concern them are dropped (see ``Arm.welded``).

    Returns:
      an :class:`Arm`.

    Raises:
      FileNotFoundError: no such file. ArmError: the model cannot be parsed, has a floating base,
      no movable joints, joints on the chain that are not hinges/slides, no such site/body, or
      actuators that are not one per joint.

    Example:
      >>> arm = load_arm("puma560")
      >>> arm.nv
      6
    """
    path = _resolve(name_or_path)
    spec = _parse(path)
    if not list(spec.joints):
        raise ArmError(f"{path} has no movable joints")
    if ee_body is not None:
        body = spec.body(ee_body)
        if body is None:
            names = [b.name for b in spec.bodies if b.name]
            raise ArmError(f"{path} has no body (link) named {ee_body!r}; bodies are {names}")
        body.add_site(name=ee_site, pos=[0, 0, 0])
    elif spec.site(ee_site) is None:
        sites = [s.name for s in spec.sites if s.name]
        bodies = [b.name for b in spec.bodies if b.name and b.name != "world"]
        raise ArmError(
            f"{path} has no end-effector site named {ee_site!r} (sites: {sites}); pass ee_site=... or "
            f"ee_body=one of {bodies} (on the command line: --ee-site / --ee-body)"
        )

    model = _compile(spec, path)
    ee = int(model.site_bodyid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, ee_site)])
    welded = model_files.weld_branches(spec, model, ee, weld, path)
    _check_joints(spec, path)
    _apply_joint_options(spec, path, armature, friction)
    servos = ()
    if list(spec.actuators):
        servos = model_files.replace_servos(spec, _compile(spec, path), actuators, torque_limits, path)
    elif not add_motors:
        raise ArmError(f"{path} has no actuators; pass add_motors=True to give each joint a torque motor")
    else:
        _add_motors(spec, path, torque_limits)
    arm = _make_arm(_compile(spec, path), spec, path, ee_site, torque_limits)
    unlimited = [s.joint for s in servos if not np.isfinite(arm.torque_limit[arm.joint_names.index(s.joint)])]
    if unlimited:
        warnings.warn(f"{path}: the servos of joints {unlimited} have no forcerange and the joints no "
                      "actuatorfrcrange: their torque motors are unlimited; pass torque_limits=", stacklevel=2)
    return dataclasses.replace(arm, servos=servos, welded=welded, servo_driven=actuators == "keep" and bool(servos))


def _parse(path: Path) -> mujoco.MjSpec:
    try:
        if path.suffix.lower() == ".urdf":
            text, assets, dropped = model_files.urdf_without_missing_meshes(path)
            spec = mujoco.MjSpec.from_string(text, assets=assets)
            model_files.warn_dropped_meshes(path, dropped)
            return spec
        return mujoco.MjSpec.from_file(str(path))
    except ArmError:
        raise
    except Exception as exc:  # MuJoCo raises ValueError with the parser's message
        raise ArmError(f"could not parse the model file {path}: {exc}") from exc


def _compile(spec: mujoco.MjSpec, path: Path) -> mujoco.MjModel:
    try:
        return spec.compile()
    except Exception as exc:
        raise ArmError(f"MuJoCo could not compile {path}: {exc}") from exc


def _check_joints(spec: mujoco.MjSpec, path: Path) -> None:
    """The joints left after welding: the arm's own, which must be hinges or slides."""
    joints = list(spec.joints)
    if any(j.type == mujoco.mjtJoint.mjJNT_FREE for j in joints):
        raise ArmError(
            f"{path} has a floating base (free joint); jaximp simulates fixed-base arms: "
            "remove the free joint or weld the base to the world"
        )
    bad = [j.name for j in joints if j.type not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)]
    if bad:
        raise ArmError(f"{path}: joints {bad} are not hinge or slide joints; jaximp needs a serial chain of those")


def _resolve(name_or_path: str | Path) -> Path:
    if isinstance(name_or_path, str) and name_or_path in BUNDLED:
        return bundled_path(name_or_path)
    path = Path(name_or_path)
    if not path.exists():
        raise FileNotFoundError(
            f"no arm model at {str(path)!r}: give a bundled name ({', '.join(BUNDLED)}) or the path "
            "of an MJCF (.xml) or URDF (.urdf) file"
        )
    if path.is_dir() or path.suffix.lower() not in _MODEL_SUFFIXES:
        raise ArmError(f"{path} is not an MJCF (.xml) or URDF (.urdf) file")
    return path


def _custom_numeric(spec: mujoco.MjSpec, name: str, path: Path, nv: int, option: str) -> np.ndarray:
    numeric = spec.numeric(name)
    if numeric is None:
        raise ArmError(f"{option}=True needs the custom numeric {name!r} in {path}; pass the values instead")
    values = np.asarray(numeric.data, dtype=float)
    if values.shape != (nv,):
        raise ArmError(f"custom numeric {name!r} in {path} has {values.size} values, expected {nv}")
    return values


def _apply_joint_options(spec, path: Path, armature, friction: bool) -> None:
    joints = list(spec.joints)
    nv = len(joints)
    if armature is None:
        armature = spec.numeric("jaximp_armature") is not None
    if armature is not False:
        values = (
            _custom_numeric(spec, "jaximp_armature", path, nv, "armature")
            if armature is True
            else np.asarray(armature, dtype=float)
        )
        if values.shape != (nv,) or not np.all(np.isfinite(values)) or np.any(values < 0):
            raise ArmError(f"armature must be {nv} finite non-negative values, got {armature!r}")
        for joint, value in zip(joints, values):
            joint.armature = float(value)
    if friction:
        damping = _custom_numeric(spec, "jaximp_damping", path, nv, "friction")
        frictionloss = _custom_numeric(spec, "jaximp_frictionloss", path, nv, "friction")
        for joint, b, fl in zip(joints, damping, frictionloss):
            joint.damping = [float(b), 0.0, 0.0]  # MuJoCo 4: linear term first
            joint.frictionloss = float(fl)


def _add_motors(spec, path: Path, torque_limits) -> None:
    joints = list(spec.joints)
    limits = np.full(len(joints), np.inf) if torque_limits is None else _check_limits(torque_limits, len(joints))
    for i, joint in enumerate(joints):
        if not joint.name:
            raise ArmError(f"{path}: joint {i} has no name; name every joint so motors can be attached")
        model_files.add_motor(spec, joint, limits[i])


def _check_limits(torque_limits, nv: int) -> np.ndarray:
    limits = np.asarray(torque_limits, dtype=float)
    if limits.shape != (nv,) or np.any(~(limits > 0)):
        raise ArmError(f"torque_limits must be {nv} positive values (N m), got {torque_limits!r}")
    return limits


def _make_arm(model: mujoco.MjModel, spec: mujoco.MjSpec, path: Path, ee_site: str, torque_limits) -> Arm:
    if model.nq != model.nv:
        raise ArmError(f"{path}: nq={model.nq} != nv={model.nv}; only hinge and slide joints are supported")
    # A serial chain: each dof's parent is the previous dof.
    if not np.array_equal(model.dof_parentid, np.arange(model.nv) - 1):
        raise ArmError(f"{path} is not a serial chain (its joints branch); jaximp drives single serial arms")
    site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, ee_site)
    body_id = int(model.site_bodyid[site_id])
    if model.body_dofnum[body_id] == 0 and model.body_weldid[body_id] == 0:
        raise ArmError(f"{path}: the end-effector site {ee_site!r} is fixed to the world, not to the arm")

    nu = model.nu
    motor_ok = model_files.is_torque_motor(model)
    if not np.all(motor_ok):
        names = [model.actuator(i).name for i in np.flatnonzero(~motor_ok)]
        raise ArmError(
            f"{path}: actuators {names} are not direct joint torque motors (<motor joint=...>); "
            "jaximp computes joint torques itself: load with actuators='replace'"
        )
    if np.any(model.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT):
        names = [model.actuator(i).name for i in np.flatnonzero(model.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT)]
        raise ArmError(f"{path}: actuators {names} do not drive a joint of the arm")
    act_dof = model.jnt_dofadr[model.actuator_trnid[:, 0]]
    if nu != model.nv or sorted(act_dof.tolist()) != list(range(model.nv)):
        driven = set(act_dof.tolist())
        missing = [model.joint(model.dof_jntid[i]).name for i in range(model.nv) if i not in driven]
        raise ArmError(
            f"{path}: needs exactly one torque motor per joint; joints without one: {missing}, "
            f"actuators: {nu} for {model.nv} joints"
        )
    gear = model.actuator_gear[:, 0].copy()
    torque = np.full(model.nv, np.inf)
    # A motor's torque is gear * ctrl, which its ctrlrange bounds.
    limited = model.actuator_ctrllimited.astype(bool)
    torque[act_dof[limited]] = np.abs(model.actuator_ctrlrange[limited]).min(axis=1) * np.abs(gear[limited])
    if torque_limits is not None:
        torque = _check_limits(torque_limits, model.nv)

    joint_range = np.tile([-np.inf, np.inf], (model.nv, 1))
    lim = model.jnt_limited.astype(bool)
    joint_range[lim] = model.jnt_range[lim]
    home = model_files.home_qpos(model).copy()
    return Arm(
        name=spec.modelname or path.stem,
        source=str(path),
        mj_model=model,
        spec=spec,
        ee_site=ee_site,
        ee_site_id=int(site_id),
        ee_body_id=body_id,
        joint_names=tuple(model.joint(model.dof_jntid[i]).name for i in range(model.nv)),
        joint_range=joint_range,
        torque_limit=torque,
        home=home,
        actuator_dof=act_dof.astype(int),
        actuator_gear=gear,
    )
