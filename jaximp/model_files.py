"""Model files as the collections ship them (MuJoCo Menagerie MJCF, ROS URDF), turned into what
jaximp drives: one serial chain of joints with one torque motor each.

Each function edits a ``mujoco.MjSpec`` in place (or, for URDF meshes, the file's text before
parsing) and says what it changed; :func:`jaximp.arm.load_arm` calls them in order. Plain Python
and MuJoCo, no JAX.
"""

from __future__ import annotations

import dataclasses
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from jaximp.errors import ArmError

ACTUATOR_MODES = ("replace", "keep", "error")
_MESH_SUFFIXES = (".stl", ".obj", ".msh")  # what MuJoCo reads


@dataclasses.dataclass(frozen=True)
class Servo:
    """An actuator of the file that jaximp replaced by a torque motor, as the file had it (with
    ``actuators="keep"`` jaximp then evaluates it, :func:`jaximp.actuator.servo_torque`).

    Attributes:
      name: actuator name. joint: the joint it drove. kind: ``"position"`` (affine bias, as
        ``<position>`` and Menagerie's ``<general biastype="affine">``), ``"velocity"`` or
        ``"general"``.
      gainprm, biasprm: MuJoCo's first three gain and bias parameters (force = gain ctrl + bias).
      ctrlrange: control range, None when unlimited. forcerange: force range, None when unlimited.
      gear: transmission gear.
    """

    name: str
    joint: str
    kind: str
    gainprm: tuple[float, float, float]
    biasprm: tuple[float, float, float]
    ctrlrange: tuple[float, float] | None
    forcerange: tuple[float, float] | None
    gear: float

    @property
    def kp(self) -> float:
        """Position gain (N m/rad or N/m): ``gainprm[0]`` of a position servo."""
        return self.gainprm[0]

    @property
    def kv(self) -> float:
        """Velocity gain (N m s/rad or N s/m): ``-biasprm[2]``."""
        return -self.biasprm[2]


@dataclasses.dataclass(frozen=True)
class Welded:
    """What :func:`weld_branches` did: the joints welded, at which values, and the elements that
    only concerned them, dropped (``"tendon split"``, ``"actuator actuator8"``, ...)."""

    joints: tuple[str, ...] = ()
    values: tuple[float, ...] = ()
    dropped: tuple[str, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.joints)


def path_bodies(model: mujoco.MjModel, body: int) -> list[int]:
    """Ids of the bodies from the world to ``body``, base first (the world excluded)."""
    path = []
    while body > 0:
        path.append(body)
        body = int(model.body_parentid[body])
    return path[::-1]


_SCALAR_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def _name(model, obj, i: int, what: str) -> str:
    return mujoco.mj_id2name(model, obj, i) or f"{what} {i}"


def weld_branches(spec: mujoco.MjSpec, model: mujoco.MjModel, ee_body: int, weld: dict | None, path: Path) -> Welded:
    """Weld every joint that is not on the chain from the base to ``ee_body`` (a gripper's
    fingers, links beyond the end effector, loose objects in the file).

    Each welded joint is held at ``weld[name]`` if given, else at the "home" keyframe, else at
    ``qpos0``: its body keeps the pose it has there, and its mass and inertia stay where they are
    (on the body, now fixed to its parent). Tendons, equality constraints, actuators and sensors
    that only concern welded joints are dropped, keyframes keep the arm's joints, and the static
    bodies left are fused into their parents (:meth:`mujoco.MjSpec.fuse_static`), so the model
    is a single chain again. ``model`` is ``spec`` compiled as the file is.
    """
    chain = set(path_bodies(model, ee_body))
    on_chain = [j for j in range(model.njnt) if model.jnt_bodyid[j] in chain]
    welded = [j for j in range(model.njnt) if model.jnt_bodyid[j] not in chain]
    weld = dict(weld or {})
    names = {_name(model, mujoco.mjtObj.mjOBJ_JOINT, j, "joint"): j for j in range(model.njnt)}
    for name in weld:
        if name not in names:
            raise ArmError(f"weld={{{name!r}: ...}}: {path} has no joint {name!r}; joints are {sorted(names)}")
        if names[name] in on_chain:
            raise ArmError(f"weld={{{name!r}: ...}}: {name!r} is on the chain to the end effector; only joints "
                           f"off it can be welded ({sorted(_name(model, mujoco.mjtObj.mjOBJ_JOINT, j, 'joint') for j in welded)})")
    if not welded:
        return Welded()

    qpos = home_qpos(model).copy()
    for name, value in weld.items():
        j = names[name]
        if int(model.jnt_type[j]) not in _SCALAR_JOINTS:
            raise ArmError(f"weld={{{name!r}: ...}}: only hinge and slide joints take a single value")
        qpos[model.jnt_qposadr[j]] = float(value)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)

    # Each body with a welded joint keeps, relative to its parent, the pose it has at qpos.
    for b in sorted({int(model.jnt_bodyid[j]) for j in welded}):
        body = _spec_item(spec.bodies, spec.body, model, mujoco.mjtObj.mjOBJ_BODY, b)
        if body.frame is not None:
            raise ArmError(f"{path}: cannot weld the joints of body {b} ({model.body(b).name or 'unnamed'}): "
                           "name the body and declare it outside <frame> elements")
        parent = int(model.body_parentid[b])
        pos, quat = _relative_pose(data, parent, b)
        body.pos, body.quat = pos, quat
        body.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
    welded_names = [_name(model, mujoco.mjtObj.mjOBJ_JOINT, j, "joint") for j in welded]
    values = tuple(float(qpos[model.jnt_qposadr[j]]) if int(model.jnt_type[j]) in _SCALAR_JOINTS else float("nan")
                   for j in welded)  # a ball or free joint has no single value
    dropped = _drop_dependents(spec, model, set(welded), chain)
    _restrict_keys(spec, model, on_chain)
    for joint in [_spec_item(spec.joints, spec.joint, model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in welded]:
        spec.delete(joint)
    # The static bodies left (fingers, flanges) become frames of their parents: one chain again.
    spec.fuse_static()
    return Welded(tuple(welded_names), values, tuple(dropped))


def _spec_item(items, by_name, model, obj, i: int):
    """The spec's element for compiled id ``i``: by name, else by position (a spec lists its
    elements in compiled order unless the compiler fuses bodies, which URDF links are, named)."""
    name = mujoco.mj_id2name(model, obj, i)
    return by_name(name) if name else list(items)[i]


def home_qpos(model: mujoco.MjModel) -> np.ndarray:
    """The "home" keyframe's qpos, else ``qpos0`` (a view: copy before changing it)."""
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "home")
    return model.key_qpos[key] if key >= 0 else model.qpos0


def _relative_pose(data: mujoco.MjData, parent: int, body: int):
    """``body``'s position and orientation (quaternion) in ``parent``'s frame."""
    rp = data.xmat[parent].reshape(3, 3)
    pos = rp.T @ (data.xpos[body] - data.xpos[parent])
    inv, quat = np.empty(4), np.empty(4)
    mujoco.mju_negQuat(inv, data.xquat[parent])
    mujoco.mju_mulQuat(quat, inv, data.xquat[body])
    return pos, quat


def _drop_dependents(spec, model, welded: set, chain: set) -> list[str]:
    """Delete tendons, equalities, actuators and sensors that touch welded joints or bodies off
    the chain only; the names of what went."""
    J, B, T = (int(o) for o in (mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_TENDON))
    off_bodies = set(range(1, model.nbody)) - chain

    def tendon_off(t):
        wraps = range(model.tendon_adr[t], model.tendon_adr[t] + model.tendon_num[t])
        joints = [model.wrap_objid[w] for w in wraps if model.wrap_type[w] == mujoco.mjtWrap.mjWRAP_JOINT]
        sites = [model.wrap_objid[w] for w in wraps if model.wrap_type[w] == mujoco.mjtWrap.mjWRAP_SITE]
        return all(j in welded for j in joints) and all(model.site_bodyid[s] in off_bodies for s in sites)

    tendons = {t for t in range(model.ntendon) if tendon_off(t)}

    def gone(objtype, objid):
        objtype = None if objtype is None else int(objtype)
        if objtype == J:
            return objid in welded
        if objtype == T:
            return objid in tendons
        if objtype in (B, int(mujoco.mjtObj.mjOBJ_XBODY)):
            return objid in off_bodies
        if objtype == int(mujoco.mjtObj.mjOBJ_SITE):
            return model.site_bodyid[objid] in off_bodies
        return False

    drop = []
    trn = {int(mujoco.mjtTrn.mjTRN_JOINT): J, int(mujoco.mjtTrn.mjTRN_TENDON): T, int(mujoco.mjtTrn.mjTRN_SITE): int(mujoco.mjtObj.mjOBJ_SITE),
           int(mujoco.mjtTrn.mjTRN_BODY): B, int(mujoco.mjtTrn.mjTRN_JOINTINPARENT): J}
    actuators = {a for a in range(model.nu) if gone(trn.get(int(model.actuator_trntype[a])), model.actuator_trnid[a, 0])}
    # A joint (tendon) equality names joints (tendons); a connect or weld, bodies (the world among
    # them) or sites, as eq_objtype says.
    def eq_kind(e):
        kind = {int(mujoco.mjtEq.mjEQ_JOINT): J, int(mujoco.mjtEq.mjEQ_TENDON): T}.get(int(model.eq_type[e]))
        return kind if kind is not None else int(model.eq_objtype[e])

    equalities = {e for e in range(model.neq)
                  if all(gone(eq_kind(e), i) or (eq_kind(e) in (B, int(mujoco.mjtObj.mjOBJ_XBODY)) and i == 0)
                         for i in (model.eq_obj1id[e], model.eq_obj2id[e]) if i >= 0)}
    sensors = {s for s in range(model.nsensor) if gone(model.sensor_objtype[s], model.sensor_objid[s])
               or (int(model.sensor_objtype[s]) == int(mujoco.mjtObj.mjOBJ_ACTUATOR) and model.sensor_objid[s] in actuators)}
    for kind, ids, items, by_name, obj in (
            ("sensor", sensors, spec.sensors, spec.sensor, mujoco.mjtObj.mjOBJ_SENSOR),
            ("actuator", actuators, spec.actuators, spec.actuator, mujoco.mjtObj.mjOBJ_ACTUATOR),
            ("equality", equalities, spec.equalities, spec.equality, mujoco.mjtObj.mjOBJ_EQUALITY),
            ("tendon", tendons, spec.tendons, spec.tendon, mujoco.mjtObj.mjOBJ_TENDON)):
        targets = [_spec_item(items, by_name, model, obj, i) for i in sorted(ids)]  # before any goes
        for i, target in zip(sorted(ids), targets):
            drop.append(f"{kind} {mujoco.mj_id2name(model, obj, i) or i}")
            spec.delete(target)
    return drop


def _restrict_keys(spec, model, on_chain: list[int]) -> None:
    """Keyframes keep the arm joints' positions and velocities; controls and activations go
    (the actuators are replaced)."""
    qadr = [int(model.jnt_qposadr[j]) for j in on_chain]
    vadr = [int(model.jnt_dofadr[j]) for j in on_chain]
    for i, key in enumerate(spec.keys):
        key.qpos = model.key_qpos[i][qadr].tolist()
        key.qvel = model.key_qvel[i][vadr].tolist()
        key.ctrl = []
        key.act = []


def _servo_kind(model, a: int) -> str:
    bias = model.actuator_biasprm[a, :3]
    if model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE and bias[1] != 0:
        return "position"
    if model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE and bias[2] != 0:
        return "velocity"
    return "general"


def is_torque_motor(model: mujoco.MjModel) -> np.ndarray:
    """``(nu,)`` whether each actuator is a direct joint torque motor (``<motor joint=...>``)."""
    return ((model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT)
            & (model.actuator_gaintype == mujoco.mjtGain.mjGAIN_FIXED)
            & (model.actuator_biastype == mujoco.mjtBias.mjBIAS_NONE)
            & (model.actuator_dyntype == mujoco.mjtDyn.mjDYN_NONE))


def replace_servos(spec: mujoco.MjSpec, model: mujoco.MjModel, mode: str, torque_limits, path: Path) -> tuple[Servo, ...]:
    """Replace every joint actuator that is not a torque motor (position/velocity servos,
    ``<general>`` with a bias) by a torque motor on the same joint; returns the servos as the
    file had them. The motor's limit is the servo's ``forcerange`` times its gear, else the
    joint's ``actuatorfrcrange``, else ``torque_limits``, else none (with a warning).
    ``mode``: ``"replace"``; ``"keep"`` also replaces them, but only plain position servos on
    every joint, which the admittance law then drives through jaximp's own copy of them;
    ``"error"`` refuses them."""
    if mode not in ACTUATOR_MODES:
        raise ArmError(f"actuators={mode!r}: choose one of {ACTUATOR_MODES}")
    servos = [a for a in np.flatnonzero(~is_torque_motor(model))]
    if not servos:
        return ()
    names = [_name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a, "actuator") for a in servos]
    if mode == "error":
        raise ArmError(f"{path}: actuators {names} are not direct joint torque motors; load with "
                       "actuators='replace' (the default) to drive the joints with torque motors instead")
    not_joint = [n for a, n in zip(servos, names) if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT]
    if not_joint:
        raise ArmError(f"{path}: actuators {not_joint} drive tendons or sites of the arm, not its joints; "
                       "jaximp needs one actuator per joint")
    if mode == "keep":
        _check_drivable(model, servos, names, path)
    targets = [_spec_item(spec.actuators, spec.actuator, model, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in servos]
    kept = []
    for a, target in zip(servos, targets):
        j = int(model.actuator_trnid[a, 0])
        joint = _name(model, mujoco.mjtObj.mjOBJ_JOINT, j, "joint")
        gear = float(model.actuator_gear[a, 0])
        limited = bool(model.actuator_forcelimited[a])
        kept.append(Servo(
            name=_name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a, "actuator"), joint=joint, kind=_servo_kind(model, a),
            gainprm=tuple(float(x) for x in model.actuator_gainprm[a, :3]),
            biasprm=tuple(float(x) for x in model.actuator_biasprm[a, :3]),
            ctrlrange=tuple(float(x) for x in model.actuator_ctrlrange[a]) if model.actuator_ctrllimited[a] else None,
            forcerange=tuple(float(x) for x in model.actuator_forcerange[a]) if limited else None, gear=gear))
        spec.delete(target)
    for servo in kept:
        limit = np.inf
        if servo.forcerange is not None:
            limit = min(abs(servo.forcerange[0]), abs(servo.forcerange[1])) * abs(servo.gear)
        add_motor(spec, spec.joint(servo.joint), limit)
    return tuple(kept)


def _check_drivable(model: mujoco.MjModel, servos: list[int], names: list[str], path: Path) -> None:
    """``actuators="keep"``: jaximp evaluates the servos itself (:func:`jaximp.actuator.servo_torque`),
    which covers MuJoCo's stateless position servos on every joint."""
    if len(servos) != model.nu:
        raise ArmError(f"{path}: actuators='keep' needs a position servo on every joint, but "
                       f"{model.nu - len(servos)} actuators are torque motors; load with actuators='replace'")
    bad = [n for a, n in zip(servos, names)
           if _servo_kind(model, a) != "position" or model.actuator_dyntype[a] != mujoco.mjtDyn.mjDYN_NONE
           or model.actuator_gaintype[a] != mujoco.mjtGain.mjGAIN_FIXED]
    if bad:
        raise ArmError(f"{path}: actuators {bad} are not plain position servos (fixed gain, affine bias, no "
                       "activation dynamics), which is what actuators='keep' drives; load with actuators='replace'")


def servo_table(servos: tuple[Servo, ...], joint_names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The servos' parameters as ``(nv,)`` arrays in dof order (``"gain"``, ``"bias"`` ``(nv, 3)``,
    ``"ctrlrange"`` and ``"forcerange"`` ``(nv, 2)``, infinite where unlimited, ``"gear"``)."""
    by_joint = {s.joint: s for s in servos}
    rows = [by_joint[j] for j in joint_names]
    unlimited = (-np.inf, np.inf)
    return dict(
        gain=np.array([s.gainprm[0] for s in rows]),
        bias=np.array([s.biasprm for s in rows]),
        ctrlrange=np.array([s.ctrlrange or unlimited for s in rows]),
        forcerange=np.array([s.forcerange or unlimited for s in rows]),
        gear=np.array([s.gear for s in rows]),
    )


def add_motor(spec: mujoco.MjSpec, joint, limit: float) -> None:
    """A torque motor on ``joint``, every field set here: nothing comes from the file's default
    classes (Menagerie's top-level ``<position>`` defaults would make it a servo). Without a
    finite ``limit`` (N m) it falls back to the joint's ``actuatorfrcrange``; unlimited if that
    is unset too (:func:`jaximp.arm.load_arm` warns)."""
    if not np.isfinite(limit) and joint.actfrclimited != mujoco.mjtLimited.mjLIMITED_FALSE:
        lo, hi = joint.actfrcrange
        if (lo, hi) != (0.0, 0.0):
            limit = min(abs(lo), abs(hi))
    motor = spec.add_actuator(name=f"jaximp_motor_{joint.name}", target=joint.name)
    motor.trntype = mujoco.mjtTrn.mjTRN_JOINT
    motor.set_to_motor()
    motor.dyntype = mujoco.mjtDyn.mjDYN_NONE
    motor.gear = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    motor.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
    motor.actlimited = mujoco.mjtLimited.mjLIMITED_FALSE
    motor.inheritrange = 0.0
    if np.isfinite(limit):
        motor.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        motor.ctrlrange = [-limit, limit]
    else:
        motor.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE


def urdf_without_missing_meshes(path: Path) -> tuple[str, dict, list[str]]:
    """A URDF's text with the ``<visual>``/``<collision>`` elements whose mesh MuJoCo cannot read
    removed (a ``package://`` path, a file not next to the URDF, a ``.dae``), the meshes it can
    read as assets, and the names of those dropped. The dynamics needs only the inertials."""
    root = ET.parse(path).getroot()
    assets, dropped = {}, []
    for link in root.iter("link"):
        for kind in ("visual", "collision"):
            for element in list(link.findall(kind)):
                mesh = element.find("geometry/mesh")
                if mesh is None:
                    continue
                name = mesh.get("filename", "")
                # MuJoCo's URDF import keeps the file name only and looks for it next to the URDF.
                local = path.parent / Path(name.replace("package://", "")).name
                if local.suffix.lower() in _MESH_SUFFIXES and local.is_file():
                    assets[local.name] = local.read_bytes()
                else:
                    dropped.append(name)
                    link.remove(element)
    return ET.tostring(root, encoding="unicode"), assets, dropped


def warn_dropped_meshes(path: Path, dropped: list[str]) -> None:
    if dropped:
        shown = ", ".join(sorted(set(dropped))[:3]) + (" ..." if len(set(dropped)) > 3 else "")
        warnings.warn(f"{path}: {len(dropped)} mesh geometries dropped ({shown}): MuJoCo cannot read them "
                      "(put .stl/.obj files next to the URDF to keep them); the inertials are kept, so the "
                      "dynamics is unchanged", stacklevel=3)
