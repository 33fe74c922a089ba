"""The xArm6 robot model: parameters, limits, tool, and the pinocchio model built from them.

Built once (``RobotModel.default()``) and shared by every stage; each worker makes its own
``pinocchio.Data`` with ``createData()`` (pinocchio's model/data split). Every number here is
listed with its source in docs/MODEL.md.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
import pinocchio as pin

JOINT_NAMES: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 7))
N_JOINTS = 6
MAX_PAYLOAD_MODELS = 16  # pinocchio models kept per robot, one per payload (most recently used)

# Vendor geometry (the xArm6 URDF's joint origins, docs/MODEL.md): the upper arm runs 53.5 mm forward and
# 284.5 mm up from joint 2 to joint 3. The seed's L2 and theta2/3 offsets are derived from it.
_UPPER_ARM_X = 0.0535
_UPPER_ARM_Z = 0.2845
L1 = 0.267
L2 = math.hypot(_UPPER_ARM_X, _UPPER_ARM_Z)  # 0.289487 m (seed: 289.49 mm)
L3 = 0.0775
L4 = 0.3425
L5 = 0.076
L6 = 0.097
THETA2_OFFSET = -math.atan2(_UPPER_ARM_Z, _UPPER_ARM_X)  # -1.384897 rad (seed: -1.3849)
THETA3_OFFSET = -THETA2_OFFSET


@dataclass(frozen=True)
class DHRow:
    """One row of a modified (Craig) DH table: T = RotX(alpha) TransX(a) RotZ(theta+offset) TransZ(d)."""

    a: float
    alpha: float
    d: float
    theta_offset: float = 0.0

    def transform(self, theta: float) -> np.ndarray:
        ca, sa = math.cos(self.alpha), math.sin(self.alpha)
        ct, st = math.cos(theta + self.theta_offset), math.sin(theta + self.theta_offset)
        return np.array(
            [
                [ct, -st, 0.0, self.a],
                [st * ca, ct * ca, -sa, -sa * self.d],
                [st * sa, ct * sa, ca, ca * self.d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )


# Seed Tables 2-3 with one correction: row 4's alpha is -pi/2, not -pi (see docs/MODEL.md; with
# -pi the zero-pose flange lands at (207, -439.5, 551.5) mm instead of the vendor's (207, 0, 112)).
MDH_TABLE: tuple[DHRow, ...] = (
    DHRow(0.0, 0.0, L1),
    DHRow(0.0, -math.pi / 2, 0.0, THETA2_OFFSET),
    DHRow(L2, 0.0, 0.0, THETA3_OFFSET),
    DHRow(L3, -math.pi / 2, L4),
    DHRow(0.0, math.pi / 2, 0.0),
    DHRow(L5, -math.pi / 2, L6),
)


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, SI units (rad, rad/s, rad/s^2, rad/s^3, N m), joint order J1..J6."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    velocity: tuple[float, ...]
    acceleration: tuple[float, ...]
    jerk: tuple[float, ...]
    torque: tuple[float, ...]

    @staticmethod
    def manufacturer(
        acceleration: float | tuple[float, ...] = 5.0, jerk: float | tuple[float, ...] = 50.0
    ) -> "JointLimits":
        d = math.radians
        per = lambda v: tuple(float(v) for _ in range(N_JOINTS)) if np.isscalar(v) else tuple(map(float, v))
        return JointLimits(
            lower=(d(-360), d(-118), d(-225), d(-360), d(-97), d(-360)),
            upper=(d(360), d(120), d(11), d(360), d(180), d(360)),
            velocity=per(d(180)),
            acceleration=per(acceleration),
            jerk=per(jerk),
            torque=(50.0, 50.0, 32.0, 32.0, 32.0, 20.0),
        )

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(getattr(self, k)) for k in ("lower", "upper", "velocity", "acceleration", "jerk", "torque")}

    def within_position(self, q, tol: float = 1e-9) -> bool:
        q = np.asarray(q)
        return bool(np.all(q >= np.asarray(self.lower) - tol) and np.all(q <= np.asarray(self.upper) + tol))

    def position_violations(self, q, tol: float = 1e-9) -> list[tuple[int, float, float, float]]:
        """(joint index, value, lower, upper) for every joint outside its range."""
        out = []
        for i, v in enumerate(np.asarray(q, dtype=float)):
            if v < self.lower[i] - tol or v > self.upper[i] + tol:
                out.append((i, float(v), self.lower[i], self.upper[i]))
        return out


@dataclass(frozen=True)
class LinkInertial:
    """Mass (kg), centre of mass (m) and inertia about the CoM (kg m^2), in the vendor URDF link frame."""

    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float, float, float, float]  # ixx ixy ixz iyy iyz izz


# Masses and CoMs: seed Table 4 (mm -> m), which reproduces the vendor's inertial file
# "xarm6_type6_HT_BR" except for link 4's CoM z (+26 in the table, -26 mm there; corrected, see
# docs/MODEL.md). Inertia tensors: that vendor file (Table 4 gives none).
LINK_INERTIALS: tuple[LinkInertial, ...] = (
    LinkInertial(2.177, (0.00015, 0.02724, -0.01357), (0.005433, 9.864e-06, -2.68e-05, 0.004684, -0.000826936, 0.0031118)),
    LinkInertial(2.011, (0.0367, -0.2209, 0.03356), (0.0271342, 0.004736, 0.00068673, 0.0053854, -0.0047834, 0.0262093)),
    LinkInertial(1.725, (0.06977, 0.1135, 0.0116), (0.006085, -0.0015, 0.0009558, 0.0036652, 0.0018091, 0.0057045)),
    LinkInertial(1.211, (-0.0002, 0.0200, -0.0260), (0.0046981, -6.486e-06, -1.404e-05, 0.0042541, -0.0002877, 0.00123664)),
    LinkInertial(1.206, (0.06387, 0.0293, 0.0035), (0.0013483, -0.00042677, 0.00028758, 0.00175694, 0.0001244, 0.002207)),
    LinkInertial(0.17, (0.0, -0.00677, -0.01098), (9.3e-05, 0.0, 0.0, 5.87e-05, -3.6e-06, 0.000132)),
)

# The vendor URDF's link-2 frame is the MDH frame 2 rotated by -theta2_offset about z (the URDF puts
# the offset in the joint-3 origin instead); every other link frame coincides (docs/MODEL.md).
_URDF_TO_MDH_ROT = {1: pin.utils.rotate("z", -THETA2_OFFSET)}


@dataclass(frozen=True)
class Tool:
    """End effector: TCP offset from the flange (translation, m; rotation as rpy, rad), mass, CoM in the flange frame."""

    name: str = "xarm_gripper"
    tcp_xyz: tuple[float, float, float] = (0.0, 0.0, 0.172)
    tcp_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mass: float = 0.82
    com: tuple[float, float, float] = (0.0, 0.0, 0.058)
    # Principal inertia about the CoM (kg m^2): a solid cylinder r = 40 mm, h = 100 mm of the tool's mass.
    inertia_diag: tuple[float, float, float] = (0.00101, 0.00101, 0.000656)
    # Collision envelope of the gripper, as a capsule along the flange z from the flange face.
    radius: float = 0.045

    def tcp_transform(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = pin.rpy.rpyToMatrix(*self.tcp_rpy)
        T[:3, 3] = self.tcp_xyz
        return T

    @staticmethod
    def none() -> "Tool":
        return Tool(name="none", tcp_xyz=(0.0, 0.0, 0.0), mass=0.0, com=(0.0, 0.0, 0.0), inertia_diag=(0.0, 0.0, 0.0), radius=0.04)

    def inertia(self) -> pin.Inertia:
        return pin.Inertia(self.mass, np.asarray(self.com, float), np.diag(self.inertia_diag))


RATED_PAYLOAD_KG = 5.0


def _mdh_placement(row: DHRow) -> pin.SE3:
    """Joint placement in its parent: RotX(alpha) TransX(a) TransZ(d) RotZ(offset) (z-ops commute)."""
    T = row.transform(0.0)
    return pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())


def _inertia_in_mdh(i: int, li: LinkInertial) -> pin.Inertia:
    ixx, ixy, ixz, iyy, iyz, izz = li.inertia
    I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    c = np.asarray(li.com, dtype=float)
    R = _URDF_TO_MDH_ROT.get(i)
    if R is not None:
        c = R @ c
        I = R @ I @ R.T
    return pin.Inertia(li.mass, c, I)


@dataclass(frozen=True)
class RobotModel:
    """The arm, its limits and its tool. Immutable; heavy pinocchio models are built lazily once."""

    limits: JointLimits = field(default_factory=JointLimits.manufacturer)
    tool: Tool = field(default_factory=Tool)
    dh: tuple[DHRow, ...] = MDH_TABLE
    inertials: tuple[LinkInertial, ...] = LINK_INERTIALS
    rated_payload_kg: float = RATED_PAYLOAD_KG
    name: str = "xarm6"

    @staticmethod
    def default() -> "RobotModel":
        return _DEFAULT

    def with_tool(self, tool: Tool) -> "RobotModel":
        return replace(self, tool=tool)

    def with_limits(self, limits: JointLimits) -> "RobotModel":
        return replace(self, limits=limits)

    # -- pinocchio ---------------------------------------------------------------------------
    @cached_property
    def pin_model(self) -> pin.Model:
        """Arm + tool (no payload). Frames: link1..link6, flange, tcp."""
        return self.pin_model_with_payload(0.0)

    def pin_model_with_payload(self, payload_kg: float) -> pin.Model:
        """A pinocchio model whose last body also carries the tool and a point payload at the TCP.

        One per payload, the ``MAX_PAYLOAD_MODELS`` most recently used kept (a payload is a request's
        number: a client sending many must not grow a worker without bound). A plain ordered dict in
        the instance, so that the model still pickles."""
        key = round(float(payload_kg), 9)
        cache = self.__dict__.setdefault("_payload_models", OrderedDict())
        if key in cache:
            cache.move_to_end(key)
            return cache[key]
        model = cache[key] = self._build(key)
        while len(cache) > MAX_PAYLOAD_MODELS:
            cache.popitem(last=False)
        return model

    def _build(self, payload_kg: float) -> pin.Model:
        m = pin.Model()
        m.name = self.name
        parent = 0
        for i, row in enumerate(self.dh):
            jid = m.addJoint(
                parent,
                pin.JointModelRZ(),
                _mdh_placement(row),
                JOINT_NAMES[i],
                np.array([self.limits.torque[i]]),
                np.array([self.limits.velocity[i]]),
                np.array([self.limits.lower[i]]),
                np.array([self.limits.upper[i]]),
            )
            inertia = _inertia_in_mdh(i, self.inertials[i])
            if i == N_JOINTS - 1:
                if self.tool.mass > 0:
                    inertia = inertia + self.tool.inertia()
                if payload_kg > 0:
                    inertia = inertia + pin.Inertia(payload_kg, np.asarray(self.tool.tcp_xyz, float), np.zeros((3, 3)))
            m.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
            m.addFrame(pin.Frame(f"link{i + 1}", jid, pin.SE3.Identity(), pin.FrameType.BODY))
            parent = jid
        m.addFrame(pin.Frame("flange", parent, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
        Ttcp = self.tool.tcp_transform()
        m.addFrame(pin.Frame("tcp", parent, pin.SE3(Ttcp[:3, :3], Ttcp[:3, 3]), pin.FrameType.OP_FRAME))
        return m

    @cached_property
    def tcp_offset(self) -> np.ndarray:
        return self.tool.tcp_transform()

    @cached_property
    def flange_frame_id(self) -> int:
        return self.pin_model.getFrameId("flange")

    @cached_property
    def tcp_frame_id(self) -> int:
        return self.pin_model.getFrameId("tcp")


_DEFAULT = RobotModel()
