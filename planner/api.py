"""``Planner``: the Python API. The same documents as the CLI's JSON and the zenoh service.

The robot model is built once per process and shared; the scene and checker are built once per
Planner on first use (a worker keeps one Planner).
"""

from __future__ import annotations

import math
from functools import cached_property
from typing import Any

import numpy as np

from .errors import InvalidInput
from .ik import InverseKinematics
from .kinematics import Kinematics
from .poses import Pose, parse_joints
from .robot_model import JOINT_NAMES, RobotModel


class Planner:
    def __init__(self, scene: str = "default", robot: RobotModel | None = None):
        self.robot = robot or RobotModel.default()
        self.scene_name = scene
        self.kin = Kinematics(self.robot)
        self.iksolver = InverseKinematics(self.robot)

    # -- kinematics ---------------------------------------------------------------------------
    def fk(self, joints, link: str = "flange") -> dict[str, Any]:
        q = self.joints_within_limits(joints)
        T = self.kin.tcp(q) if link == "tcp" else self.kin.flange(q)
        return {"ok": True, "pose": Pose.from_matrix(T).to_dict(), "frame": "base", "link": link}

    def ik(self, request: dict) -> dict[str, Any]:
        """``{"position", "quaternion_wxyz"|"rpy", "all": bool, "seed": [6], "link": "flange"|"tcp"}``."""
        if not isinstance(request, dict):
            raise InvalidInput("an IK request must be an object with 'position' and 'quaternion_wxyz' or 'rpy'")
        req = dict(request)
        want_all = bool(req.pop("all", False))
        link = req.pop("link", "flange")
        if link not in ("flange", "tcp"):
            raise InvalidInput(f"'link' must be 'flange' or 'tcp', got {link!r}", field="link")
        seed = req.pop("seed", None)
        seed = np.zeros(6) if seed is None else parse_joints(seed, "seed")
        pose = Pose.from_dict(req, "pose")
        T = pose.matrix()
        if link == "tcp":
            T = self.iksolver.tcp_to_flange(T)
        res = self.iksolver.solve_all(T)
        if not res.ok:
            return {"ok": False, "error": {"code": res.reason, "message": res.detail + _IK_FIX[res.reason]}}
        if want_all:
            sols = [s.to_list() for s in res.solutions]
            turns = [[[float(v) for v in e] for e in s.equivalents[1:]] for s in res.solutions]
            return {"ok": True, "solutions": sols, "equivalent_turns": turns, "link": link}
        q = self.iksolver.solve_nearest(T, seed)
        return {"ok": True, "solutions": [[float(v) for v in q]], "link": link}

    def joints_within_limits(self, joints, field: str = "joints") -> np.ndarray:
        q = parse_joints(joints, field)
        bad = self.robot.limits.position_violations(q)
        if bad:
            i, v, lo, hi = bad[0]
            raise InvalidInput(
                f"'{field}': {JOINT_NAMES[i]} = {v:.4f} rad ({math.degrees(v):.1f} deg) is outside its limits "
                f"[{math.degrees(lo):.0f}, {math.degrees(hi):.0f}] deg; give a value inside them",
                code="joint_limits", field=field, joint=JOINT_NAMES[i],
            )
        return q


_IK_FIX = {
    "unreachable": "",
    "orientation_unreachable": "",
    "joint_limits": "; choose another orientation or position",
}
