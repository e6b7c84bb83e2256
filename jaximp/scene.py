"""Contact scenes: the arm plus a compliant plane (wall or table) touched by a sphere at the end effector.

Only the end-effector sphere and the plane collide (the arm's own geoms never do). The contact
is soft (``solref``/``solimp``): inside the plane the force is smooth in the penetration. At
touchdown it jumps by the contact's damping times the approach speed, scaled by the impedance at
zero penetration (``solimp``'s ``dmin``, 0.9 by MuJoCo's default); with
:data:`SOFT_ONSET_SOLIMP` it starts from nearly zero instead, which gradients through a
touchdown need (README, "Gradients through a touchdown").
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from jaximp.arm import Arm
from jaximp.errors import JaximpError

EE_GEOM = "jaximp_ee_sphere"
PLANE_GEOM = "jaximp_plane"
# MuJoCo's default solimp but for dmin: the impedance rises from 1e-4 at zero penetration to 0.95
# at 1 mm, so the force starts continuously at touchdown. On the contact task (experiments/
# contact_onset.py) the loss jumped by up to 0.012 as the touchdown moved by a step with dmin 0.9;
# with 0.01 its slope over a scan was within 2 % of the gradient's, with 1e-3 within 0.1 %, and
# with 1e-4 no jump was seen.
SOFT_ONSET_SOLIMP = (1e-4, 0.95, 0.001, 0.5, 2.0)
# Above this dmin tune warns that a gradient through a touchdown can mislead (GradientWarning).
HARD_ONSET_DMIN = 0.01


@dataclasses.dataclass(frozen=True)
class Wall:
    """A plane through ``point`` with unit ``normal`` pointing towards the arm (free space).

    Attributes:
      point, normal: ``(3,)`` in base axes (m). A table is ``Wall(point=(0, 0, h), normal=(0, 0, 1))``.
      solref: MuJoCo ``(timeconst s, dampratio)`` of the contact; larger timeconst is softer.
      solimp: MuJoCo contact impedance ``(dmin, dmax, width m, midpoint, power)``; for gradients
        through a touchdown use :data:`jaximp.scene.SOFT_ONSET_SOLIMP` (see the module docstring).
      friction: sliding friction coefficient; 0 makes a frictionless contact (normal force only),
        above 0 a condim-3 contact (MuJoCo's pyramidal cone unless the model chooses elliptic).
      radius: radius (m) of the end-effector contact sphere, centred on the ee site.

    Example:
      >>> table = Wall(point=(0.5, 0.0, 0.48), normal=(0.0, 0.0, 1.0))   # a table top at z = 0.48 m
      >>> table.condim
      1
    """

    point: tuple = (0.7, 0.0, 0.5)
    normal: tuple = (-1.0, 0.0, 0.0)
    solref: tuple = (0.01, 1.0)
    solimp: tuple = (0.9, 0.95, 0.001, 0.5, 2.0)
    friction: float = 0.0
    radius: float = 0.01

    def __post_init__(self):
        point, normal = np.asarray(self.point, float), np.asarray(self.normal, float)
        if point.shape != (3,) or normal.shape != (3,) or not np.all(np.isfinite(point)):
            raise JaximpError(f"Wall needs a (3,) point and a (3,) normal, got {self.point!r} and {self.normal!r}")
        if not np.linalg.norm(normal) > 1e-9:
            raise JaximpError("Wall normal must be non-zero")
        if not (self.solref[0] > 0 and self.solref[1] > 0):
            raise JaximpError(f"Wall solref (timeconst, dampratio) must be positive, got {self.solref!r}")
        solimp = np.asarray(self.solimp, float)
        if solimp.shape != (5,) or not (0 < solimp[0] < 1 and 0 < solimp[1] < 1 and solimp[2] >= 0 and 0 <= solimp[3] <= 1
                                         and solimp[4] >= 1):
            raise JaximpError(f"Wall solimp (dmin, dmax, width, midpoint, power) needs 0 < dmin, dmax < 1, width >= 0, "
                              f"0 <= midpoint <= 1 and power >= 1, got {self.solimp!r}")
        if not (self.friction >= 0 and self.radius > 0):
            raise JaximpError(f"Wall friction must be >= 0 and radius > 0, got {self.friction!r}, {self.radius!r}")
        object.__setattr__(self, "point", tuple(float(v) for v in point))
        object.__setattr__(self, "normal", tuple(float(v) for v in normal / np.linalg.norm(normal)))
        object.__setattr__(self, "solref", tuple(float(v) for v in self.solref))
        object.__setattr__(self, "solimp", tuple(float(v) for v in self.solimp))

    @property
    def condim(self) -> int:
        return 1 if self.friction == 0 else 3


def stack_walls(walls) -> tuple[Wall, np.ndarray, np.ndarray, np.ndarray]:
    """Several walls as one scene with per-wall ``point (N, 3)``, ``solref (N, 2)`` and
    ``normal (N, 3)``: they may differ in placement, orientation and stiffness, but must share
    solimp, friction and contact radius (those shape the compiled program).

    Returns:
      ``(first wall, points, solrefs, normals)``.
    """
    walls = list(walls)
    if not walls or not all(isinstance(w, Wall) for w in walls):
        raise JaximpError("per-setting scenes must be a sequence of jaximp.Wall, one per setting")
    first = walls[0]
    for i, w in enumerate(walls):
        if (w.solimp, w.friction, w.radius) != (first.solimp, first.friction, first.radius):
            raise JaximpError(f"wall {i} differs from wall 0 in solimp, friction or radius; per-setting walls may "
                              "only differ in point, normal and solref")
    return first, np.array([w.point for w in walls]), np.array([w.solref for w in walls]), np.array([w.normal for w in walls])


@functools.lru_cache(maxsize=16)
def contact_arm(arm: Arm, wall: Wall) -> Arm:
    """The arm with the wall and an end-effector contact sphere added (same joints and motors)."""
    spec = arm.spec.copy()
    site = spec.site(arm.ee_site)
    # Both geoms carry the contact parameters (MuJoCo combines the pair's values).
    contact = dict(
        condim=wall.condim, friction=[wall.friction, 0.005, 0.0001], solref=list(wall.solref), solimp=list(wall.solimp)
    )
    site.parent.add_geom(
        name=EE_GEOM, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[wall.radius, 0, 0], pos=site.pos,
        contype=2, conaffinity=0, mass=0, group=2, **contact,
    )
    quat = Rotation.align_vectors([wall.normal], [[0, 0, 1]])[0].as_quat(scalar_first=True)
    spec.worldbody.add_geom(
        name=PLANE_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.01], pos=list(wall.point), quat=quat.tolist(),
        contype=0, conaffinity=2, rgba=[0.6, 0.7, 0.8, 0.5], **contact,
    )
    model = spec.compile()
    return dataclasses.replace(arm, mj_model=model, spec=spec, _mjx_cache={})
