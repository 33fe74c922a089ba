"""CLI commands for planning: plan, adls."""

from __future__ import annotations

import json
import math
from pathlib import Path

from planner.errors import InvalidInput

from .cli import angles, command


def plan_request_from_args(args) -> dict:
    """The DESIGN.md plan request that the flags describe (the same document the service takes)."""
    given = [k for k in ("adl", "goal_joints", "goal_position") if getattr(args, k) is not None]
    if len(given) != 1:
        raise InvalidInput("give exactly one goal: --adl ID, --goal-joints J1..J6 or --goal-position X Y Z", code="invalid_arguments")
    req: dict = {}
    if args.adl is not None:
        req["adl"] = args.adl
    elif args.goal_joints is not None:
        req["joints"] = angles(args.goal_joints, args.deg)
    else:
        pos = [v / 1000.0 for v in args.goal_position] if args.mm else list(args.goal_position)
        pose = {"position": pos}
        if args.goal_quaternion is not None:
            pose["quaternion_wxyz"] = list(args.goal_quaternion)
        else:
            pose["rpy"] = angles(args.goal_rpy, args.deg) if args.goal_rpy is not None else [math.pi, 0.0, 0.0]
        req["pose"] = pose
        req["frame"] = args.frame
    if args.start_joints is not None:
        req["start"] = angles(args.start_joints, args.deg)
    for key in ("payload_kg", "scene", "seed", "planner", "time_budget_s"):
        v = getattr(args, key)
        if v is not None:
            req[key] = v
    return req


def _inline_scene(scene: str) -> dict:
    """A local scene file as the document a service takes (a service opens no file a client names)."""
    from collision_models.document import export_document
    from collision_models.loader import load_scene_spec, objects_table

    return export_document(load_scene_spec(scene), "base", objects_table())


def _plan(args) -> dict:
    req = plan_request_from_args(args)
    if args.service:
        from collision_models.loader import is_scene_path

        from .client import Client, ServiceError

        if isinstance(req.get("scene"), str) and is_scene_path(req["scene"]):
            req["scene"] = _inline_scene(req["scene"])

        with Client(connect=args.service) as c:
            try:
                doc = c.plan(req)
            except ServiceError as e:  # infeasible plans and bad requests come back as structured errors
                return e.to_dict()
            if args.out and doc.get("ok"):
                Path(args.out).write_text(json.dumps(c.fetch(doc["plan_id"])))
                doc["out"] = str(args.out)
            return doc
    from planner.api import Planner

    res = Planner().plan(req)
    doc = res.to_dict()
    if args.out and res.ok:
        Path(args.out).write_text(json.dumps(res.trajectory()))
        doc["out"] = str(args.out)
    return doc


def render_plan(doc: dict, console) -> None:
    from rich.table import Table

    if not doc.get("ok"):
        console.print(f"[bold red]{doc['error']['code']}[/]: {doc['error']['message']}")
        return
    console.print(f"[bold green]plan {doc['plan_id']}[/]: {doc['duration_s']:.2f} s, {doc['n_setpoints']} setpoints at 250 Hz, "
                  f"energy {doc['energy_j']:.1f} J, min clearance {doc['min_clearance_m'] * 1000:.0f} mm, "
                  f"goal error {doc['goal_error_m'] * 1000:.3f} mm")
    t = Table(title="segments")
    for c in ("segment", "kind", "duration [s]", "payload [kg]", "peak torque [N·m] J1..J6", "clearance [mm]", "TCP speed [m/s]"):
        t.add_column(c)
    for s in doc["segments"]:
        t.add_row(s["label"], s["kind"], f"{s['duration_s']:.2f}", f"{s['payload_kg']:g}", " ".join(f"{v:.1f}" for v in s["peak_torque_nm"]),
                  f"{(s['min_clearance_m'] or 0) * 1000:.0f}", f"{s['max_tcp_speed_mps']:.2f}")
    console.print(t)
    console.print("timing [ms]: " + ", ".join(f"{k} {v:.1f}" for k, v in doc["timing_ms"].items()))


def _adls(args) -> dict:
    from planner.adl_catalog import catalog_document

    return catalog_document()


def render_adls(doc: dict, console) -> None:
    from rich.table import Table

    t = Table(title="ADL catalog (seed Table 1)")
    for c in ("no.", "id", "title", "paper verdict", "scene", "segments"):
        t.add_column(c)
    for a in doc["adls"]:
        t.add_row(str(a["table1_no"]), a["id"], a["title"], a["paper_verdict"], a["scene"], str(len(a["segments"])))
    console.print(t)


def _paper_comparison(args) -> dict:
    from planner.paper_comparison import compare, write_markdown

    rows = compare(seed=args.seed)
    write_markdown(rows, args.out)
    return {"ok": True, "out": args.out, "adls": [r.__dict__ for r in rows]}


def register(sub, common) -> None:
    p = command(sub, common, "plan", "Plan a verified 250 Hz trajectory to an ADL, a pose or a joint goal.", _plan, render_plan)
    p.add_argument("--adl", help="ADL id (see `adl-motion adls`)")
    p.add_argument("--goal-joints", nargs=6, type=float, metavar="J")
    p.add_argument("--goal-position", nargs=3, type=float, metavar=("X", "Y", "Z"), help="TCP position (m, mm with --mm)")
    p.add_argument("--goal-rpy", nargs=3, type=float, metavar=("R", "P", "Y"), help="TCP orientation (default: tool pointing down)")
    p.add_argument("--goal-quaternion", nargs=4, type=float, metavar=("W", "X", "Y", "Z"))
    p.add_argument("--frame", choices=("base", "wheelchair"), default="base", help="frame of --goal-position")
    p.add_argument("--start-joints", nargs=6, type=float, metavar="J", help="start configuration (default: the home pose)")
    p.add_argument("--payload-kg", type=float)
    p.add_argument("--scene", help="scene name or path to a scene file (.json export format or .yaml); with "
                   "--service a file is sent as the scene document itself")
    p.add_argument("--seed", type=int)
    p.add_argument("--planner", help="RRTConnect (default), RRTstar, BITstar, PRM, AORRTC, ...")
    p.add_argument("--time-budget-s", type=float)
    p.add_argument("--deg", action="store_true")
    p.add_argument("--mm", action="store_true")
    p.add_argument("--out", help="write the trajectory file (DESIGN.md) here")
    p.add_argument("--service", metavar="ENDPOINT", help="plan through a running service, e.g. tcp/127.0.0.1:7447")

    command(sub, common, "adls", "List the eleven ADLs of the seed's Table 1.", _adls, render_adls)

    p = command(sub, common, "paper-comparison", "Plan the paper's six ADLs and compare extents, torques, energy.", _paper_comparison)
    p.add_argument("--out", default="docs/PAPER_COMPARISON.md")
    p.add_argument("--seed", type=int, default=1)


__all__ = ["register", "plan_request_from_args"]
