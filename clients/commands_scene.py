"""CLI commands about the collision world: check, export-scene, scene (a picture), scenes (list)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from core.errors import InvalidInput, SceneError

from .cli import angles, command, esc, render_written


def _joints(args) -> np.ndarray | None:
    if args.joints is None:
        return None
    q = angles(args.joints, args.deg)
    from core.poses import parse_joints
    from planner.robot_model import JOINT_NAMES, RobotModel

    q = parse_joints(q)
    bad = RobotModel.default().limits.position_violations(q)
    if bad:
        i, v, lo, hi = bad[0]
        raise InvalidInput(f"'joints': {JOINT_NAMES[i]} = {math.degrees(v):.1f} deg is outside its limits "
                           f"[{math.degrees(lo):.0f}, {math.degrees(hi):.0f}] deg; give a value inside them",
                           code="joint_limits", field="joints")
    return q


def _scene(name: str):
    from planner.scene import Scene

    return Scene.load(name)


def _checker(name: str, attached: str | None = None):
    from planner.collision import CollisionChecker

    c = CollisionChecker(_scene(name))
    return c.with_attached(attached) if attached else c


def _check(args) -> dict:
    q = _joints(args)
    rep = _checker(args.scene, args.attached).check(q)
    doc = rep.to_dict()
    doc["scene"] = args.scene
    return doc


def _export(args) -> dict:
    doc = _scene(args.scene).export(frame=args.frame)
    if args.out:
        text = json.dumps(doc, indent=1)
        try:
            Path(args.out).write_text(text + "\n")
        except OSError as e:
            raise InvalidInput(f"cannot write {args.out}: {e.strerror}; choose a writable path", field="out") from None
        return {"ok": True, "path": str(args.out), "frame": args.frame, "bodies": len(doc["bodies"]),
                "targets": len(doc["targets"])}
    return {"ok": True, **doc}


def _scenes(args) -> dict:
    from collision_models.loader import list_scenes, load_scene_spec

    out = []
    for n in list_scenes():
        s = load_scene_spec(n)
        out.append({"name": n, "adl": list(s.adl), "description": s.description, "bodies": len(s.bodies),
                    "targets": [t.name for t in s.targets]})
    return {"ok": True, "scenes": out}


def _picture(args) -> dict:
    if not args.out.lower().endswith(".png"):
        raise InvalidInput(f"--out {args.out!r} must end in .png", field="out")
    q = _joints(args)
    where = "arm as given"
    if q is None:  # the arm is part of the picture: at its rest pose unless told otherwise
        from core.arm import HOME

        q, where = np.array(HOME), "arm at rest (HOME)"
    sc = _scene(args.scene)
    checker = _checker(args.scene, args.attached)
    report = checker.check(q) if q is not None else None
    try:
        draw_scene(sc, args.out, q=q, checker=checker, title=f"scene {sc.name!r}, {where}" + (
            f" - {'COLLISION' if report.collision else 'free'}, clearance {report.min_clearance_m * 1000:.0f} mm" if report else ""))
    except OSError as e:
        raise InvalidInput(f"cannot write {args.out}: {e.strerror}; choose a writable path", field="out") from None
    doc = {"ok": True, "path": args.out, "scene": sc.name, "joints": [float(v) for v in q]}
    if report:
        doc.update(collision=report.collision, min_clearance_m=report.min_clearance_m, closest=list(report.closest))
    return doc


_COLORS = {"wheelchair": "#7f7f7f", "user": "#e3a06b", "environment": "#5b8fd6", "arm": "#c0392b", "attached": "#27ae60"}


def draw_scene(scene, path: str, q=None, checker=None, title: str = "") -> None:
    """Top and lateral views (wheelchair frame) of every body as its outline, plus the arm at ``q``."""
    from collision_models.geometry import outline  # here: it loads fcl and pinocchio, which other commands skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.spatial import ConvexHull

    fig, axes = plt.subplots(1, 2, figsize=(13, 6.5))
    views = (("top view (x forward, y left)", 0, 1), ("lateral view from the right (x forward, z up)", 0, 2))
    shapes = [(b.group, b.shape, b.size, scene.mount @ b.T, b.name) for b in scene.bodies if b.name != "floor"]
    if q is not None and checker is not None:
        F = checker._frames(np.asarray(q, float)[None])[0]
        for m in checker._mov:
            T = scene.mount @ F[m.frame] @ m.local
            L = float(np.linalg.norm(m.b - m.a))
            if m.attached:
                obj = next(o for o in checker.attached if o.name == m.name)
                shapes.append(("attached", obj.shape, obj.size, T, m.name))
            else:
                shapes.append(("arm", "capsule" if L > 0 else "sphere", (m.radius, L) if L > 0 else (m.radius,), T, m.name))
    order = {"environment": 0, "wheelchair": 1, "user": 2, "arm": 3, "attached": 4}
    shapes.sort(key=lambda s: order[s[0]])
    for ax, (label, i, j) in zip(axes, views):
        for group, shape, size, T, name in shapes:
            pts = outline(shape, size, T)
            P = pts[:, [i, j]]
            try:
                hull = P[ConvexHull(P).vertices]
            except Exception:
                hull = P
            ax.fill(hull[:, 0], hull[:, 1], color=_COLORS[group], alpha=0.35 if group != "arm" else 0.6,
                    edgecolor=_COLORS[group], linewidth=0.8)
        for t in scene.spec.targets:
            p = np.asarray(t.pose.position)
            ax.plot(p[i], p[j], "k+", ms=9)
            ax.annotate(t.name, (p[i], p[j]), fontsize=7, xytext=(3, 3), textcoords="offset points")
        if j == 2:
            ax.axhline(0.0, color="k", linewidth=0.8)
        ax.set_title(label)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]" if j == 1 else "z [m]")
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
    present = [g for g in _COLORS if any(s[0] == g for s in shapes)]  # the legend names only what is drawn
    handles = [plt.Rectangle((0, 0), 1, 1, color=_COLORS[g], alpha=0.5) for g in present]
    fig.legend(handles, present, loc="lower center", ncol=len(present))
    fig.suptitle(title or f"scene {scene.name!r}")
    fig.tight_layout(rect=(0, 0.05, 1, 0.96))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def render_picture(doc: dict, console) -> None:
    console.print(f"[bold green]wrote[/] {doc['path']}: scene {doc['scene']!r}, arm at "
                  f"{', '.join(f'{math.degrees(v):.0f}' for v in doc['joints'])} deg")
    render_check(doc, console)


def render_export(doc: dict, console) -> None:
    from rich.table import Table

    if "path" in doc:
        render_written(doc, console)
        return
    m = doc["mount"]["position"]
    t = Table(title=f"scene {doc['name']}, bodies in the {doc['frame']} frame (mount at "
              f"{', '.join(f'{v * 1000:.0f}' for v in m)} mm)")
    for c, j in (("body", "left"), ("group", "left"), ("shape", "left"), ("size [mm]", "right"), ("centre [mm]", "right"),
                 ("margin [mm]", "right")):
        t.add_column(esc(c), justify=j, no_wrap=c in ("size [mm]", "centre [mm]"))
    for b in doc["bodies"]:
        t.add_row(b["name"], b["group"], b["shape"], ",".join(f"{v * 1000:.0f}" for v in b["size"]),
                  ",".join(f"{v * 1000:.0f}" for v in b["pose"]["position"]), f"{b.get('margin_m', 0) * 1000:.0f}")
    console.print(t)
    console.print("--json or --out FILE.json for the full document (orientations, targets)")


def _render_scenes(doc: dict, console) -> None:
    from rich.table import Table

    t = Table(title="shipped scenes (use with --scene NAME)")
    for c in ("scene", "ADLs", "bodies", "what it holds"):
        t.add_column(esc(c), overflow="fold")
    for sc in doc["scenes"]:
        t.add_row(sc["name"], ", ".join(map(str, sc["adl"])) or "-", str(sc["bodies"]), sc["description"])
    console.print(t)


def render_check(doc: dict, console) -> None:
    verdict = "[bold red]COLLISION[/]" if doc["collision"] else "[bold green]free[/]"
    console.print(f"{verdict}  min clearance {doc['min_clearance_m'] * 1000:.1f} mm  closest: {doc['closest'][0]} - {doc['closest'][1]}")


def register(sub, common) -> None:
    def scene_arg(p):
        p.add_argument("--scene", default="default", help="scene name (adl-motion scenes) or a path to a scene .json/.yaml file")

    p = command(sub, common, "check", "Check one joint state against the scene: collision, min clearance, closest pair.", _check, render_check)
    p.add_argument("--joints", type=float, nargs=6, required=True, metavar=("J1", "J2", "J3", "J4", "J5", "J6"))
    p.add_argument("--deg", action="store_true", help="joints in degrees")
    p.add_argument("--attached", default=None, help="an object carried by the gripper (collision_models/bodies/objects.yaml)")
    scene_arg(p)

    p = command(sub, common, "export-scene", "Export the scene as its scene document: bodies as primitives, mount, allowed pairs, ADL targets, carried objects "
                "(docs/API.md, 'Scene document'; loadable with --scene FILE.json, or inline in a service request).", _export,
                render_export)
    p.add_argument("--frame", choices=("base", "wheelchair"), default="base",
                   help="the frame of every pose in the document (default base: the xArm6 base)")
    p.add_argument("--out", default=None, help="write the JSON document to this file")
    scene_arg(p)

    p = command(sub, common, "scene", "Draw the wheelchair, user, environment and arm (top and lateral views) to a PNG.", _picture,
                render_picture)
    p.add_argument("--out", required=True, help="output .png")
    p.add_argument("--joints", type=float, nargs=6, default=None, metavar=("J1", "J2", "J3", "J4", "J5", "J6"),
                   help="the arm's joints (rad, deg with --deg; default: the rest pose HOME)")
    p.add_argument("--deg", action="store_true", help="joints in degrees")
    p.add_argument("--attached", default=None, help="an object carried by the gripper")
    scene_arg(p)

    command(sub, common, "scenes", "List the shipped scenes (ADL environments).", _scenes, _render_scenes)


__all__ = ["register", "draw_scene", "SceneError"]
