"""Files the peers load (main .venv side): our URDF with J1/J4/J6 limited to +-pi, an SRDF that
disables the self pairs our allowed-collision matrix never checks, every scene of the problem set
in DESIGN's export format (base frame), and the limits/TCP offset the workers need.

Everything a peer sees comes from our own exporters (``export_urdf``, ``Scene.export``); the
workers only translate those primitives into the peer's own collision world.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from collision_models.arm import load_arm_acm
from planner.robot_model import RobotModel
from planner.scene import Scene
from planner.urdf_export import export_urdf

URDF_LINKS = ("link_base", "link1", "link2", "link3", "link4", "link5", "link6", "gripper")


def srdf_text(robot_name: str) -> str:
    """Disable every self pair our checker never checks: the arm ACM pairs (adjacent links and the
    wrist pairs that touch by construction) and pairs of links that never move relative to each other."""
    pairs = set()
    for a, b in load_arm_acm():
        if a in URDF_LINKS and b in URDF_LINKS:
            pairs.add(tuple(sorted((a, b))))
    # link_base and link1 are both static in our checker (link1's capsule lies on the J1 axis)
    pairs.add(("link1", "link_base"))
    lines = [f'<?xml version="1.0"?>\n<robot name="{robot_name}">']
    for a, b in sorted(pairs):
        lines.append(f'  <disable_collisions link1="{a}" link2="{b}" reason="Adjacent"/>')
    lines.append("</robot>\n")
    return "\n".join(lines)


def write_world(out: Path, scenes: list[str]) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    robot = RobotModel.default()
    (out / "xarm6_pi.urdf").write_text(export_urdf(robot, limit_wide_joints_to_pi=True))
    (out / "xarm6_pi.srdf").write_text(srdf_text(robot.name))
    sdir = out / "scenes"
    sdir.mkdir(exist_ok=True)
    for name in scenes:
        doc = Scene.load(name).export("base")
        (sdir / f"{name}.json").write_text(json.dumps(doc, indent=1))
    lim = robot.limits
    # static arm links vs world bodies our ACM never checks (the mount the arm stands on)
    world_acm = [list(p) for p in load_arm_acm() if ("mount" in p)]
    meta = {
        "urdf": str(out / "xarm6_pi.urdf"), "srdf": str(out / "xarm6_pi.srdf"), "scene_dir": str(sdir),
        "joint_velocity": list(lim.velocity), "joint_acceleration": list(lim.acceleration),
        "tcp_offset": np.asarray(robot.tcp_offset).tolist(), "arm_world_acm": world_acm,
        "links": list(URDF_LINKS),
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    return meta
