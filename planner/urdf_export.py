"""Export the robot model as URDF: MDH link frames, the model's inertials and limits, and primitive
collision shapes (each capsule of collision_models/arm.yaml as a cylinder plus two end spheres,
since URDF has no standard capsule). Loadable by pinocchio, MuJoCo, mplib and RViz.
"""

from __future__ import annotations

import math
from xml.sax.saxutils import quoteattr

import numpy as np
import pinocchio as pin

from collision_models.arm import load_arm_shapes

from .robot_model import JOINT_NAMES, N_JOINTS, RobotModel, _inertia_in_mdh


def _origin(T: np.ndarray) -> str:
    xyz = " ".join(f"{v:.17g}" for v in T[:3, 3])
    rpy = " ".join(f"{v:.17g}" for v in pin.rpy.matrixToRpy(T[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def _inertial(mass: float, com, I) -> str:
    T = np.eye(4)
    T[:3, 3] = com
    return (
        f"<inertial>{_origin(T)}<mass value=\"{mass:.9g}\"/>"
        f'<inertia ixx="{I[0, 0]:.9g}" ixy="{I[0, 1]:.9g}" ixz="{I[0, 2]:.9g}" '
        f'iyy="{I[1, 1]:.9g}" iyz="{I[1, 2]:.9g}" izz="{I[2, 2]:.9g}"/></inertial>'
    )


def _capsule_collisions(radius: float, a, b) -> list[str]:
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    out = []
    for p in (a, b):
        T = np.eye(4)
        T[:3, 3] = p
        out.append(f'<collision>{_origin(T)}<geometry><sphere radius="{radius:.6g}"/></geometry></collision>')
    if length > 1e-9:
        z = axis / length
        # rotation taking local z to the capsule axis
        R = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), z).toRotationMatrix()
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = (a + b) / 2
        out.append(
            f'<collision>{_origin(T)}<geometry><cylinder radius="{radius:.6g}" length="{length:.6g}"/></geometry></collision>'
        )
    return out


def export_urdf(robot: RobotModel | None = None, limit_wide_joints_to_pi: bool = False) -> str:
    """URDF text. ``limit_wide_joints_to_pi`` narrows J1/J4/J6 to +-pi (for peers that accept 2pi-shifted goals)."""
    robot = robot or RobotModel.default()
    shapes = load_arm_shapes()
    by_link: dict[str, list[str]] = {}
    for s in shapes:
        by_link.setdefault(s.link, []).extend(_capsule_collisions(s.radius, s.a, s.b))

    lim = robot.limits
    parts = [f'<?xml version="1.0"?>\n<robot name={quoteattr(robot.name)}>']
    parts.append(f'<link name="link_base">{"".join(by_link.get("link_base", []))}</link>')
    parent = "link_base"
    for i, row in enumerate(robot.dh):
        link = f"link{i + 1}"
        inertia = _inertia_in_mdh(i, robot.inertials[i])
        inert = _inertial(inertia.mass, inertia.lever, inertia.inertia)
        parts.append(f'<link name="{link}">{inert}{"".join(by_link.get(link, []))}</link>')
        lo, hi = lim.lower[i], lim.upper[i]
        if limit_wide_joints_to_pi and i in (0, 3, 5):
            lo, hi = max(lo, -math.pi), min(hi, math.pi)
        parts.append(
            f'<joint name="{JOINT_NAMES[i]}" type="revolute"><parent link="{parent}"/><child link="{link}"/>'
            f"{_origin(row.transform(0.0))}<axis xyz=\"0 0 1\"/>"
            f'<limit lower="{lo:.12g}" upper="{hi:.12g}" effort="{lim.torque[i]:.6g}" velocity="{lim.velocity[i]:.9g}"/></joint>'
        )
        parent = link
    # Tool: a fixed link carrying the tool's mass (pinocchio and MuJoCo merge it into link6).
    tool = robot.tool
    tool_inert = _inertial(tool.mass, tool.com, np.diag(tool.inertia_diag)) if tool.mass > 0 else ""
    parts.append(f'<link name="gripper">{tool_inert}{"".join(by_link.get("gripper", []))}</link>')
    parts.append('<joint name="gripper_fixed" type="fixed"><parent link="link6"/><child link="gripper"/>'
                 '<origin xyz="0 0 0" rpy="0 0 0"/></joint>')
    parts.append('<link name="tcp"/>')
    parts.append(f'<joint name="tcp_fixed" type="fixed"><parent link="link6"/><child link="tcp"/>{_origin(robot.tcp_offset)}</joint>')
    parts.append("</robot>\n")
    assert len(robot.dh) == N_JOINTS
    return "\n".join(parts)
