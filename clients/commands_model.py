"""CLI commands about the robot model: fk, ik, model, export-urdf."""

from __future__ import annotations

import math
from pathlib import Path

from core.errors import InvalidInput

from .cli import angles, command, esc, fixed, num, render_written

TOOL_DOWN_RPY = (math.pi, 0.0, 0.0)  # the default goal orientation of `plan` and `ik`: the tool pointing down


def _pose_table(pose: dict, title: str):
    from rich.table import Table

    t = Table(title=title)
    for c in ("", "x", "y", "z", ""):
        t.add_column(esc(c), justify="right")
    t.add_row(esc("position [mm]"), *(fixed(v * 1000) for v in pose["position"]), "")
    t.add_row(esc("roll, pitch, yaw [deg]"), *(fixed(math.degrees(v)) for v in pose["rpy"]), "fixed axes XYZ")
    w, x, y, z = pose["quaternion_wxyz"]
    t.add_row("quaternion x, y, z; w", *(num(v, 4) for v in (x, y, z)), f"w {num(w, 4)}")
    return t


def render_fk(doc: dict, console) -> None:
    console.print(_pose_table(doc["pose"], f"{doc['link']} pose in the {doc['frame']} frame"))


def _joint_row(q) -> list[str]:
    return [fixed(math.degrees(v)) for v in q]


def render_ik(doc: dict, console) -> None:
    from rich.table import Table

    sols = doc["solutions"]
    many = "equivalent_turns" in doc
    t = Table(title=(f"{len(sols)} IK solutions" if many else "IK solution nearest to the seed") + f" ({doc['link']})")
    t.add_column("#", justify="right")
    for j in range(6):
        t.add_column(esc(f"J{j + 1} [deg]"), justify="right")
    for i, q in enumerate(sols):
        t.add_row(str(i + 1), *_joint_row(q))
    console.print(t)
    if many:
        n = sum(len(e) for e in doc["equivalent_turns"])
        if n:
            console.print(f"and {n} turn-equivalents (J1, J4 or J6 ± 360°, same pose); `--json` lists them")


def _planner():
    from planner.api import Planner

    return Planner()


def _fk(args) -> dict:
    link = "tcp" if args.tcp else "flange"
    doc = _planner().fk(angles(args.joints, args.deg), link=link)
    if args.mm:
        doc["pose"]["position_mm"] = [v * 1000.0 for v in doc["pose"]["position"]]
    return doc


def _ik(args) -> dict:
    if args.rpy is not None and args.quaternion is not None:
        raise InvalidInput("give one of --rpy R P Y or --quaternion W X Y Z, not both", code="invalid_arguments")
    pos = [v / 1000.0 for v in args.position] if args.mm else list(args.position)
    req: dict = {"position": pos, "all": args.all, "link": "tcp" if args.tcp else "flange"}
    if args.quaternion is not None:
        req["quaternion_wxyz"] = list(args.quaternion)
    else:  # as `plan`: the tool pointing down unless told otherwise
        req["rpy"] = angles(args.rpy, args.deg) if args.rpy is not None else list(TOOL_DOWN_RPY)
    if args.seed is not None:
        req["seed"] = angles(args.seed, args.deg)
    doc = _planner().ik(req)
    if doc.get("ok") and args.deg:
        doc["solutions_deg"] = [[math.degrees(v) for v in s] for s in doc["solutions"]]
    return doc


def _export_urdf(args) -> dict:
    from planner.urdf_export import export_urdf

    text = export_urdf(limit_wide_joints_to_pi=args.limit_wide_joints)
    if args.out:
        Path(args.out).write_text(text)
        return {"ok": True, "path": str(args.out), "bytes": len(text)}
    if args.json:  # exactly one JSON object: the URDF as a string
        return {"ok": True, "urdf": text}
    print(text, end="")
    return None


def model_summary() -> dict:
    from planner.robot_model import JOINT_NAMES, RobotModel

    r = RobotModel.default()
    lim = r.limits
    return {
        "ok": True,
        "name": r.name,
        "dh_modified": [{"i": i + 1, "a_m": row.a, "alpha_rad": row.alpha, "d_m": row.d, "theta_offset_rad": row.theta_offset}
                        for i, row in enumerate(r.dh)],
        "joints": [{"name": JOINT_NAMES[i], "lower_rad": lim.lower[i], "upper_rad": lim.upper[i], "velocity_rad_s": lim.velocity[i],
                    "acceleration_rad_s2": lim.acceleration[i], "jerk_rad_s3": lim.jerk[i], "torque_nm": lim.torque[i]} for i in range(6)],
        "links": [{"name": f"link{i + 1}", "mass_kg": li.mass, "com_m": list(li.com)} for i, li in enumerate(r.inertials)],
        "tool": {"name": r.tool.name, "tcp_xyz_m": list(r.tool.tcp_xyz), "mass_kg": r.tool.mass},
        "rated_payload_kg": r.rated_payload_kg,
    }


def render_model(doc: dict, console) -> None:
    from rich.table import Table

    t = Table(title="xArm6 modified DH (corrected; see docs/MODEL.md)")
    for c in ("i", "a [mm]", "alpha [deg]", "d [mm]", "theta offset [deg]"):
        t.add_column(esc(c), justify="right")
    for r in doc["dh_modified"]:
        t.add_row(str(r["i"]), f"{r['a_m'] * 1000:.2f}", f"{math.degrees(r['alpha_rad']):.1f}", f"{r['d_m'] * 1000:.1f}",
                  f"{math.degrees(r['theta_offset_rad']):.3f}")
    console.print(t)
    j = Table(title="Joint limits")
    for c in ("joint", "lower [deg]", "upper [deg]", "vel [deg/s]", "acc [rad/s²]", "jerk [rad/s³]", "torque [N·m]"):
        j.add_column(esc(c), justify="right")
    for r in doc["joints"]:
        j.add_row(r["name"], f"{math.degrees(r['lower_rad']):.0f}", f"{math.degrees(r['upper_rad']):.0f}",
                  f"{math.degrees(r['velocity_rad_s']):.0f}", f"{r['acceleration_rad_s2']:g}", f"{r['jerk_rad_s3']:g}", f"{r['torque_nm']:g}")
    console.print(j)
    m = Table(title="Link masses and centres of mass (vendor URDF link frames)")
    for c in ("link", "mass [kg]", "CoM [mm]"):
        m.add_column(esc(c), justify="right")
    for r in doc["links"]:
        m.add_row(r["name"], f"{r['mass_kg']:.3f}", ", ".join(f"{v * 1000:.2f}" for v in r["com_m"]))
    tool = doc["tool"]
    m.add_row(f"tool: {tool['name']}", f"{tool['mass_kg']:.3f}", f"TCP at {tool['tcp_xyz_m'][2] * 1000:.0f} mm")
    console.print(m)


def _model(args) -> dict:
    return model_summary()


def register(sub, common) -> None:
    p = command(sub, common, "fk", "Forward kinematics: the flange (or TCP) pose in the base frame.", _fk, render_fk)
    p.add_argument("--joints", nargs=6, type=float, required=True, metavar="J", help="J1..J6 (rad, or deg with --deg)")
    p.add_argument("--deg", action="store_true", help="joint angles in degrees")
    p.add_argument("--mm", action="store_true", help="also report the position in millimetres")
    p.add_argument("--tcp", action="store_true", help="report the tool centre point instead of the flange")

    p = command(sub, common, "ik", "Inverse kinematics of a flange (or TCP) pose: nearest solution, or all with --all.", _ik,
                render_ik)
    p.add_argument("--position", nargs=3, type=float, required=True, metavar=("X", "Y", "Z"), help="metres (mm with --mm)")
    p.add_argument("--rpy", nargs=3, type=float, metavar=("R", "P", "Y"),
                   help="fixed-axis XYZ angles (rad, deg with --deg; default: tool pointing down, as `plan`)")
    p.add_argument("--quaternion", nargs=4, type=float, metavar=("W", "X", "Y", "Z"))
    p.add_argument("--seed", nargs=6, type=float, metavar="J", help="return the solution nearest to this configuration")
    p.add_argument("--all", action="store_true", help="return every distinct solution")
    p.add_argument("--deg", action="store_true")
    p.add_argument("--mm", action="store_true")
    p.add_argument("--tcp", action="store_true", help="the pose is the TCP's, not the flange's")

    command(sub, common, "model", "Show the robot model: DH rows, limits, masses.", _model, render_model)

    p = command(sub, common, "export-urdf", "Write the robot as URDF with primitive collision shapes.", _export_urdf,
                render_written)
    p.add_argument("--out", help="file to write (default: stdout)")
    p.add_argument("--limit-wide-joints", action="store_true", help="narrow J1/J4/J6 to ±π (for tools that accept 2π-shifted goals)")
